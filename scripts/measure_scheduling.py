"""How steadily this machine runs a fixed-rate loop: the ceiling for the controller's timer mode.

``python scripts/measure_scheduling.py [--rate-hz 200] [--duration-s 10] [--processes 2]
[--json out/bench/scheduling.json]``

No ROS and no solver: each of ``--processes`` processes (default one per core) runs a loop
that sleeps until the next period of a fixed grid and records when it woke, as a timer in
rclpy does (a period that is already over when the loop wakes is skipped, like rcl's timer).
It prints, per process, the achieved rate, the wake-up gaps longer than 1.5 periods
("stalls": the process did not run) and their durations, and writes them as JSON.

On a machine that runs a process whenever it is ready, the achieved rate is the set rate and
there are no stalls. A virtual machine whose virtual CPUs the host preempts shows stalls even
when idle; a timer loop in any process there cannot do better than the rate printed here.
"""

import argparse
import json
import multiprocessing
import os
import platform
import time
from pathlib import Path

import numpy as np


def run_loop(rate_hz, duration_s):
    """Fixed-grid sleep loop -> (wake times (s), skipped periods)."""
    period = 1.0 / rate_hz
    start = time.perf_counter()
    deadline = start
    wakes, skipped = [], 0
    while True:
        deadline += period
        now = time.perf_counter()
        if now > deadline:  # already late: drop the periods that are over, as rcl does
            missed = int((now - deadline) / period) + 1
            skipped += missed
            deadline += missed * period
        time.sleep(max(0.0, deadline - time.perf_counter()))
        woke = time.perf_counter()
        wakes.append(woke)
        if woke - start >= duration_s:
            return wakes, skipped


def _worker(arguments):
    rate_hz, duration_s = arguments
    wakes, skipped = run_loop(rate_hz, duration_s)
    gaps = np.diff(wakes)
    stalls = gaps[gaps > 1.5 / rate_hz]
    elapsed = wakes[-1] - wakes[0]
    return {
        'achieved_rate_hz': float((len(wakes) - 1) / elapsed),
        'skipped_periods': int(skipped),
        'stalls_per_s': float(len(stalls) / elapsed),
        'stall_ms': {'p50': float(np.median(stalls) * 1e3) if len(stalls) else 0.0,
                     'p99': float(np.percentile(stalls, 99) * 1e3) if len(stalls) else 0.0,
                     'max': float(stalls.max() * 1e3) if len(stalls) else 0.0},
        'time_in_stalls_fraction': float(stalls.sum() / elapsed),
    }


def cpu_model():
    """The CPU model string (/proc/cpuinfo), or the platform's processor name."""
    try:
        for line in Path('/proc/cpuinfo').read_text().splitlines():
            if line.startswith('model name'):
                return line.split(':', 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or 'unknown'


def main(argv=None):
    """Measure and print the timer stalls; returns the exit code."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rate-hz', type=float, default=200.0)
    parser.add_argument('--duration-s', type=float, default=10.0)
    parser.add_argument('--processes', type=int, default=os.cpu_count() or 1)
    parser.add_argument('--json', type=Path, default=None)
    args = parser.parse_args(argv)
    if not (args.rate_hz > 0 and args.duration_s > 0 and args.processes >= 1):
        parser.error('--rate-hz and --duration-s must be > 0, --processes >= 1')
    with multiprocessing.Pool(args.processes) as pool:
        results = pool.map(_worker, [(args.rate_hz, args.duration_s)] * args.processes)
    summary = {'rate_hz': args.rate_hz, 'duration_s': args.duration_s,
               'processes': results, 'cpu': cpu_model(), 'cores': os.cpu_count()}
    for index, result in enumerate(results):
        stall = result['stall_ms']
        print(f'process {index}: {result["achieved_rate_hz"]:.1f} Hz of {args.rate_hz:g} Hz, '
              f'{result["skipped_periods"]} periods skipped, {result["stalls_per_s"]:.1f} '
              f'stalls/s (p50 {stall["p50"]:.1f} ms, p99 {stall["p99"]:.1f} ms, max '
              f'{stall["max"]:.1f} ms), {100 * result["time_in_stalls_fraction"]:.1f} % of the '
              f'time in stalls')
    print(f'cpu: {summary["cpu"]}, {summary["cores"]} cores')
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=2) + '\n')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
