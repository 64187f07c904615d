#!/usr/bin/env bash
# Builds camd for the camera (armv7, Cortex-A9 + NEON) and runs the whole test suite under
# qemu-arm: unit tests, integration tests (which start the armv7 camd binary) and doctests.
#
# Installs what it needs first (cross/install-armv7-toolchain.sh, cross/qemu-binfmt.sh).
# Tests are built optimised (profile armv7-test: the release profile without LTO): under
# qemu's instruction-by-instruction translation the simulator-heavy tests run 10-30x slower
# than native, and optimised code wins that back many times over. LTO is left out: it would
# re-optimise the whole crate graph once per test binary (over a dozen), which makes every
# re-run after a change slow; on a fresh machine both ways cost about the same, because
# without LTO the dependencies are built a second time. The shipped binary keeps the release
# profile's thin LTO.
# The release binary lands in target/armv7-unknown-linux-gnueabihf/release/camd.
#
# Extra arguments go to the test binaries (after --), e.g. cross/test-armv7.sh --test-threads=1
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/install-armv7-toolchain.sh"
bash "$here/qemu-binfmt.sh"
source "$here/env.sh"
cross_export_cargo_env
cd "$CROSS_REPO"

start=$(date +%s)
"$CROSS_CARGO" build --locked --release --target "$CROSS_TARGET" -p camd --bin camd
built=$(date +%s)
test_profile=(--profile armv7-test
  --config 'profile.armv7-test.inherits="release"'
  --config 'profile.armv7-test.lto=false')
"$CROSS_CARGO" test --locked "${test_profile[@]}" --target "$CROSS_TARGET" --workspace --no-run
compiled=$(date +%s)
# --no-fail-fast: one failing test binary must not hide the results of the others.
"$CROSS_CARGO" test --locked "${test_profile[@]}" --target "$CROSS_TARGET" --workspace --no-fail-fast -- "$@"
done_at=$(date +%s)
echo "cross: armv7 release build $((built - start)) s, test build $((compiled - built)) s, tests under qemu $((done_at - compiled)) s"
