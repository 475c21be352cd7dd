"""Compile CasADi functions to C with the system compiler, cached on disk.

The cache key is a hash of the function's serialized definition and the
compiler flags, so a changed problem never loads a stale library. When no C
compiler is present (or compiling fails), the function runs in CasADi's
virtual machine instead and a warning says so.
"""

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

LOG = logging.getLogger(__name__)
CFLAGS = ('-O3', '-march=native', '-fPIC', '-shared')


def cache_dir():
    """Folder of compiled libraries: $DQ_NMPC_CACHE or ~/.cache/dq_nmpc_ros."""
    base = os.environ.get('DQ_NMPC_CACHE') or Path.home() / '.cache' / 'dq_nmpc_ros'
    path = Path(base)
    path.mkdir(parents=True, exist_ok=True)
    return path


def compiler():
    """The C compiler command ($CC, gcc or cc), or None if there is none."""
    for candidate in (os.environ.get('CC'), 'gcc', 'cc'):
        if candidate and shutil.which(candidate):
            return candidate
    return None


def compile_function(function):
    """Return a compiled twin of ``function`` (a casadi.Function), or ``function`` itself.

    The library is built once per definition and reused from the cache.
    """
    cc = compiler()
    if cc is None:
        LOG.warning('no C compiler found; %s runs in the CasADi virtual machine',
                    function.name())
        return function
    key = hashlib.sha256(function.serialize().encode() + ' '.join(CFLAGS).encode()
                         + ca.__version__.encode()).hexdigest()[:20]
    name = function.name()
    library = cache_dir() / f'{name}_{key}.so'
    if not library.is_file():
        with tempfile.TemporaryDirectory() as work:
            source = f'{name}_{key}.c'
            generator = ca.CodeGenerator(source, {'with_header': False})
            generator.add(function)
            generator.generate(work + os.sep)
            target = Path(work) / source
            partial = Path(work) / f'{name}.so'
            command = [cc, *CFLAGS, str(target), '-o', str(partial), '-lm']
            result = subprocess.run(command, capture_output=True, text=True, check=False)
            if result.returncode != 0:
                LOG.warning('compiling %s failed (%s); using the CasADi virtual machine',
                            name, result.stderr.strip()[:500])
                return function
            # Atomic rename: concurrent processes never load a half-written library.
            os.replace(partial, library)
    return ca.external(name, str(library))
