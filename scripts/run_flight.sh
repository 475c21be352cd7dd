#!/usr/bin/env bash
# Closed-loop flight with the checkout's venv (created/updated first); prints the tracking and
# timing summary. Extra args go to `python -m dq_nmpc_ros.tools.flight`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
bash "$ROOT/scripts/setup_venv.sh"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"

# Without arguments: the README's main job, a 20 s DQ-NMPC circle (2 m radius) at 2 m/s.
if [[ $# -eq 0 ]]; then
    set -- --trajectory circle --duration 20 --v-max 2.0 --controller dq --json out/flight.json
fi
cd "$ROOT"
exec "$PY" -m dq_nmpc_ros.tools.flight "$@"
