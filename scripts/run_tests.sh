#!/usr/bin/env bash
# Run the test suite with the checkout's venv (created/updated first). Extra args go to pytest.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_venv.sh"
cd "$ROOT"
exec "$ROOT/.venv/bin/python" -m pytest test -q -rs --durations=25 "$@"
