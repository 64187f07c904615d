#!/usr/bin/env bash
# Installs the armv7 (Zynq-7000 / Cortex-A9) cross toolchain on a Debian host, if missing.
#
# rustup on these machines has only the x86_64 std and cannot download another one, so the
# armv7 build uses Debian's own Rust (rustc-web/cargo-web) with Debian's armhf std
# (libstd-rust-web-dev:armhf), Debian's cross C toolchain as linker and qemu-user to run the
# armv7 test binaries. Idempotent: does nothing when everything is already there.
# Prints the tool paths it settled on (sourced by cross/env.sh).
set -euo pipefail

packages=(rustc-web cargo-web "libstd-rust-web-dev:armhf" gcc-arm-linux-gnueabihf
  libc6-dev-armhf-cross qemu-user binutils-arm-linux-gnueabihf)

missing=()
for pkg in "${packages[@]}"; do
  # dpkg-query exits non-zero for unknown packages; "install ok installed" is the only good state.
  status=$(dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null || true)
  [ "$status" = "install ok installed" ] || missing+=("$pkg")
done

if [ ${#missing[@]} -gt 0 ]; then
  echo "cross: installing ${missing[*]}"
  if [ "$(id -u)" -ne 0 ]; then
    echo "cross: need root to install packages (run as root or install: ${missing[*]})" >&2
    exit 1
  fi
  export DEBIAN_FRONTEND=noninteractive
  if ! dpkg --print-foreign-architectures | grep -qx armhf; then
    dpkg --add-architecture armhf
  fi
  apt-get update -qq
  apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

# Sanity: the tools the other scripts use must now be there.
source "$(dirname "$0")/env.sh"
for tool in "$CROSS_RUSTC" "$CROSS_CARGO" "$CROSS_LINKER" "$CROSS_QEMU" "$CROSS_OBJDUMP"; do
  if ! command -v "$tool" >/dev/null 2>&1; then
    echo "cross: expected tool '$tool' is missing after install" >&2
    exit 1
  fi
done
if [ ! -d "$CROSS_SYSROOT_LIBDIR/rustlib/$CROSS_TARGET" ]; then
  echo "cross: Debian's armhf Rust std is missing ($CROSS_SYSROOT_LIBDIR/rustlib/$CROSS_TARGET)" >&2
  exit 1
fi
echo "cross: $("$CROSS_RUSTC" --version), $("$CROSS_CARGO" --version), $("$CROSS_LINKER" --version | head -1)"
