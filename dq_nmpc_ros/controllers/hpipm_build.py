"""Which BLASFEO/HPIPM build the direct HPIPM binding links against, chosen at run time.

Two builds can be present:

- ``x64-haswell``: BLASFEO's Haswell target (AVX2, FMA kernels) with its HPIPM, fetched by
  ``scripts/setup_venv.sh`` (``scripts/fetch_fast_hpipm.py``) into
  ``<venv>/opt/dq_nmpc_ros/hpipm-x64-haswell`` (or ``$DQ_NMPC_HPIPM_HASWELL_DIR``), with
  the sonames renamed ``libdqblasf.so`` / ``libdqhpm.so`` so that it coexists with CasADi's;
- ``generic``: the HPIPM and BLASFEO (generic C target) that the CasADi wheel ships, always
  there, about 2.4 times slower per interior-point iteration.

``auto`` takes the Haswell build when the machine is x86-64 and /proc/cpuinfo lists avx2
and fma (the Haswell kernels stop with an illegal instruction otherwise), and the build is
installed; else the generic one, with a log line saying why. Nothing here raises.
"""

import ctypes
import dataclasses
import functools
import logging
import os
import platform
import sys
from pathlib import Path

import casadi as ca

LOG = logging.getLogger(__name__)
BUILDS = ('auto', 'x64-haswell', 'generic')
#: CPU flags the Haswell kernels need (BLASFEO's TARGET_NEED_FEATURE_*; 'pni' is SSE3).
HASWELL_FLAGS = ('pni', 'avx', 'avx2', 'fma')
HASWELL_DIR_ENV = 'DQ_NMPC_HPIPM_HASWELL_DIR'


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
def cpu_flags():
    """The CPU feature flags of /proc/cpuinfo (x86 ``flags``, Arm ``Features``) as a set."""
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            key, _, value = line.partition(':')
            if key.strip() in ('flags', 'Features'):
                return frozenset(value.split())
    except OSError:
        pass
    return frozenset()


def generic_build(reason):
    """The CasADi wheel's HPIPM and (generic) BLASFEO."""
    casadi_dir = Path(ca.__file__).parent
    return HpipmBuild('generic', casadi_dir, (casadi_dir / 'include',),
                      ('libblasfeo.so', 'libhpipm.so'), reason)


def haswell_dir():
    """Where the Haswell build is (or would be) installed."""
    override = os.environ.get(HASWELL_DIR_ENV)
    if override:
        return Path(override)
    return Path(sys.prefix) / 'opt' / 'dq_nmpc_ros' / 'hpipm-x64-haswell'


def haswell_build(reason):
    """The Haswell build at :func:`haswell_dir` (not checked)."""
    root = haswell_dir()
    return HpipmBuild('x64-haswell', root / 'lib',
                      (root / 'include' / 'hpipm' / 'include',
                       root / 'include' / 'blasfeo' / 'include'),
                      ('libdqblasf.so', 'libdqhpm.so'), reason)


def why_not_haswell(machine=None, flags=None):
    """'' if the Haswell build can run here, else the reason it cannot.

    ``machine`` and ``flags`` default to this machine's (platform.machine(), /proc/cpuinfo).
    """
    machine = platform.machine() if machine is None else machine
    flags = cpu_flags() if flags is None else flags
    if machine != 'x86_64':
        return f'the CPU is {machine}, the Haswell build is x86-64 only'
    missing = [flag for flag in HASWELL_FLAGS if flag not in flags]
    if missing:
        return f'the CPU lacks {", ".join(missing)} (/proc/cpuinfo)'
    build = haswell_build('')
    if not all((build.lib_dir / name).is_file() for name in build.libraries):
        return (f'it is not installed in {haswell_dir()} (scripts/setup_venv.sh fetches it; '
                f'the download may have failed)')
    return ''


def select(requested='auto'):
    """The build for ``requested`` ('auto', 'x64-haswell' or 'generic') -> HpipmBuild.

    An unusable Haswell build (even when requested) falls back to the generic one; the
    returned ``reason`` says why.
    """
    if requested == 'generic':
        return generic_build('requested')
    reason = why_not_haswell()
    if reason:
        return generic_build(f'Haswell BLASFEO not used: {reason}; slower QPs')
    return haswell_build('the CPU has ' + ', '.join(HASWELL_FLAGS))
