"""Which BLASFEO/HPIPM build runs: the pure choice (machine, CPU flags, what is installed,
compiler) and where :func:`select` looks for the fetched builds."""

import platform
import sys

import pytest

from dq_nmpc_ros.common import fast_hpipm
from dq_nmpc_ros.controllers import hpipm_build

X86_FLAGS = frozenset({'fpu', 'sse2', 'pni', 'avx', 'avx2', 'fma', 'bmi2'})
#: A Jetson Orin's (Cortex-A78AE) Features line.
ORIN_FEATURES = frozenset('fp asimd evtstrm aes pmull sha1 sha2 crc32 atomics fphp asimdhp '
                          'cpuid asimdrdm lrcpc dcpop asimddp uscat ilrcpc flagm'.split())
BOTH = {'x64-haswell': '', 'armv8a-cortex-a57': ''}


def test_each_cpu_type_gets_its_fast_build_when_it_has_the_flags_and_it_is_installed():
    name, reason = hpipm_build.choose('x86_64', X86_FLAGS, BOTH)
    assert name == 'x64-haswell' and reason == 'the CPU has pni, avx, avx2, fma'
    name, reason = hpipm_build.choose('aarch64', ORIN_FEATURES, BOTH)
    assert name == 'armv8a-cortex-a57' and reason == 'the CPU has fp, asimd'
    assert hpipm_build.choose('arm64', ORIN_FEATURES, BOTH)[0] == 'armv8a-cortex-a57'
    # qemu-user shows the host's /proc/cpuinfo: no Features line; AArch64's baseline holds.
    name, reason = hpipm_build.choose('aarch64', None, BOTH)
    assert name == 'armv8a-cortex-a57' and 'no Features' in reason and 'baseline' in reason


@pytest.mark.parametrize('machine, flags, installed, compiler, requested, expected', [
    ('x86_64', X86_FLAGS - {'avx2', 'fma'}, BOTH, True, 'auto', 'the CPU lacks avx2, fma'),
    ('x86_64', None, BOTH, True, 'auto', 'the CPU lacks pni, avx, avx2, fma'),
    ('aarch64', ORIN_FEATURES - {'asimd'}, BOTH, True, 'auto', 'the CPU lacks asimd'),
    ('riscv64', frozenset(), BOTH, True, 'auto', 'no fast BLASFEO build for the CPU type '
                                                 'riscv64'),
    ('x86_64', X86_FLAGS, {}, True, 'auto', 'x64-haswell BLASFEO not used: not fetched'),
    ('aarch64', ORIN_FEATURES, {'armv8a-cortex-a57': 'its fetch failed: no network at fetch '
                                                     'time'}, True, 'auto',
     'armv8a-cortex-a57 BLASFEO not used: its fetch failed: no network at fetch time'),
    ('x86_64', X86_FLAGS, BOTH, False, 'auto', 'no C compiler'),
    ('aarch64', ORIN_FEATURES, BOTH, False, 'generic', 'no C compiler'),
    ('x86_64', X86_FLAGS, BOTH, True, 'generic', 'requested'),
    ('aarch64', ORIN_FEATURES, BOTH, True, 'x64-haswell', 'the CPU is aarch64, it is for '
                                                          'x86_64'),
])
def test_otherwise_the_generic_build_and_the_reason(machine, flags, installed, compiler,
                                                     requested, expected):
    name, reason = hpipm_build.choose(machine, flags, installed, compiler, requested)
    assert name == 'generic'
    assert reason.startswith(expected) or expected in reason, reason
    if requested != 'generic' or not compiler:
        assert reason.endswith('slower QPs')


THIS_BUILD = fast_hpipm.for_machine(platform.machine())
needs_a_fast_build_type = pytest.mark.skipif(THIS_BUILD is None,
                                             reason=f'no fast build for {platform.machine()}')


def _fake_build(folder):
    """The files select() looks for (not loadable: select only checks they exist)."""
    for name in (*(f'lib/{lib}' for lib in fast_hpipm.LIBRARIES), *fast_hpipm.HEADERS):
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text('')
    return folder


@needs_a_fast_build_type
def test_select_says_where_it_looked_and_repeats_a_failed_fetch(tmp_path, monkeypatch):
    folder = tmp_path / THIS_BUILD.dir_name
    monkeypatch.setenv(THIS_BUILD.dir_env, str(folder))
    monkeypatch.setattr(hpipm_build.codegen, 'compiler', lambda: 'gcc')
    chosen = hpipm_build.select('auto')
    assert chosen.name == 'generic'
    if 'lacks' in chosen.reason:
        pytest.skip(f'this CPU cannot run {THIS_BUILD.name}: {chosen.reason}')
    assert 'not fetched' in chosen.reason and str(folder) in chosen.reason
    note = tmp_path / (THIS_BUILD.dir_name + fast_hpipm.FAILED_SUFFIX)
    note.write_text('2026-12-25 08:00: no network at fetch time (pip download: ...)\n')
    chosen = hpipm_build.select('auto')
    assert chosen.name == 'generic'
    assert 'its fetch failed: 2026-12-25 08:00: no network at fetch time' in chosen.reason
    assert hpipm_build.select('generic').reason == 'requested'


@needs_a_fast_build_type
def test_select_finds_a_build_in_the_user_cache_after_the_venv(tmp_path, monkeypatch):
    monkeypatch.delenv(THIS_BUILD.dir_env, raising=False)
    monkeypatch.setattr(sys, 'prefix', str(tmp_path / 'prefix'))
    monkeypatch.setenv('HOME', str(tmp_path / 'home'))
    monkeypatch.setattr(hpipm_build.codegen, 'compiler', lambda: 'gcc')
    if 'lacks' in hpipm_build.select('auto').reason:
        pytest.skip(f'this CPU cannot run {THIS_BUILD.name}')
    cached = _fake_build(tmp_path / 'home' / '.cache' / 'dq_nmpc_ros' / THIS_BUILD.dir_name)
    chosen = hpipm_build.select('auto')
    assert chosen.name == THIS_BUILD.name and chosen.lib_dir == cached / 'lib'
    assert chosen.reason.endswith(str(cached))
    in_venv = _fake_build(tmp_path / 'prefix' / 'opt' / 'dq_nmpc_ros' / THIS_BUILD.dir_name)
    assert hpipm_build.select('auto').lib_dir == in_venv / 'lib'
    # Both headers folders are passed to the compiler, the libraries by file name.
    flags = hpipm_build.select('auto').compile_flags()
    assert f'-I{in_venv}/include/blasfeo/include' in flags and '-l:libdqhpm.so' in flags
