#!/usr/bin/env bash
# Run the package on aarch64 (the paper's Jetson Orin NX) from an x86-64 machine: an arm64
# Debian bookworm chroot under qemu-user-static.
#
#   sudo bash scripts/test_arm64.sh           # every test that needs no rclpy, then a flight
#   sudo bash scripts/test_arm64.sh --smoke   # only the closed-loop flight
#   sudo bash scripts/test_arm64.sh -- -k hpipm   # extra arguments after -- go to pytest
#
# The chroot is built once and cached in ${DQ_ARM64_ROOT:-/var/cache/dq_nmpc_ros/arm64-bookworm}
# (debootstrap --foreign, then its second stage under qemu; gcc, python3, python3-dev and
# python3-venv from apt inside). pip inside the chroot cannot verify the registry's TLS chain,
# so the package's non-ROS dependencies (requirements.txt without the ROS wheels, which are
# x86-64 only, and colcon) are downloaded on this host as aarch64 wheels and installed with
# --no-index;
# the ARMv8A BLASFEO/HPIPM wheel is downloaded on the host by the package's own fetch code
# (--machine aarch64 --download-only) and extracted inside by the same code. The checkout
# (its tracked and untracked, not ignored, files) is copied in fresh on every run. Tests that
# need rclpy or the ROS message packages are left out by test/conftest.py when rclpy is not
# importable. Times under emulation are 10-30x a real ARM CPU's: they are not speeds.
#
# Needs root (chroot, mounts, binfmt_misc), and the network for the first build (apt, pip).
# Mounts are removed on exit. Environment: DQ_ARM64_ROOT (the chroot), DQ_ARM64_MIRROR
# (Debian mirror; default: the first of /etc/apt/sources.list(.d)).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
CHROOT="${DQ_ARM64_ROOT:-/var/cache/dq_nmpc_ros/arm64-bookworm}"
SUITE=bookworm
APT_PACKAGES=(gcc python3 python3-dev python3-venv)
# Inside the chroot:
VENV=/opt/dq-venv
WHEELS=/opt/dq-wheels
SRC=/opt/dq_nmpc_ros
HOST_PY="${PYTHON:-$ROOT/.venv/bin/python}"

smoke=0
pytest_args=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --smoke) smoke=1 ;;
        --) shift; pytest_args=("$@"); break ;;
        -h|--help) sed -n '2,23p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//'; exit 0 ;;
        *) echo "test_arm64: unknown argument '$1' (--smoke, --help, -- PYTEST_ARGS)" >&2
           exit 2 ;;
    esac
    shift
done

say() { echo "test_arm64: $*" >&2; }
die() { say "ERROR: $*"; exit 1; }
elapsed() { echo "$((SECONDS - start)) s"; }
start=$SECONDS

[[ $EUID -eq 0 ]] || die "needs root (chroot, mounts, binfmt_misc)"
[[ -x "$HOST_PY" ]] || die "no $HOST_PY: run scripts/setup_venv.sh first (or set PYTHON)"

# --- host tools and the aarch64 interpreter ---------------------------------------------------
if ! command -v qemu-aarch64-static >/dev/null || ! command -v debootstrap >/dev/null; then
    say "installing qemu-user-static and debootstrap on the host"
    apt-get install -y -q qemu-user-static debootstrap >/dev/null
fi
BINFMT=/proc/sys/fs/binfmt_misc
if [[ ! -e "$BINFMT/register" ]]; then
    mount -t binfmt_misc binfmt_misc "$BINFMT" || die "cannot mount binfmt_misc"
fi
if [[ ! -e "$BINFMT/qemu-aarch64" ]]; then
    # The F flag: the kernel opens the interpreter now, so it works inside the chroot too.
    say "registering qemu-aarch64 with binfmt_misc"
    grep -v '^#' /usr/lib/binfmt.d/qemu-aarch64.conf >"$BINFMT/register" \
        || die "registering qemu-aarch64 failed"
fi

mirror() {
    # The host's Debian mirror: one-line (deb URL suite ...) or deb822 (URIs: URL) sources.
    if [[ -n "${DQ_ARM64_MIRROR:-}" ]]; then echo "$DQ_ARM64_MIRROR"; return; fi
    local url
    url="$(cat /etc/apt/sources.list /etc/apt/sources.list.d/*.list 2>/dev/null \
        | awk '$1 == "deb" && $2 !~ /security/ {print $2; exit}')"
    if [[ -z "$url" ]]; then
        url="$(cat /etc/apt/sources.list.d/*.sources 2>/dev/null \
            | awk '$1 == "URIs:" && $2 !~ /security/ {print $2; exit}')"
    fi
    echo "${url:-http://deb.debian.org/debian}"
}

# --- mounts (removed on exit) -----------------------------------------------------------------
mounted=()
cleanup() {
    local i
    for ((i = ${#mounted[@]} - 1; i >= 0; i--)); do
        umount "${mounted[i]}" 2>/dev/null || umount -l "${mounted[i]}" 2>/dev/null || true
    done
    mounted=()
}
trap cleanup EXIT
trap 'exit 130' INT TERM

mount_in() {
    # $1: chroot path; rest: mount arguments. Records it for cleanup.
    local target="$1"; shift
    mkdir -p "$target"
    mount "$@" "$target"
    mounted+=("$target")
}

mount_all() {
    mount_in "$CHROOT/proc" -t proc proc
    mount_in "$CHROOT/sys" -t sysfs sysfs
    # /dev bound non-recursively and made a slave, so that the mounts below stay inside.
    mount_in "$CHROOT/dev" --bind /dev
    mount --make-rslave "$CHROOT/dev"
    mount_in "$CHROOT/dev/pts" -t devpts devpts -o newinstance,ptmxmode=0666
    mount_in "$CHROOT/dev/shm" -t tmpfs tmpfs -o mode=1777
    cp /etc/resolv.conf "$CHROOT/etc/resolv.conf"
}

in_chroot() {
    chroot "$CHROOT" /usr/bin/env -i HOME=/root LANG=C.UTF-8 TERM="${TERM:-dumb}" \
        PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin "$@"
}

# --- the chroot (cached) ----------------------------------------------------------------------
mkdir -p "$(dirname "$CHROOT")"
exec 8>"$CHROOT.lock"
flock -n 8 || die "another test_arm64.sh uses $CHROOT"
if [[ ! -f "$CHROOT/.dq_nmpc_ros-base" ]]; then
    url="$(mirror)"
    say "building the arm64 $SUITE chroot in $CHROOT from $url (once; 10-25 min under qemu)"
    rm -rf "$CHROOT"
    debootstrap --arch=arm64 --foreign --variant=minbase "$SUITE" "$CHROOT" "$url" >/dev/null \
        || die "debootstrap (first stage) failed"
    chroot "$CHROOT" /debootstrap/debootstrap --second-stage >/dev/null \
        || die "debootstrap --second-stage failed (see $CHROOT/debootstrap/debootstrap.log)"
    printf 'deb %s %s main\ndeb %s %s-updates main\n' "$url" "$SUITE" "$url" "$SUITE" \
        >"$CHROOT/etc/apt/sources.list"
    mount_all
    in_chroot apt-get update -q >/dev/null || die "apt-get update in the chroot failed"
    in_chroot env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends \
        "${APT_PACKAGES[@]}" >/dev/null || die "apt-get install ${APT_PACKAGES[*]} failed"
    in_chroot apt-get clean
    touch "$CHROOT/.dq_nmpc_ros-base"
    say "chroot built ($(elapsed))"
else
    say "chroot cached in $CHROOT"
    mount_all
fi
say "in the chroot: $(in_chroot uname -m), $(in_chroot python3 -V), $(in_chroot gcc -dumpfullversion \
    | sed 's/^/gcc /')"

# --- wheels, downloaded on the host -----------------------------------------------------------
requirements="$CHROOT$WHEELS/requirements-arm64.txt"
mkdir -p "$CHROOT$WHEELS"
# Not the ROS wheels (x86-64 only), nor colcon and catkin_pkg: colcon-core needs EmPy, which
# has no wheel (pip download --platform takes wheels only); the colcon tests skip without it.
grep -vE '^\s*(#|$)|^(ros-jazzy-|colcon-|catkin-pkg)' "$ROOT/requirements.txt" >"$requirements.new"
if ! cmp -s "$requirements.new" "$requirements"; then
    say "downloading the aarch64 wheels of $(wc -l <"$requirements.new") requirements on the host"
    "$HOST_PY" -m pip download --disable-pip-version-check -q --only-binary=:all: \
        --platform manylinux_2_28_aarch64 --platform manylinux_2_17_aarch64 \
        --platform manylinux2014_aarch64 --python-version 3.11 --implementation cp \
        -d "$CHROOT$WHEELS" -r "$requirements.new" || die "pip download (aarch64) failed"
fi
"$HOST_PY" "$ROOT/scripts/fetch_fast_hpipm.py" --machine aarch64 --download-only \
    --cache "$CHROOT$WHEELS"

# --- the venv inside ----------------------------------------------------------------------
if ! cmp -s "$requirements.new" "$CHROOT$VENV/.requirements"; then
    say "installing the wheels into $VENV (under qemu: minutes)"
    rm -rf "$CHROOT$VENV"
    in_chroot python3 -m venv "$VENV"
    # --no-compile: byte-compiling everything under qemu takes long; imports compile lazily.
    in_chroot "$VENV/bin/python" -m pip install --disable-pip-version-check -q --no-compile \
        --no-index \
        --find-links "$WHEELS" -r "$WHEELS/requirements-arm64.txt.new" \
        || die "pip install in the chroot failed"
    cp "$requirements.new" "$CHROOT$VENV/.requirements"
fi
mv "$requirements.new" "$requirements"

# --- the checkout ---------------------------------------------------------------------------
rm -rf "$CHROOT$SRC"
mkdir -p "$CHROOT$SRC"
(cd "$ROOT" && git ls-files -z --cached --others --exclude-standard \
    | tar --null -T - --ignore-failed-read -cf - 2>/dev/null) | tar -xf - -C "$CHROOT$SRC"
say "copied the checkout ($(cd "$ROOT" && git rev-parse --short HEAD)$(cd "$ROOT" \
    && git diff --quiet HEAD || echo ', with uncommitted changes')) to $SRC"
in_chroot "$VENV/bin/python" -m pip install --disable-pip-version-check -q --no-deps \
    --no-build-isolation --no-index -e "$SRC" >/dev/null || die "installing the package failed"

# The ARMv8A BLASFEO/HPIPM, through the package's own fetch code (the wheel is in $WHEELS).
in_chroot "$VENV/bin/python" "$SRC/scripts/fetch_fast_hpipm.py" --cache "$WHEELS"

run_in_src() {
    in_chroot /bin/sh -c "cd $SRC && exec \"\$@\"" sh "$@"
}

# --- tests --------------------------------------------------------------------------------
tests_rc=0
if [[ $smoke -eq 0 ]]; then
    say "running the tests that need no rclpy (pytest, under qemu: hours)"
    t0=$SECONDS
    run_in_src "$VENV/bin/python" -m pytest test -q -rs -p no:cacheprovider \
        "${pytest_args[@]}" || tests_rc=$?
    say "pytest exit code $tests_rc after $((SECONDS - t0)) s (emulated: not a speed)"
fi

# --- the closed-loop flight ---------------------------------------------------------------
say "flying: python -m dq_nmpc_ros.experiments track --trajectory circle --duration 3"
t0=$SECONDS
run_in_src "$VENV/bin/python" -m dq_nmpc_ros.experiments track --trajectory circle \
    --duration 3 --json /tmp/arm64-track.json
flight_s=$((SECONDS - t0))
run_in_src "$VENV/bin/python" - <<'PY'
import json
r = json.load(open('/tmp/arm64-track.json'))
print(f"test_arm64: flight: pos RMSE {100 * r['pos_rmse_m']:.2f} cm, ori RMSE "
      f"{r['ori_rmse_rad']:.4f} rad, statuses {r['statuses']}, BLASFEO build "
      f"{r['blasfeo_build']} ({r['blasfeo_reason']}), step p50 {r['step_ms']['p50']:.2f} ms "
      f"(emulated: not a speed)")
PY
say "flight took ${flight_s} s; total $(elapsed) (times under qemu are not speeds)"
exit "$tests_rc"
