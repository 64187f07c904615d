# Sourced by the cross/ scripts: the armv7 toolchain and the cargo settings for it.
#
# Everything is passed through environment variables (CARGO_TARGET_<TRIPLE>_*), not a
# .cargo/config.toml, so the x86_64 builds of the other engineers are untouched.
# shellcheck shell=bash

CROSS_TARGET=armv7-unknown-linux-gnueabihf
CROSS_TARGET_ENV=ARMV7_UNKNOWN_LINUX_GNUEABIHF

# Debian's Rust (package rustc-web / cargo-web): the rustup toolchain earlier on PATH has no
# armv7 std and cannot fetch one, so call Debian's binaries by absolute path.
CROSS_RUSTC=${CROSS_RUSTC:-/usr/bin/rustc}
CROSS_RUSTDOC=${CROSS_RUSTDOC:-/usr/bin/rustdoc}
CROSS_CARGO=${CROSS_CARGO:-/usr/bin/cargo}
CROSS_LINKER=${CROSS_LINKER:-arm-linux-gnueabihf-gcc}
CROSS_OBJDUMP=${CROSS_OBJDUMP:-arm-linux-gnueabihf-objdump}
CROSS_STRIP=${CROSS_STRIP:-arm-linux-gnueabihf-strip}
CROSS_QEMU=${CROSS_QEMU:-qemu-arm}
# Where qemu-user finds the armhf ld.so and libc for the dynamically linked test binaries:
# Debian's multiarch libc6:armhf in /lib/arm-linux-gnueabihf (a dependency of
# libstd-rust-web-dev:armhf). Not /usr/arm-linux-gnueabihf: that prefix has the cross
# package's ld.so, which then loads the multiarch libc.so.6 of a different build, and every
# pthread_create crashes (SIGSEGV walking an uninitialised stack-cache list).
CROSS_QEMU_SYSROOT=${CROSS_QEMU_SYSROOT:-/}
CROSS_SYSROOT_LIBDIR=$("$CROSS_RUSTC" --print sysroot 2>/dev/null || echo /usr)/lib

# Zynq-7000: dual Cortex-A9 with NEON (VFPv3-D32). The target's defaults are plain ARMv7
# with VFPv3-D16 and no NEON; the tile kernels rely on NEON for their vector loops.
CROSS_RUSTFLAGS=${CROSS_RUSTFLAGS:--C target-cpu=cortex-a9 -C target-feature=+neon}

# The armv7 release profile without the workspace's thin LTO, so that `cargo test --release`
# (cross/test-armv7.sh) shares every artefact with the shipped binary: with LTO each of the
# ~20 test binaries would be re-optimised with the whole crate graph, and a separate test
# profile would compile everything twice. The hot kernels are within one crate, where LTO
# adds nothing. Affects only the cargo runs of the cross/ scripts, not the x86_64 builds.
CROSS_RELEASE_LTO=${CROSS_RELEASE_LTO:-false}

# All armv7 artefacts live under the repo's own target/ (target/armv7-unknown-linux-gnueabihf/),
# unless the caller picked another target dir.
CROSS_REPO=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
export CARGO_TARGET_DIR=${CROSS_TARGET_DIR:-$CROSS_REPO/target}

cross_export_cargo_env() {
  export RUSTC="$CROSS_RUSTC"
  export RUSTDOC="$CROSS_RUSTDOC"
  export "CARGO_TARGET_${CROSS_TARGET_ENV}_LINKER=$CROSS_LINKER"
  export "CARGO_TARGET_${CROSS_TARGET_ENV}_RUSTFLAGS=$CROSS_RUSTFLAGS"
  export "CARGO_TARGET_${CROSS_TARGET_ENV}_RUNNER=$CROSS_QEMU -L $CROSS_QEMU_SYSROOT"
  export CARGO_PROFILE_RELEASE_LTO="$CROSS_RELEASE_LTO"
  # The C compiler for any -sys crate that builds C for the target (cc crate).
  export "CC_armv7_unknown_linux_gnueabihf=$CROSS_LINKER"
  export "AR_armv7_unknown_linux_gnueabihf=arm-linux-gnueabihf-ar"
  # Rustup's proxies must not pick the toolchain for cargo's sub-invocations.
  unset RUSTUP_TOOLCHAIN
}
