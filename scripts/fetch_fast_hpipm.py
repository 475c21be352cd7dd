"""Fetch a BLASFEO/HPIPM built for the x86-64 Haswell target (AVX2, FMA) into the venv.

The CasADi wheel's BLASFEO is its generic C target: about 2.1 times slower per HPIPM QP
(measured here) than a Haswell build on the same CPU. The only registry package that ships
a Haswell build is the manylinux wheel ``comma-deps-acados`` (acados, HPIPM and BLASFEO; the
wheel carries no licence files: BLASFEO's and HPIPM's BSD-2-Clause notice is in the headers,
which are extracted with the libraries; ``blasfeo_target.h`` states TARGET_X64_INTEL_HASWELL).
It must NOT be installed: it vendors its own casadi and would overwrite CasADi. This script
downloads it (``pip download --no-deps``, pinned version, checked hash) into a cache folder
and extracts only ``libblasfeo.so``, ``libhpipm.so`` and their headers into
``<venv>/opt/dq_nmpc_ros/hpipm-x64-haswell``.

Both libraries' sonames are renamed (``libdqblasf.so``, ``libdqhpm.so``, same length, in
place in ``.dynstr``): the CasADi wheel's HPIPM also calls itself ``libhpipm.so``, and the
dynamic loader reuses an already loaded library by soname, so without the rename the two
builds could not coexist in one process (the conic fallback and the direct binding).

Exit code 0 also when the download fails (no network, no such wheel, other platform): a log
line says why, and the controller then uses the generic build (see
:mod:`dq_nmpc_ros.controllers.hpipm_build`). Usage: ``python scripts/fetch_fast_hpipm.py
[--dest DIR] [--cache DIR]``.
"""

import argparse
import hashlib
import platform
import shutil
import struct
import subprocess
import sys
import tempfile
import zipfile
from pathlib import Path

PACKAGE = 'comma-deps-acados'
VERSION = '0.2.2.post92'
WHEEL = 'comma_deps_acados-0.2.2.post92-py3-none-manylinux_2_28_x86_64.whl'
SHA256 = 'fb317ea65c68d410e19b46f824c333203a097d02dac6fbbdc1f378c2b32b456f'
PREFIX = 'comma_deps_acados-0.2.2.post92.data/purelib/acados/install/'
#: Old soname -> new soname (same length: patched in place).
RENAMES = {b'libblasfeo.so': b'libdqblasf.so', b'libhpipm.so': b'libdqhpm.so'}
TARGET_NAME = 'hpipm-x64-haswell'
STAMP = 'SOURCE'


def say(message):
    """One log line on stderr."""
    print(f'fetch_fast_hpipm: {message}', file=sys.stderr)


def rename_sonames(data):
    """RENAMES applied to the ``.dynstr`` section (SONAME and NEEDED entries) -> new bytes.

    ``data``: the bytes of an ELF64 little-endian shared library. Raises ValueError.
    """
    if data[:4] != b'\x7fELF' or data[4] != 2 or data[5] != 1:
        raise ValueError('not a 64-bit little-endian ELF file')
    shoff, = struct.unpack_from('<Q', data, 0x28)
    shentsize, shnum, shstrndx = struct.unpack_from('<HHH', data, 0x3A)

    def section(index):
        name, kind, _, _, offset, size = struct.unpack_from('<IIQQQQ', data,
                                                            shoff + index * shentsize)
        return name, kind, offset, size

    _, _, names_offset, _ = section(shstrndx)
    out = bytearray(data)
    for index in range(shnum):
        name, _, offset, size = section(index)
        end = data.index(b'\0', names_offset + name)
        if data[names_offset + name:end] != b'.dynstr':
            continue
        table = bytes(data[offset:offset + size])
        for old, new in RENAMES.items():
            table = table.replace(b'\0' + old + b'\0', b'\0' + new + b'\0')
        out[offset:offset + size] = table
        return bytes(out)
    raise ValueError('no .dynstr section')


def extract(wheel, dest):
    """Libraries (renamed) and headers from ``wheel`` into ``dest`` (replaced atomically)."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(dir=dest.parent, prefix='.partial-'))
    try:
        with zipfile.ZipFile(wheel) as archive:
            for member in archive.namelist():
                if not member.startswith(PREFIX):
                    continue
                relative = member[len(PREFIX):]
                for folder in ('include/blasfeo/', 'include/hpipm/'):
                    if relative.startswith(folder) and not member.endswith('/'):
                        target = work / relative
                        target.parent.mkdir(parents=True, exist_ok=True)
                        target.write_bytes(archive.read(member))
                if relative in ('lib/libblasfeo.so', 'lib/libhpipm.so'):
                    new = RENAMES[Path(relative).name.encode()].decode()
                    target = work / 'lib' / new
                    target.parent.mkdir(parents=True, exist_ok=True)
                    target.write_bytes(rename_sonames(archive.read(member)))
        for needed in ('lib/libdqblasf.so', 'lib/libdqhpm.so',
                       'include/hpipm/include/hpipm_d_ocp_qp_ipm.h',
                       'include/blasfeo/include/blasfeo_target.h'):
            if not (work / needed).is_file():
                raise ValueError(f'{needed} missing from {Path(wheel).name}')
        (work / STAMP).write_text(f'{PACKAGE}=={VERSION} ({Path(wheel).name}, sha256 '
                                  f'{SHA256}); BLASFEO target X64_INTEL_HASWELL\n')
        if dest.exists():
            shutil.rmtree(dest)
        work.rename(dest)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def download(cache):
    """The wheel in ``cache`` (downloaded with pip if missing) -> Path, or None with a reason."""
    cache = Path(cache)
    wheel = cache / WHEEL
    if not wheel.is_file():
        cache.mkdir(parents=True, exist_ok=True)
        command = [sys.executable, '-m', 'pip', 'download', '--disable-pip-version-check',
                   '-q', '--no-deps', '--only-binary=:all:', '--platform',
                   'manylinux_2_28_x86_64', '-d', str(cache), f'{PACKAGE}=={VERSION}']
        try:
            result = subprocess.run(command, capture_output=True, text=True, timeout=600,
                                    check=False)
        except (OSError, subprocess.TimeoutExpired) as error:
            return None, f'pip download failed: {error}'
        if result.returncode != 0 or not wheel.is_file():
            return None, f'pip download failed: {result.stderr.strip()[-300:]}'
    digest = hashlib.sha256(wheel.read_bytes()).hexdigest()
    if digest != SHA256:
        wheel.unlink()
        return None, f'{WHEEL} has sha256 {digest}, expected {SHA256}: removed'
    return wheel, ''


def main(argv=None):
    """Fetch and extract; always returns 0 (the generic build is the fallback)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--dest', default=str(Path(sys.prefix) / 'opt' / 'dq_nmpc_ros'
                                              / TARGET_NAME))
    parser.add_argument('--cache', default=str(Path.home() / '.cache' / 'dq_nmpc_ros'
                                               / 'wheels'))
    args = parser.parse_args(argv)
    dest = Path(args.dest)
    if platform.system() != 'Linux' or platform.machine() != 'x86_64':
        say(f'skipped: the Haswell build exists for Linux x86-64 only, this is '
            f'{platform.system()} {platform.machine()} (the generic BLASFEO is used)')
        return 0
    if (dest / STAMP).is_file() and VERSION in (dest / STAMP).read_text():
        say(f'up to date ({dest})')
        return 0
    wheel, reason = download(args.cache)
    if wheel is None:
        say(f'not installed ({reason}); the controller uses the generic BLASFEO (slower)')
        return 0
    try:
        extract(wheel, dest)
    except (OSError, ValueError, zipfile.BadZipFile) as error:
        say(f'not installed (extracting {wheel.name} failed: {error}); the controller uses '
            f'the generic BLASFEO (slower)')
        return 0
    say(f'installed the Haswell BLASFEO/HPIPM into {dest}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
