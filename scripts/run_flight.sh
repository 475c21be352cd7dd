#!/usr/bin/env bash
# Closed-loop flight with the checkout's venv (created/updated first); prints the tracking and
# timing summary. Extra args go to `python -m dq_nmpc_ros.tools.flight`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
bash "$ROOT/scripts/setup_venv.sh"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"

# Without arguments: the README's main job, a whole flight from the floor: arm, take off to
# 1.5 m, fly the 2 m circle at 2 m/s for 20 s (config/missions/circle.yaml), land, disarm.
if [[ $# -eq 0 ]]; then
    set -- --mission circle --controller dq --json out/flight.json --plot out/flight.png
fi
cd "$ROOT"
exec "$PY" -m dq_nmpc_ros.tools.flight "$@"
