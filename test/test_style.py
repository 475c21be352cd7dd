"""Style (ruff with ruff.toml) and licence consistency."""

import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parent.parent
RUFF_CONFIG = CHECKOUT / 'ruff.toml'
CHECKED = ('dq_nmpc_ros', 'test', 'launch', 'setup.py')


def ruff(*args, cwd=CHECKOUT):
    """Run the venv's ruff (``python -m ruff``) with the project config."""
    return subprocess.run(
        [sys.executable, '-m', 'ruff', 'check', '--config', str(RUFF_CONFIG), '--no-cache',
         '--output-format', 'concise', *args],
        cwd=cwd, stdin=subprocess.DEVNULL, capture_output=True, text=True, timeout=120)


def test_ruff_clean():
    targets = [name for name in CHECKED if (CHECKOUT / name).exists()]
    assert 'dq_nmpc_ros' in targets and 'setup.py' in targets
    result = ruff(*targets)
    assert result.returncode == 0, (
        f'ruff found style violations (fix them, or run `.venv/bin/ruff check --fix`):\n'
        f'{result.stdout}{result.stderr}')


def test_ruff_config_catches_violations(tmp_path):
    # The style test must be able to fail: long line, unused import, missing docstrings.
    bad = tmp_path / 'bad_module.py'
    bad.write_text('import os\n\n\ndef f():\n    return "' + 'x' * 95 + '"\n')
    result = ruff(str(bad), cwd=tmp_path)
    assert result.returncode == 1, result.stdout + result.stderr
    for code in ('E501', 'F401', 'D100', 'D103'):
        assert code in result.stdout, f'{code} not reported:\n{result.stdout}'
    fine = tmp_path / 'fine_module.py'
    fine.write_text('"""A module."""\n\n\ndef f():\n    """Return one."""\n    return 1\n')
    assert ruff(str(fine), cwd=tmp_path).returncode == 0


def test_line_length_99_is_the_limit(tmp_path):
    ok = tmp_path / 'ok.py'
    ok.write_text('"""M."""\n\nX = "' + 'x' * 93 + '"\n')  # 99 characters
    too_long = tmp_path / 'too_long.py'
    too_long.write_text('"""M."""\n\nX = "' + 'x' * 94 + '"\n')  # 100 characters
    assert ruff(str(ok), cwd=tmp_path).returncode == 0
    assert 'E501' in ruff(str(too_long), cwd=tmp_path).stdout


def test_licence_is_apache_2_everywhere():
    root = ET.parse(CHECKOUT / 'package.xml').getroot()
    assert [e.text.strip() for e in root.findall('license')] == ['Apache-2.0']
    text = (CHECKOUT / 'LICENSE').read_text()
    assert 'Apache License' in text and 'Version 2.0, January 2004' in text
    assert 'TERMS AND CONDITIONS FOR USE, REPRODUCTION, AND DISTRIBUTION' in text
    sections = ['1. Definitions.', '2. Grant of Copyright License.',
                '3. Grant of Patent License.', '4. Redistribution.',
                '5. Submission of Contributions.', '6. Trademarks.',
                '7. Disclaimer of Warranty.', '8. Limitation of Liability.',
                '9. Accepting Warranty or Additional Liability.', 'END OF TERMS AND CONDITIONS',
                'APPENDIX: How to apply the Apache License to your work.']
    missing = [s for s in sections if s not in text]
    assert not missing, f'LICENSE is not the full Apache-2.0 text: missing {missing}'
    assert "license='Apache-2.0'" in (CHECKOUT / 'setup.py').read_text()
