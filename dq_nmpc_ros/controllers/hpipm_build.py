"""Which BLASFEO/HPIPM build the direct HPIPM binding links against, chosen at run time.

The builds (:mod:`dq_nmpc_ros.common.fast_hpipm` fetches the fast ones and says where they
live: the venv's ``opt/dq_nmpc_ros/`` or the user cache ``~/.cache/dq_nmpc_ros/``):

- ``x64-haswell``: BLASFEO's Haswell target (AVX2, FMA kernels) with its HPIPM, for x86-64;
- ``armv8a-cortex-a57``: BLASFEO's ARMv8A Cortex-A57 target (NEON, VFPv4) with its HPIPM, for
  aarch64 (a Jetson);
- ``generic``: the HPIPM and BLASFEO (generic C target) that the CasADi wheel ships, always
  there, about 2.4 times slower per interior-point iteration (x86-64).

The fast libraries carry the sonames ``libdqblasf.so`` / ``libdqhpm.so`` so that they coexist
with CasADi's. :func:`choose` is the decision, a pure function of the machine, its CPU flags,
what is installed and whether there is a C compiler; :func:`select` applies it to this
machine. ``auto`` takes this machine's fast build when the CPU has its flags (a Haswell
kernel on a CPU without AVX2 stops with an illegal instruction) and it is installed; else the
generic one, and the reason says why. Nothing here raises.
"""

import ctypes
import dataclasses
import functools
import logging
import platform
from pathlib import Path

import casadi as ca

from dq_nmpc_ros.common import fast_hpipm
from dq_nmpc_ros.controllers import codegen

LOG = logging.getLogger(__name__)
BUILDS = ('auto', *fast_hpipm.FAST_BUILDS, 'generic')


@dataclasses.dataclass(frozen=True)
class HpipmBuild:
    """One BLASFEO/HPIPM build: where its libraries and headers are, and why it was chosen.

    ``libraries``: file names in ``lib_dir`` in load order (BLASFEO first, HPIPM second).
    """

    name: str
    lib_dir: Path
    include_dirs: tuple
    libraries: tuple
    reason: str

    def compile_flags(self):
        """Gcc flags that compile and link ``hpipm_direct.c`` against this build."""
        return ([f'-I{d}' for d in self.include_dirs] + [f'-L{self.lib_dir}']
                + [f'-l:{name}' for name in reversed(self.libraries)]
                + [f'-Wl,-rpath,{self.lib_dir}'])

    def preload(self):
        """Load the libraries by path, so that HPIPM finds its BLASFEO by soname.

        -> '' or the reason they did not load (OSError text).
        """
        try:
            for name in self.libraries:
                ctypes.CDLL(str(self.lib_dir / name))
        except OSError as error:
            return str(error)
        return ''


@functools.cache
def cpuinfo_flags():
    """The /proc/cpuinfo feature lines as {key: frozenset of flags}; {} when unreadable.

    Keys: ``flags`` (x86) and ``Features`` (Arm).
    """
    found = {}
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            key, _, value = line.partition(':')
            if key.strip() in ('flags', 'Features'):
                found.setdefault(key.strip(), frozenset(value.split()))
    except OSError:
        pass
    return found


def choose(machine, flags, installed, compiler=True, requested='auto'):
    """The build to run and why -> (name, reason). Pure.

    ``machine``: platform.machine() text ('x86_64', 'aarch64', ...). ``flags``: the CPU flags
    of the /proc/cpuinfo line for that machine (x86 ``flags``, Arm ``Features``; a set), or
    None when the line is missing (an emulator shows the host's). ``installed``: {fast build
    name: '' if it is installed, else why not}; a missing name counts as not fetched.
    ``compiler``: whether a C compiler exists (the direct binding is built with it).
    ``requested``: 'auto', a fast build's name or 'generic'.
    """
    if not compiler:
        return 'generic', 'no C compiler to build the direct binding with; slower QPs'
    if requested == 'generic':
        return 'generic', 'requested'
    build = (fast_hpipm.FAST_BUILDS.get(requested) if requested != 'auto'
             else fast_hpipm.for_machine(machine))
    machine = fast_hpipm.normalized_machine(machine)
    if build is None:
        return 'generic', (f'no fast BLASFEO build for the CPU type {machine} (x86-64 with '
                           f'AVX2/FMA and aarch64 have one); slower QPs')
    prefix = f'{build.name} BLASFEO not used: '
    if build.machine != machine:
        return 'generic', f'{prefix}the CPU is {machine}, it is for {build.machine}; slower QPs'
    if flags is None and build.machine == 'aarch64':
        # Every AArch64 Linux userland is built with fp and asimd: nothing to check.
        have = (f'/proc/cpuinfo lists no Features (emulated?); {", ".join(build.cpu_flags)} '
                f'are AArch64\'s baseline')
    else:
        missing = [flag for flag in build.cpu_flags if flag not in (flags or ())]
        if missing:
            return 'generic', (f'{prefix}the CPU lacks {", ".join(missing)} (/proc/cpuinfo); '
                               f'slower QPs')
        have = f'the CPU has {", ".join(build.cpu_flags)}'
    why_not = installed.get(build.name, 'not fetched')
    if why_not:
        return 'generic', f'{prefix}{why_not}; slower QPs'
    return build.name, have


def generic_build(reason):
    """The CasADi wheel's HPIPM and (generic) BLASFEO."""
    casadi_dir = Path(ca.__file__).parent
    return HpipmBuild('generic', casadi_dir, (casadi_dir / 'include',),
                      ('libblasfeo.so', 'libhpipm.so'), reason)


def fast_build(name, folder, reason):
    """The fast build ``name`` extracted in ``folder`` (not checked)."""
    root = Path(folder)
    return HpipmBuild(name, root / 'lib', (root / 'include' / 'hpipm' / 'include',
                                           root / 'include' / 'blasfeo' / 'include'),
                      fast_hpipm.LIBRARIES, reason)


def select(requested='auto'):
    """The build for ``requested`` ('auto', a fast build's name or 'generic') -> HpipmBuild.

    An unusable fast build (even when requested) falls back to the generic one; the returned
    ``reason`` says why (:func:`choose` on this machine).
    """
    machine = platform.machine()
    build = fast_hpipm.for_machine(machine)
    flags = cpuinfo_flags().get(build.flags_key) if build is not None else None
    folders = {fast.name: fast_hpipm.installed(fast) for fast in fast_hpipm.FAST_BUILDS.values()}
    name, reason = choose(machine, flags, {key: why for key, (_, why) in folders.items()},
                          codegen.compiler() is not None, requested)
    if name == 'generic':
        return generic_build(reason)
    folder = folders[name][0]
    return fast_build(name, folder, f'{reason}; {folder}')
