#!/usr/bin/env bash
# Builds camd for the camera (armv7, Cortex-A9 + NEON) and runs the whole test suite under
# qemu-arm: unit tests, integration tests (which start the armv7 camd binary) and doctests.
#
# Installs what it needs first (cross/install-armv7-toolchain.sh, cross/qemu-binfmt.sh).
# One optimised build serves both the tests and the camera: the tests are built with
# --release, and the armv7 release profile has no LTO (cross/env.sh), so the dependencies and
# the camd library are compiled once, and the camd the integration tests start is the binary
# that ships (target/armv7-unknown-linux-gnueabihf/release/camd). Optimised tests matter:
# under qemu's instruction translation the simulator-heavy tests run 10-30x slower than
# native. The release binary is built last: if dev-dependencies ever unified different
# features into a shared dependency, the shipped camd is the one without them.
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
"$CROSS_CARGO" test --locked --release --target "$CROSS_TARGET" --workspace --no-run
compiled=$(date +%s)
"$CROSS_CARGO" build --locked --release --target "$CROSS_TARGET" -p camd --bin camd
built=$(date +%s)
# --no-fail-fast: one failing test binary must not hide the results of the others.
"$CROSS_CARGO" test --locked --release --target "$CROSS_TARGET" --workspace --no-fail-fast -- "$@"
done_at=$(date +%s)
echo "cross: armv7 test build (with the release camd) $((compiled - start)) s," \
  "release binary $((built - compiled)) s, tests under qemu $((done_at - built)) s"
