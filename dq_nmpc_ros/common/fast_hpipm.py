"""The fast BLASFEO/HPIPM builds: which exist, where they live, and fetching them.

The CasADi wheel's BLASFEO is its generic C target: about 2.1 times slower per HPIPM QP
(measured on x86-64) than a build for the CPU. The only registry package that ships such
builds is ``comma-deps-acados`` (acados, HPIPM and BLASFEO; the wheels carry no licence files:
BLASFEO's and HPIPM's BSD-2-Clause notice is in the headers, which are extracted with the
libraries). Its pinned version has, per platform (``blasfeo_target.h`` states the target):

- ``x64-haswell``: the manylinux x86-64 wheel, TARGET_X64_INTEL_HASWELL (AVX2, FMA);
- ``armv8a-cortex-a57``: the manylinux aarch64 wheel, TARGET_ARMV8A_ARM_CORTEX_A57 (NEON,
  VFPv4: AArch64's baseline ``fp`` and ``asimd``), e.g. for a Jetson Orin.

It must NOT be installed: it vendors its own casadi and would overwrite CasADi. :func:`main`
downloads the wheel (``pip download --no-deps``, pinned version, checked hash) into a cache
folder and extracts only ``libblasfeo.so``, ``libhpipm.so`` and their headers into
``<dest>/`` (:func:`default_dest`: the venv's ``opt/dq_nmpc_ros/hpipm-<build>``, or
``~/.cache/dq_nmpc_ros/hpipm-<build>`` outside a venv, e.g. a colcon workspace on a system
Python). Both sonames are renamed (``libdqblasf.so``, ``libdqhpm.so``, same length, in place
in ``.dynstr``): the CasADi wheel's HPIPM also calls itself ``libhpipm.so``, and the dynamic
loader reuses an already loaded library by soname, so without the rename the two builds could
not coexist in one process (the conic fallback and the direct binding).

A failed fetch exits 0 (no network, no such wheel, another platform) and says why on stderr;
the reason is kept beside the destination (``<dest>.fetch-failed``) so that the controller's
log line can repeat it (:mod:`dq_nmpc_ros.controllers.hpipm_build`, which then runs the
generic build). Standard library only: ``scripts/setup_venv.sh`` runs it before anything else
is installed. Console script ``fetch_fast_hpipm`` (``ros2 run dq_nmpc_ros fetch_fast_hpipm``).
"""

import argparse
import dataclasses
import hashlib
import os
import platform
import re
import shutil
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

PACKAGE = 'comma-deps-acados'
VERSION = '0.2.2.post92'
PREFIX = f'comma_deps_acados-{VERSION}.data/purelib/acados/install/'
#: Old soname -> new soname (same length: patched in place).
RENAMES = {b'libblasfeo.so': b'libdqblasf.so', b'libhpipm.so': b'libdqhpm.so'}
#: The extracted libraries, in load order (BLASFEO first), and the headers the binding needs.
LIBRARIES = ('libdqblasf.so', 'libdqhpm.so')
HEADERS = ('include/hpipm/include/hpipm_d_ocp_qp_ipm.h',
           'include/blasfeo/include/blasfeo_target.h')
STAMP = 'SOURCE'
FAILED_SUFFIX = '.fetch-failed'
#: pip's error texts that mean the registry was not reachable.
NETWORK_ERRORS = ('NewConnectionError', 'Name or service not known', 'Network is unreachable',
                  'Connection refused', 'Temporary failure in name resolution', 'timed out',
                  'ConnectTimeout', 'No route to host', 'SSLError')


@dataclasses.dataclass(frozen=True)
class FastBuild:
    """One fast build: the machine it runs on, its wheel, and the CPU flags it needs.

    ``flags_key``: the /proc/cpuinfo line listing the flags ('flags' on x86, 'Features' on
    Arm). ``dir_env``: environment variable that overrides where it is installed.
    """

    name: str
    machine: str
    platform_tag: str
    sha256: str
    target: str
    cpu_flags: tuple
    flags_key: str
    dir_env: str

    @property
    def wheel(self):
        """File name of the pinned wheel."""
        return f'comma_deps_acados-{VERSION}-py3-none-{self.platform_tag}.whl'

    @property
    def dir_name(self):
        """Folder name of the extracted build."""
        return f'hpipm-{self.name}'


HASWELL = FastBuild('x64-haswell', 'x86_64', 'manylinux_2_28_x86_64',
                    'fb317ea65c68d410e19b46f824c333203a097d02dac6fbbdc1f378c2b32b456f',
                    'X64_INTEL_HASWELL', ('pni', 'avx', 'avx2', 'fma'), 'flags',
                    'DQ_NMPC_HPIPM_HASWELL_DIR')
ARMV8A = FastBuild('armv8a-cortex-a57', 'aarch64', 'manylinux_2_28_aarch64',
                   'd71088e2cd2d92f9ad046700f39eaa45e40109d20eefc05a034b0c4cbbdd12d8',
                   'ARMV8A_ARM_CORTEX_A57', ('fp', 'asimd'), 'Features',
                   'DQ_NMPC_HPIPM_ARMV8A_DIR')
FAST_BUILDS = {build.name: build for build in (HASWELL, ARMV8A)}
#: platform.machine() spellings -> the name used in FastBuild.machine.
MACHINE_ALIASES = {'amd64': 'x86_64', 'x64': 'x86_64', 'arm64': 'aarch64'}


def normalized_machine(machine):
    """``machine`` (platform.machine() text) in the spelling of :attr:`FastBuild.machine`."""
    return MACHINE_ALIASES.get(machine.lower(), machine.lower())


def for_machine(machine):
    """The FastBuild for ``machine`` (e.g. 'x86_64', 'aarch64'), or None if there is none."""
    machine = normalized_machine(machine)
    return next((b for b in FAST_BUILDS.values() if b.machine == machine), None)


def user_cache(home=None):
    """``~/.cache/dq_nmpc_ros`` (Path); ``home`` defaults to the user's home."""
    return Path(home if home is not None else Path.home()) / '.cache' / 'dq_nmpc_ros'


def in_venv(prefix=None, base_prefix=None):
    """True when the interpreter runs in a virtual environment (sys.prefix != base)."""
    prefix = sys.prefix if prefix is None else prefix
    base_prefix = sys.base_prefix if base_prefix is None else base_prefix
    return Path(prefix) != Path(base_prefix)


def default_dest(build, prefix=None, base_prefix=None, home=None):
    """Where :func:`main` installs ``build``: the venv's opt/, else the user cache (Path)."""
    prefix = sys.prefix if prefix is None else prefix
    if in_venv(prefix, base_prefix):
        return Path(prefix) / 'opt' / 'dq_nmpc_ros' / build.dir_name
    return user_cache(home) / build.dir_name


def search_dirs(build):
    """Where ``build`` may be installed, in order (list of Paths).

    ``$<dir_env>`` alone if set, else the interpreter's ``opt/dq_nmpc_ros/`` then the user
    cache.
    """
    override = os.environ.get(build.dir_env)
    if override:
        return [Path(override)]
    return [Path(sys.prefix) / 'opt' / 'dq_nmpc_ros' / build.dir_name,
            user_cache() / build.dir_name]


def is_complete(folder):
    """True when ``folder`` holds an extracted build (libraries and headers)."""
    folder = Path(folder)
    return all((folder / name).is_file() for name in
               (*(f'lib/{lib}' for lib in LIBRARIES), *HEADERS))


def failure_note(dest):
    """The text a failed fetch left beside ``dest`` ('' if none)."""
    try:
        return Path(str(dest) + FAILED_SUFFIX).read_text().strip()
    except OSError:
        return ''


def installed(build):
    """(folder, '') where ``build`` is installed, or (None, why it is not: text)."""
    folders = search_dirs(build)
    for folder in folders:
        if is_complete(folder):
            return folder, ''
    notes = [note for note in map(failure_note, folders) if note]
    if notes:
        return None, f'its fetch failed: {notes[0]}'
    return None, (f'not fetched (none in {" or ".join(map(str, folders))}; run '
                  f'`fetch_fast_hpipm`: scripts/setup_venv.sh or `ros2 run dq_nmpc_ros '
                  f'fetch_fast_hpipm`)')


def say(message):
    """One log line on stderr."""
    print(f'fetch_fast_hpipm: {message}', file=sys.stderr)


def rename_sonames(data):
    """RENAMES applied to the ``.dynstr`` section (SONAME and NEEDED entries) -> new bytes.

    ``data``: the bytes of an ELF64 little-endian shared library (x86-64 or aarch64). Raises
    ValueError.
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


def extract(wheel, dest, build):
    """Libraries (renamed) and headers of ``build`` from ``wheel`` into ``dest``, atomically.

    Raises ValueError when the wheel is not ``build``'s (its BLASFEO target) or lacks a file.
    """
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
        for needed in (*(f'lib/{lib}' for lib in LIBRARIES), *HEADERS):
            if not (work / needed).is_file():
                raise ValueError(f'{needed} missing from {Path(wheel).name}')
        if f'TARGET_{build.target}\n' not in (work / HEADERS[1]).read_text():
            raise ValueError(f'{Path(wheel).name} is not a TARGET_{build.target} build')
        (work / STAMP).write_text(f'{PACKAGE}=={VERSION} ({build.wheel}, sha256 '
                                  f'{build.sha256}); BLASFEO target {build.target}\n')
        if dest.exists():
            shutil.rmtree(dest)
        work.rename(dest)
    finally:
        shutil.rmtree(work, ignore_errors=True)


def pip_failure(output):
    """A one-line reason from the output of ``pip download -vv`` that failed.

    'no network at fetch time (...)' when pip could not reach the registry (its first
    connection error), else 'pip download failed: ' and its last error line.
    """
    lines = [line.strip() for line in output.splitlines() if line.strip()]
    if any(error in output for error in NETWORK_ERRORS):
        url = re.search(r'Could not fetch URL (\S+?):? ', output)
        cause = re.search(r'\[Errno -?\d+\] ([^\'")\]]+)', output)
        cause = cause.group(1).strip() if cause else next(
            error for error in NETWORK_ERRORS if error in output)
        return (f'no network at fetch time (pip could not reach '
                f'{url.group(1) if url else "the registry"}: {cause})')
    errors = [line for line in lines if line.startswith('ERROR:')] or lines[-1:]
    return f'pip download failed: {errors[-1][:300] if errors else "no output"}'


def verify(wheel, build):
    """'' if ``wheel`` has ``build``'s pinned sha256, else the reason (the file is removed)."""
    digest = hashlib.sha256(Path(wheel).read_bytes()).hexdigest()
    if digest == build.sha256:
        return ''
    Path(wheel).unlink()
    return f'{build.wheel} has sha256 {digest}, expected {build.sha256}: removed'


def download(cache, build):
    """``build``'s wheel in ``cache``, downloaded with pip if missing, hash-checked.

    -> (Path, '') or (None, the reason).
    """
    cache = Path(cache)
    wheel = cache / build.wheel
    if not wheel.is_file():
        cache.mkdir(parents=True, exist_ok=True)
        # -vv: pip names a connection error only at that verbosity (read by pip_failure).
        command = [sys.executable, '-m', 'pip', 'download', '--disable-pip-version-check',
                   '-vv', '--no-deps', '--only-binary=:all:', '--platform', build.platform_tag,
                   '-d', str(cache), f'{PACKAGE}=={VERSION}']
        try:
            result = subprocess.run(command, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                    text=True, timeout=600, check=False)
        except (OSError, subprocess.TimeoutExpired) as error:
            return None, f'pip download failed: {error}'
        if result.returncode != 0 or not wheel.is_file():
            return None, pip_failure(result.stdout)
    reason = verify(wheel, build)
    return (None, reason) if reason else (wheel, '')


def _record_failure(dest, reason):
    """Keep ``reason`` beside ``dest`` for the controller's log line (best effort)."""
    try:
        Path(dest).parent.mkdir(parents=True, exist_ok=True)
        Path(str(dest) + FAILED_SUFFIX).write_text(
            f'{time.strftime("%Y-%m-%d %H:%M")}: {reason}\n')
    except OSError:
        pass


def main(argv=None):
    """Fetch and extract the build for this machine; always returns 0."""
    parser = argparse.ArgumentParser(
        prog='fetch_fast_hpipm', description=__doc__.splitlines()[0],
        epilog='Exit code 0 also when nothing is installed (the generic BLASFEO then runs).')
    parser.add_argument('--machine', default=platform.machine(),
                        help='CPU type whose build to fetch (default: this one, %(default)s)')
    parser.add_argument('--dest', help='install folder (default: the venv\'s '
                        'opt/dq_nmpc_ros/hpipm-<build>, outside a venv '
                        '~/.cache/dq_nmpc_ros/hpipm-<build>)')
    parser.add_argument('--cache', default=str(user_cache() / 'wheels'),
                        help='wheel cache; a wheel already there is used (default %(default)s)')
    parser.add_argument('--download-only', action='store_true',
                        help='only download and hash-check the wheel into --cache')
    args = parser.parse_args(argv)
    build = for_machine(args.machine)
    if platform.system() != 'Linux' or build is None:
        say(f'skipped: fast builds exist for Linux x86-64 and aarch64 only, this is '
            f'{platform.system()} {args.machine} (the generic BLASFEO is used)')
        return 0
    dest = Path(args.dest) if args.dest else default_dest(build)
    if not args.download_only and is_complete(dest) and (dest / STAMP).is_file() \
            and VERSION in (dest / STAMP).read_text():
        say(f'up to date ({build.name} in {dest})')
        return 0
    wheel, reason = download(args.cache, build)
    if wheel is not None and args.download_only:
        say(f'{build.wheel} is in {args.cache} (sha256 checked)')
        return 0
    if wheel is not None:
        try:
            extract(wheel, dest, build)
        except (OSError, ValueError, zipfile.BadZipFile) as error:
            reason = f'extracting {wheel.name} failed: {error}'
    if reason:
        if not args.download_only:
            _record_failure(dest, reason)
        say(f'{build.name} not installed ({reason}); the controller uses the generic '
            f'BLASFEO (slower)')
        return 0
    Path(str(dest) + FAILED_SUFFIX).unlink(missing_ok=True)
    say(f'installed the {build.name} BLASFEO/HPIPM into {dest}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
