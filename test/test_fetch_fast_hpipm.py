"""scripts/fetch_fast_hpipm.py: the soname rename and the never-failing download."""

import importlib.util
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / 'scripts' / 'fetch_fast_hpipm.py'
spec = importlib.util.spec_from_file_location('fetch_fast_hpipm', SCRIPT)
fetch = importlib.util.module_from_spec(spec)
spec.loader.exec_module(fetch)


@pytest.mark.skipif(shutil.which('gcc') is None, reason='needs gcc to build a test library')
def test_rename_sonames_gives_a_loadable_library_with_the_new_name(tmp_path):
    source = tmp_path / 'f.c'
    source.write_text('int forty_two(void) { return 42; }\n')
    original = tmp_path / 'libhpipm.so'
    subprocess.run(['gcc', '-shared', '-fPIC', str(source), '-o', str(original),
                    '-Wl,-soname,libhpipm.so'], check=True)
    renamed = tmp_path / 'libdqhpm.so'
    data = fetch.rename_sonames(original.read_bytes())
    assert len(data) == original.stat().st_size
    assert b'\0libdqhpm.so\0' in data and b'\0libhpipm.so\0' not in data
    renamed.write_bytes(data)
    # Loaded in a child: in this process its soname would shadow the real libdqhpm.so.
    check = subprocess.run([sys.executable, '-c', 'import ctypes, sys; print(ctypes.CDLL('
                            'sys.argv[1]).forty_two())', str(renamed)],
                           capture_output=True, text=True, timeout=60, check=False)
    assert check.stdout.strip() == '42', check.stderr
    with pytest.raises(ValueError, match='ELF'):
        fetch.rename_sonames(b'not an elf file at all')


def test_a_failed_download_is_logged_and_does_not_fail(tmp_path):
    env = dict(os.environ, PIP_INDEX_URL='http://127.0.0.1:9/simple', PIP_RETRIES='0',
               PIP_TIMEOUT='2', PIP_NO_INPUT='1')
    env.pop('PIP_FIND_LINKS', None)
    result = subprocess.run(
        [sys.executable, str(SCRIPT), '--dest', str(tmp_path / 'dest'), '--cache',
         str(tmp_path / 'cache')], env=env, capture_output=True, text=True, timeout=300,
        check=False)
    assert result.returncode == 0, result.stderr
    assert 'not installed (pip download failed' in result.stderr
    assert 'generic BLASFEO' in result.stderr
    assert not (tmp_path / 'dest').exists()
