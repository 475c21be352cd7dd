"""scripts/measure_scheduling.py runs, writes its JSON and refuses bad arguments."""

import json
import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parent.parent / 'scripts' / 'measure_scheduling.py'


def test_short_run_writes_sane_json(tmp_path):
    out = tmp_path / 'scheduling.json'
    result = subprocess.run([sys.executable, str(SCRIPT), '--rate-hz', '100', '--duration-s',
                             '0.5', '--processes', '2', '--json', str(out)],
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 0, result.stderr
    summary = json.loads(out.read_text())
    assert summary['rate_hz'] == 100.0 and len(summary['processes']) == 2
    for process in summary['processes']:
        # A sleep loop never runs faster than its grid, and it ran for real.
        assert 20.0 < process['achieved_rate_hz'] <= 101.0, process
        assert 0.0 <= process['time_in_stalls_fraction'] < 1.0
        assert set(process['stall_ms']) == {'p50', 'p99', 'max'}
    assert result.stdout.count(' Hz of 100 Hz') == 2


def test_bad_arguments_are_refused():
    result = subprocess.run([sys.executable, str(SCRIPT), '--rate-hz', '0'],
                            capture_output=True, text=True, timeout=60, check=False)
    assert result.returncode == 2 and '--rate-hz' in result.stderr
