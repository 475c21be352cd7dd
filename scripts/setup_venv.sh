#!/usr/bin/env bash
# Create (if missing) and fill the checkout's virtual environment .venv.
#
# Idempotent: installs requirements.txt and the package itself (editable, --no-deps) only
# when the stamp file (a hash of requirements.txt + setup.py) differs from the last
# successful install. Needs only Python >= 3.11 with pip and venv; choose the interpreter
# with PYTHON=/path/to/python3 (default: python3).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
VENV_PY="$VENV/bin/python"
STAMP="$VENV/.dq_nmpc_ros-setup.stamp"
PYTHON="${PYTHON:-python3}"

say() { echo "setup_venv: $*" >&2; }
die() { say "ERROR: $*"; exit 1; }

require_311() {
    # $1: interpreter. Fails with a clear message unless it is Python >= 3.11.
    "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' 2>/dev/null \
        || die "Python >= 3.11 is required; '$1' is $("$1" -V 2>&1 || echo 'not runnable')." \
               "Set PYTHON=/path/to/python3.11 (or newer)."
}

if [[ ! -x "$VENV_PY" ]]; then
    command -v "$PYTHON" >/dev/null 2>&1 \
        || die "no '$PYTHON' found; install Python >= 3.11 or set PYTHON=/path/to/python3"
    require_311 "$PYTHON"
    say "creating $VENV with $("$PYTHON" -V 2>&1)"
    t0=$SECONDS
    "$PYTHON" -m venv "$VENV" \
        || die "'$PYTHON -m venv' failed (on Debian/Ubuntu: apt install python3-venv)"
    say "venv created in $((SECONDS - t0)) s"
fi
require_311 "$VENV_PY"

# One installer at a time (several engineers share a checkout).
if command -v flock >/dev/null 2>&1; then
    exec 9>"$VENV/.dq_nmpc_ros-setup.lock"
    flock 9
fi

if command -v sha256sum >/dev/null 2>&1; then
    want="$(cat "$ROOT/requirements.txt" "$ROOT/setup.py" | sha256sum | cut -d' ' -f1)"
else
    want="$("$PYTHON" -c 'import hashlib, sys
h = hashlib.sha256()
for name in sys.argv[1:]:
    h.update(open(name, "rb").read())
print(h.hexdigest())' "$ROOT/requirements.txt" "$ROOT/setup.py")"
fi

# The fast BLASFEO/HPIPM for this CPU (x86-64 Haswell or aarch64 ARMv8A) for the direct HPIPM
# binding (optional: on any failure the controller uses CasADi's generic build and logs why;
# this step never fails the setup).
"$VENV_PY" "$ROOT/scripts/fetch_fast_hpipm.py" \
    || say "fetching the fast BLASFEO/HPIPM failed; the generic build will be used"

if [[ -f "$STAMP" && "$(cat "$STAMP")" == "$want" ]]; then
    say "up to date ($VENV)"
    exit 0
fi

t0=$SECONDS
say "installing requirements.txt into $VENV"
rm -f "$STAMP"
"$VENV_PY" -m pip install --disable-pip-version-check -q -r "$ROOT/requirements.txt"
say "installing dq_nmpc_ros (editable)"
"$VENV_PY" -m pip install --disable-pip-version-check -q --no-deps --no-build-isolation \
    -e "$ROOT"
echo "$want" >"$STAMP"
say "done in $((SECONDS - t0)) s"
