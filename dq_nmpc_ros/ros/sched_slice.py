"""The EEVDF scheduler's time slice of a thread (Linux >= 6.12), for a control loop's processes.

Linux's fair scheduler (EEVDF) lets a task that runs keep its CPU for up to one slice (1.4 ms
by default here) before a task that woke up gets it, unless the woken task asks for a shorter
slice (``sched_attr.sched_runtime`` of ``SCHED_OTHER``, 0.1-100 ms): then it preempts at once.
So an odometry callback that wakes on a CPU busy with a recorder waits up to a slice; with a
short slice it runs at once. Unprivileged, the niceness and policy unchanged; threads started
afterwards inherit it, and it survives ``exec`` (so a ``preexec_fn`` can set it).

Kernels without custom slices (< 6.12) or without ``sched_setattr`` keep their default:
:func:`set_slice` then returns False and :func:`get_slice_ns` reads what the kernel uses.
x86-64 and aarch64 only (the syscall numbers); elsewhere nothing is changed.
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
