"""Compile CasADi functions to C with the system compiler, cached on disk.

The cache key is a hash of the function's serialized definition, the compiler
flags and the CPU (machine type, /proc/cpuinfo's model and flags: ``-march=native``
or, on aarch64, ``-mcpu=native`` code must not be loaded on another CPU, e.g. a cache
copied to the vehicle's computer), so a changed problem never loads a stale library.
When no C compiler is present (or compiling fails), the function runs in CasADi's
virtual machine instead and a warning says so.
"""

import functools
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

LOG = logging.getLogger(__name__)


def native_cpu_flags(machine):
    """Gcc's compile-for-this-CPU flags on ``machine`` (platform.machine() text), a tuple.

    x86-64: ``-march=native``; aarch64: ``-mcpu=native`` (gcc's Arm spelling: architecture,
    extensions and tuning of the detected core; when detection fails, e.g. under qemu-user,
    gcc ignores it); elsewhere none (gcc's ``-march`` values differ per target).
    """
    machine = machine.lower()
    if machine in ('x86_64', 'amd64'):
        return ('-march=native',)
    if machine in ('aarch64', 'arm64'):
        return ('-mcpu=native',)
    return ()


#: -fno-semantic-interposition: in a shared library gcc otherwise calls the generated code's
#: own helpers (casadi_fmax, casadi_copy, the stage functions) through their exported symbols
#: and never inlines them (DQ-NMPC's linearization at N = 20: 70 -> 55 µs). -ffp-contract=off:
#: no fused multiply-adds, so the compiled functions round as CasADi's virtual machine does
#: (equal to the last bit in test_controllers' comparison; with them, inlined, 2.6e-9 apart
#: after the start-up's ten SQP iterations), for ~5 µs (60 µs).
#: The CPU flag depends on the machine (:func:`native_cpu_flags`; x86-64: -march=native).
CFLAGS = ('-O3', *native_cpu_flags(platform.machine()), '-fno-semantic-interposition',
          '-ffp-contract=off')
#: Inline twins of libm's fmax/fmin, the same values as x86-64 glibc's (maxsd/minsd, the
#: non-NaN argument if one is NaN). gcc calls libm for them (their NaN rules stop it from
#: inlining), and a linearization's KKT residuals take ~3000: ~7 µs at N = 20 (DQ-NMPC).
MIN_MAX_PRELUDE = """
static inline double dq_nmpc_fmax(double x, double y) { return (x > y || y != y) ? x : y; }
static inline double dq_nmpc_fmin(double x, double y) { return (x < y || y != y) ? x : y; }
#define fmax dq_nmpc_fmax
#define fmin dq_nmpc_fmin
"""


def cache_dir():
    """Folder of compiled libraries: $DQ_NMPC_CACHE or ~/.cache/dq_nmpc_ros."""
    base = os.environ.get('DQ_NMPC_CACHE') or Path.home() / '.cache' / 'dq_nmpc_ros'
    path = Path(base)
    path.mkdir(parents=True, exist_ok=True)
    return path


@functools.cache
def cpu_signature():
    """The machine type and the CPU's model and feature flags (/proc/cpuinfo), as one string."""
    wanted = ('model name', 'flags', 'Features', 'CPU implementer', 'CPU variant', 'CPU part')
    lines = []
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            key = line.split(':', 1)[0].strip()
            if key in wanted and line not in lines:
                lines.append(line)
    except OSError:
        pass
    return '\n'.join([platform.machine(), *lines])


def compiler():
    """The C compiler command ($CC, gcc or cc), or None if there is none."""
    for candidate in (os.environ.get('CC'), 'gcc', 'cc'):
        if candidate and shutil.which(candidate):
            return candidate
    return None


def compile_c_library(name, source_text, flags):
    """Build ``source_text`` (C) into ``<cache>/<name>.so`` once; -> its Path, or None.

    ``name`` must identify the source and flags (callers put a hash in it). Returns
    None, with a warning, when there is no compiler or compiling fails.
    """
    library = cache_dir() / f'{name}.so'
    if library.is_file():
        return library
    cc = compiler()
    if cc is None:
        LOG.warning('no C compiler found for %s', name)
        return None
    with tempfile.TemporaryDirectory() as work:
        source = Path(work) / f'{name}.c'
        source.write_text(source_text)
        partial = Path(work) / f'{name}.so'
        command = [cc, '-fPIC', '-shared', str(source), '-o', str(partial), *flags]
        result = subprocess.run(command, capture_output=True, text=True, check=False)
        if result.returncode != 0:
            LOG.warning('compiling %s failed: %s', name, result.stderr.strip()[:500])
            return None
        # Atomic rename: concurrent processes never load a half-written library.
        os.replace(partial, library)
    return library


def with_inline_min_max(source):
    """``source`` (CasADi's generated C) with :data:`MIN_MAX_PRELUDE` after its math.h."""
    include = '#include <math.h>\n'
    if include not in source:
        return source
    return source.replace(include, include + MIN_MAX_PRELUDE, 1)


def compile_function(function):
    """Return a compiled twin of ``function`` (a casadi.Function), or ``function`` itself.

    The library is built once per definition and reused from the cache. Without a
    compiler, or when compiling fails, the function runs in CasADi's virtual machine.
    """
    key = hashlib.sha256(function.serialize().encode() + ' '.join(CFLAGS).encode()
                         + MIN_MAX_PRELUDE.encode()
                         + ca.__version__.encode() + cpu_signature().encode()).hexdigest()[:20]
    name = function.name()
    library = cache_dir() / f'{name}_{key}.so'
    if not library.is_file():
        generator = ca.CodeGenerator(f'{name}_{key}.c', {'with_header': False})
        generator.add(function)
        library = compile_c_library(f'{name}_{key}', with_inline_min_max(generator.dump()),
                                    [*CFLAGS, '-lm'])
        if library is None:
            LOG.warning('%s runs in the CasADi virtual machine', name)
            return function
    return ca.external(name, str(library))
