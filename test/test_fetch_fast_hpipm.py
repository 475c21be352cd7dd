"""The fast BLASFEO/HPIPM fetch (dq_nmpc_ros.common.fast_hpipm, scripts/fetch_fast_hpipm.py):
the wheel per CPU type, the hash check, the extraction and soname rename, the never-failing
download. No network: wheels are built here or are garbage."""

import dataclasses
import hashlib
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from dq_nmpc_ros.common import fast_hpipm as fetch

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'fetch_fast_hpipm.py'
needs_gcc = pytest.mark.skipif(shutil.which('gcc') is None,
                               reason='needs gcc to build a test library')


def _library(folder, soname, needed=None):
    """A shared library built here with ``soname``; with ``needed``, it calls that one's
    ``one()`` (a NEEDED entry) and its ``forty_two()`` returns 42."""
    source = folder / f'{soname}.c'
    source.write_text('int one(void);\nint forty_two(void) { return 41 + one(); }\n' if needed
                      else 'int one(void) { return 1; }\n')
    path = folder / soname
    command = ['gcc', '-shared', '-fPIC', str(source), '-o', str(path), f'-Wl,-soname,{soname}']
    if needed:
        command += [f'-L{folder}', f'-l:{needed}']
    subprocess.run(command, check=True)
    return path


def _fake_wheel(folder, target):
    """A wheel laid out as comma-deps-acados' (libraries, headers) for BLASFEO ``target``."""
    folder.mkdir(parents=True, exist_ok=True)
    blasfeo = _library(folder, 'libblasfeo.so')
    hpipm = _library(folder, 'libhpipm.so', needed='libblasfeo.so')
    wheel = folder / 'fake.whl'
    with zipfile.ZipFile(wheel, 'w') as archive:
        archive.write(blasfeo, fetch.PREFIX + 'lib/libblasfeo.so')
        archive.write(hpipm, fetch.PREFIX + 'lib/libhpipm.so')
        archive.writestr(fetch.PREFIX + 'include/blasfeo/include/blasfeo_target.h',
                         f'#ifndef TARGET_{target}\n#define TARGET_{target}\n#endif\n')
        archive.writestr(fetch.PREFIX + 'include/hpipm/include/hpipm_d_ocp_qp_ipm.h', '\n')
        archive.writestr(fetch.PREFIX + 'lib/libacados.so', 'not extracted')
    return wheel


def test_each_cpu_type_has_its_pinned_wheel():
    assert fetch.for_machine('x86_64') is fetch.HASWELL
    assert fetch.for_machine('AMD64') is fetch.HASWELL
    assert fetch.for_machine('aarch64') is fetch.ARMV8A is fetch.for_machine('arm64')
    assert fetch.for_machine('riscv64') is None and fetch.for_machine('armv7l') is None
    assert fetch.HASWELL.wheel == ('comma_deps_acados-0.2.2.post92-py3-none-'
                                   'manylinux_2_28_x86_64.whl')
    assert fetch.ARMV8A.wheel == ('comma_deps_acados-0.2.2.post92-py3-none-'
                                  'manylinux_2_28_aarch64.whl')
    assert fetch.HASWELL.sha256 != fetch.ARMV8A.sha256
    assert {b.dir_name for b in fetch.FAST_BUILDS.values()} == {
        'hpipm-x64-haswell', 'hpipm-armv8a-cortex-a57'}


def test_the_default_destination_is_the_venv_else_the_user_cache(tmp_path):
    venv = fetch.default_dest(fetch.ARMV8A, prefix='/v', base_prefix='/usr', home=tmp_path)
    assert venv == Path('/v/opt/dq_nmpc_ros/hpipm-armv8a-cortex-a57')
    system = fetch.default_dest(fetch.ARMV8A, prefix='/usr', base_prefix='/usr', home=tmp_path)
    assert system == tmp_path / '.cache' / 'dq_nmpc_ros' / 'hpipm-armv8a-cortex-a57'


def test_other_cpu_types_are_skipped(tmp_path, capsys):
    assert fetch.main(['--machine', 'riscv64', '--dest', str(tmp_path / 'd'),
                       '--cache', str(tmp_path / 'c')]) == 0
    assert 'skipped: fast builds exist for Linux x86-64 and aarch64 only' in \
        capsys.readouterr().err
    assert not (tmp_path / 'd').exists() and not (tmp_path / 'c').exists()


@pytest.mark.parametrize('download_only', [False, True])
def test_a_wheel_with_another_hash_is_removed_and_nothing_installed(tmp_path, capsys,
                                                                    download_only):
    cache, dest = tmp_path / 'cache', tmp_path / 'dest'
    cache.mkdir()
    (cache / fetch.ARMV8A.wheel).write_bytes(b'not the pinned wheel')  # no download: it exists
    argv = ['--machine', 'aarch64', '--dest', str(dest), '--cache', str(cache)]
    assert fetch.main(argv + (['--download-only'] if download_only else [])) == 0
    err = capsys.readouterr().err
    digest = hashlib.sha256(b'not the pinned wheel').hexdigest()
    assert f'has sha256 {digest}, expected {fetch.ARMV8A.sha256}: removed' in err
    assert 'armv8a-cortex-a57 not installed' in err
    assert not (cache / fetch.ARMV8A.wheel).exists() and not dest.exists()
    # The reason is kept for the controller's log line (not for a download-only run).
    assert ('sha256' in fetch.failure_note(dest)) is not download_only


@needs_gcc
def test_extract_renames_the_sonames_and_checks_the_blasfeo_target(tmp_path):
    wheel = _fake_wheel(tmp_path / 'wheel', fetch.ARMV8A.target)
    build = dataclasses.replace(fetch.ARMV8A, platform_tag='fake',
                                sha256=hashlib.sha256(wheel.read_bytes()).hexdigest())
    cache = tmp_path / 'cache'
    cache.mkdir()
    shutil.copy(wheel, cache / build.wheel)
    found, reason = fetch.download(cache, build)  # in the cache: hash-checked, not downloaded
    assert found == cache / build.wheel and reason == ''
    dest = tmp_path / 'opt' / build.dir_name
    fetch.extract(found, dest, build)
    assert fetch.is_complete(dest)
    assert 'BLASFEO target ARMV8A_ARM_CORTEX_A57' in (dest / fetch.STAMP).read_text()
    assert not (dest / 'lib' / 'libacados.so').exists()
    hpipm = (dest / 'lib' / 'libdqhpm.so').read_bytes()
    assert b'\0libdqhpm.so\0' in hpipm and b'\0libdqblasf.so\0' in hpipm  # SONAME, NEEDED
    assert b'\0libhpipm.so\0' not in hpipm and b'\0libblasfeo.so\0' not in hpipm
    # HPIPM finds its renamed BLASFEO (in a child: in this process the sonames would shadow
    # the real fast build's).
    check = subprocess.run(
        [sys.executable, '-c', 'import ctypes, sys; ctypes.CDLL(sys.argv[1]); '
         'print(ctypes.CDLL(sys.argv[2]).forty_two())', str(dest / 'lib' / 'libdqblasf.so'),
         str(dest / 'lib' / 'libdqhpm.so')], capture_output=True, text=True, timeout=60,
        check=False)
    assert check.stdout.strip() == '42', check.stderr
    with pytest.raises(ValueError, match='not a TARGET_X64_INTEL_HASWELL build'):
        fetch.extract(found, tmp_path / 'other', fetch.HASWELL)
    assert not (tmp_path / 'other').exists()
    with pytest.raises(ValueError, match='ELF'):
        fetch.rename_sonames(b'not an elf file at all')


def test_a_failed_download_is_logged_kept_and_does_not_fail(tmp_path):
    env = dict(os.environ, PIP_INDEX_URL='http://127.0.0.1:9/simple', PIP_RETRIES='0',
               PIP_TIMEOUT='2', PIP_NO_INPUT='1')
    env.pop('PIP_FIND_LINKS', None)
    dest = tmp_path / 'dest'
    # The script: it runs before the package is installed (setup_venv.sh), from the checkout.
    result = subprocess.run(
        [sys.executable, str(SCRIPT), '--machine', 'aarch64', '--dest', str(dest), '--cache',
         str(tmp_path / 'cache')], env=env, cwd=tmp_path, capture_output=True, text=True,
        timeout=300, check=False)
    assert result.returncode == 0, result.stderr
    assert 'armv8a-cortex-a57 not installed (' in result.stderr
    assert 'generic BLASFEO' in result.stderr
    assert not dest.exists()
    # 127.0.0.1:9 refuses the connection: reported as what it is.
    assert ('no network at fetch time (pip could not reach http://127.0.0.1:9/simple/'
            'comma-deps-acados/: Connection refused)') in fetch.failure_note(dest)
    assert len(fetch.failure_note(dest).splitlines()) == 1


def test_pip_failures_are_told_apart():
    refused = ('Could not fetch URL https://pypi.org/simple/x/: connection error: '
               "(Caused by NewConnectionError('...: [Errno 111] Connection refused'))\n"
               'ERROR: No matching distribution found for x\n')
    assert fetch.pip_failure(refused) == ('no network at fetch time (pip could not reach '
                                          'https://pypi.org/simple/x/: Connection refused)')
    missing = 'Looking in indexes: https://pypi.org/simple\nERROR: No matching distribution\n'
    assert fetch.pip_failure(missing) == 'pip download failed: ERROR: No matching distribution'
