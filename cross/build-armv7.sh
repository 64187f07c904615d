#!/usr/bin/env bash
# Cross-builds the camd release binary for the camera: armv7-unknown-linux-gnueabihf, tuned
# for the Zynq-7000's Cortex-A9 with NEON (see cross/env.sh for the flags).
#
#   cross/build-armv7.sh            -> target/armv7-unknown-linux-gnueabihf/release/camd
#
# Extra arguments go to cargo build. Uses Debian's rustc/cargo (1.96) and the same Cargo.lock
# (--locked) as the x86_64 build.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bash "$here/install-armv7-toolchain.sh" >/dev/null
source "$here/env.sh"
cross_export_cargo_env
cd "$CROSS_REPO"
"$CROSS_CARGO" build --locked --release --target "$CROSS_TARGET" -p camd --bin camd "$@"
binary="$CARGO_TARGET_DIR/$CROSS_TARGET/release/camd"
echo "cross: built $binary ($(stat -c %s "$binary") bytes unstripped)"
