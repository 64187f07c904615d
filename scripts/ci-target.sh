#!/usr/bin/env bash
# The camera-target part of CI: armv7 build + the whole test suite under qemu-arm, the NEON
# check of the tile kernels (and the stripped binary size), the Yocto recipe checks, and the
# systemd unit checks. Each step prints its duration; the script stops at the first failure.
#
#   bash scripts/ci-target.sh            # everything
#   bash scripts/ci-target.sh units      # only the quick checks (yocto + systemd)
set -euo pipefail
cd "$(dirname "$0")/.."
repo=$(pwd)

step_start=0
step() {
  step_start=$(date +%s)
  printf '\n--- target: %s ---\n' "$*"
}
step_done() {
  echo "--- target: done in $(($(date +%s) - step_start)) s ---"
}

only=${1:-all}
printf '\n=== camera target (%s) ===\n' "$only"
# CROSS_TARGET_DIR (cross/env.sh) moves the armv7 artefacts for local runs; CI uses target/.
armv7_binary="${CROSS_TARGET_DIR:-$repo/target}/armv7-unknown-linux-gnueabihf/release/camd"

if [ "$only" = all ]; then
  step "armv7 build + whole test suite under qemu-arm (cross/test-armv7.sh)"
  # Gates CI: the build, and every test under emulation. Bounded so that a hang cannot eat
  # the CI budget: the build takes ~20 min cold and the suite ~15 min under emulation.
  timeout 55m bash cross/test-armv7.sh
  step_done

  step "NEON in the tile kernels, stripped size (cross/neon-check.sh)"
  bash cross/neon-check.sh "$armv7_binary"
  step_done
fi

step "Yocto: camd-crates.inc matches Cargo.lock; oelint-adv"
python3 yocto-recipe/gen-crates-inc.py --check
# Suppressions are inline (# nooelint: ...) with their reasons; see docs/shipping.md.
python3 -m oelint_adv --quiet --release scarthgap --mode all yocto-recipe/camd_git.bb
echo "oelint-adv: no findings"
step_done

step "systemd: systemd-analyze verify + security exposure"
# A throw-away root with the units installed where the recipe puts them, the camd binary at
# /usr/bin/camd (verify checks ExecStart= is executable) and the host's system units
# (verify resolves dependencies such as sysinit.target).
root=$(mktemp -d)
trap 'rm -rf "$root"' EXIT
mkdir -p "$root/usr/bin" "$root/usr/lib/systemd" "$root/etc/systemd/system"
cp -r /usr/lib/systemd/system "$root/usr/lib/systemd/"
cp systemd/camd.service systemd/camd.socket "$root/usr/lib/systemd/system/"
if [ -x "$armv7_binary" ]; then
  cp "$armv7_binary" "$root/usr/bin/camd"
else
  # The quick mode may run without an armv7 build: any executable serves verify.
  cp /bin/true "$root/usr/bin/camd"
fi
# verify reports unknown keys and bad values as warnings but exits 0: fail on any output.
verify_out=$(systemd-analyze verify --root="$root" camd.service camd.socket 2>&1) || {
  echo "$verify_out"
  exit 1
}
if [ -n "$verify_out" ]; then
  echo "$verify_out"
  echo "systemd-analyze verify: warnings (above) count as failures" >&2
  exit 1
fi
echo "systemd-analyze verify: camd.service camd.socket ok"
security=$(systemd-analyze security --offline=true --root="$root" --no-pager camd.service 2>&1) || true
score=$(sed -n 's/.*Overall exposure level for camd.service: \([0-9.]*\).*/\1/p' <<<"$security")
if [ -z "$score" ]; then
  echo "$security"
  echo "systemd-analyze security printed no exposure score" >&2
  exit 1
fi
grep -E '^✗' <<<"$security" || true
echo "systemd-analyze security: exposure score $score (goal <= 3.0)"
awk -v s="$score" 'BEGIN { exit !(s <= 3.0) }' || {
  echo "exposure score $score is above 3.0" >&2
  exit 1
}
step_done
