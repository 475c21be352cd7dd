"""How the kernel schedules a control loop's processes: the EEVDF slice and SCHED_FIFO.

**Slice** (Linux >= 6.12). Linux's fair scheduler (EEVDF) lets a task that runs keep its CPU
for up to one slice (1.4 ms by default here) before a task that woke up gets it, unless the
woken task asks for a shorter slice (``sched_attr.sched_runtime`` of ``SCHED_OTHER``, 0.1-100
ms): then it preempts at once. Unprivileged, the niceness and policy unchanged. Kernels without
custom slices (< 6.12) or without ``sched_setattr`` keep their default: :func:`set_slice` then
returns False and :func:`get_slice_ns` reads what the kernel uses. x86-64 and aarch64 only
(the syscall numbers); elsewhere nothing is changed.

**Real-time priority** (:func:`set_fifo_priority`). A ``SCHED_FIFO`` thread that wakes
preempts every ``SCHED_OTHER`` task on its CPU at once and runs until it blocks, whatever the
fair scheduler's slices and niceness say. It needs ``CAP_SYS_NICE`` (root) or an
``RLIMIT_RTPRIO`` of at least the priority (``ulimit -r``, limits.conf ``rtprio``); without
them the thread keeps its policy. The kernel's real-time throttling
(``/proc/sys/kernel/sched_rt_runtime_us``, 95 % by default) still leaves the other tasks some
CPU should a real-time loop never block.

Both are per thread: threads started afterwards inherit them, and they survive ``exec`` (so a
``preexec_fn`` can set them for a whole child).
"""

import ctypes
import os
import platform

#: ``(sched_setattr, sched_getattr)`` syscall numbers per machine.
_SYSCALLS = {'x86_64': (314, 315), 'aarch64': (274, 275)}
SCHED_OTHER = 0
#: The kernel's accepted range of a custom slice (ns).
SLICE_MIN_NS, SLICE_MAX_NS = 100_000, 100_000_000


class _SchedAttr(ctypes.Structure):
    _fields_ = [('size', ctypes.c_uint32), ('sched_policy', ctypes.c_uint32),
                ('sched_flags', ctypes.c_uint64), ('sched_nice', ctypes.c_int32),
                ('sched_priority', ctypes.c_uint32), ('sched_runtime', ctypes.c_uint64),
                ('sched_deadline', ctypes.c_uint64), ('sched_period', ctypes.c_uint64),
                ('sched_util_min', ctypes.c_uint32), ('sched_util_max', ctypes.c_uint32)]


def _syscall(index, *args):
    numbers = _SYSCALLS.get(platform.machine())
    if numbers is None:
        return False
    libc = ctypes.CDLL(None, use_errno=True)
    return libc.syscall(numbers[index], *args) == 0


def get_slice_ns(tid=0):
    """The slice (ns) thread ``tid`` (0: the calling one) runs with; None if unknown."""
    attr = _SchedAttr()
    if not _syscall(1, tid, ctypes.byref(attr), ctypes.sizeof(attr), 0):
        return None
    return int(attr.sched_runtime) if attr.sched_policy == SCHED_OTHER else None


def set_slice(slice_ns, tid=0):
    """Ask for a ``slice_ns`` (ns, 0.1-100 ms) slice for thread ``tid`` (0: the calling one).

    Keeps ``SCHED_OTHER`` and the thread's niceness. Returns True if the kernel now reports
    that slice, False otherwise (no custom slices, another policy, a failed call). Raises
    ValueError for a slice outside the kernel's range.
    """
    if not SLICE_MIN_NS <= slice_ns <= SLICE_MAX_NS:
        raise ValueError(f'slice_ns must be in [{SLICE_MIN_NS}, {SLICE_MAX_NS}] ns, '
                         f'got {slice_ns!r}')
    attr = _SchedAttr(size=ctypes.sizeof(_SchedAttr), sched_policy=SCHED_OTHER,
                      sched_nice=os.getpriority(os.PRIO_PROCESS, tid),
                      sched_runtime=int(slice_ns))
    if not _syscall(0, tid, ctypes.byref(attr), 0):
        return False
    return get_slice_ns(tid) == int(slice_ns)


#: ``SCHED_FIFO``'s priority range on Linux (``sched_get_priority_min/max``).
FIFO_PRIORITY_MIN, FIFO_PRIORITY_MAX = 1, 99


def check_fifo_priority(priority):
    """Return ``priority`` (an int in [1, 99]); raise ValueError naming a bad one."""
    if isinstance(priority, bool) or not isinstance(priority, int) or not (
            FIFO_PRIORITY_MIN <= priority <= FIFO_PRIORITY_MAX):
        raise ValueError(f'SCHED_FIFO priority must be an integer in [{FIFO_PRIORITY_MIN}, '
                         f'{FIFO_PRIORITY_MAX}], got {priority!r}')
    return priority


def set_fifo_priority(priority, tid=0):
    """Run thread ``tid`` (0: the calling one) as ``SCHED_FIFO`` at ``priority`` (1-99).

    Returns True if it now does, False if the kernel refused (no ``CAP_SYS_NICE`` and an
    ``RLIMIT_RTPRIO`` below ``priority``, or no ``SCHED_FIFO`` here); the thread then keeps its
    policy. Raises ValueError for a priority outside [1, 99].
    """
    check_fifo_priority(priority)
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError):  # PermissionError among them
        return False
    return get_fifo_priority(tid) == priority


def fifo_available(priority):
    """Whether a thread of this process may run ``SCHED_FIFO`` at ``priority`` (1-99).

    Tried on a short-lived thread of its own (the caller's policy is untouched). Raises
    ValueError for a priority outside [1, 99].
    """
    import threading

    check_fifo_priority(priority)
    granted = []
    probe = threading.Thread(target=lambda: granted.append(set_fifo_priority(priority)),
                             name='fifo-probe')
    probe.start()
    probe.join()
    return bool(granted and granted[0])


def get_fifo_priority(tid=0):
    """``SCHED_FIFO`` priority of thread ``tid`` (0: the calling one), or None if it is not one.

    None too when the thread does not exist (any more).
    """
    try:
        if os.sched_getscheduler(tid) != os.SCHED_FIFO:
            return None
        return int(os.sched_getparam(tid).sched_priority)
    except (AttributeError, OSError):
        return None
