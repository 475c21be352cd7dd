#!/usr/bin/env bash
# Closed-loop flight with the checkout's venv (created/updated first); prints the tracking and
# timing summary. Extra args go to `python -m dq_nmpc_ros.flight`.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="$ROOT/.venv/bin/python"
bash "$ROOT/scripts/setup_venv.sh"
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"

if "$PY" -c 'import importlib.util, sys
sys.exit(0 if importlib.util.find_spec("dq_nmpc_ros.flight") else 1)'; then
    exec "$PY" -m dq_nmpc_ros.flight "$@"
fi
echo "run_flight: dq_nmpc_ros.flight not available yet; running the in-process experiment" >&2
exec "$PY" -m dq_nmpc_ros.experiments track --controller dq --trajectory circle --duration 10
