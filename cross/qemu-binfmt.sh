#!/usr/bin/env bash
# Lets the kernel run armv7 ELF binaries through qemu-arm (binfmt_misc), if it cannot yet.
#
# The test binaries run under qemu-arm as cargo's runner, but the integration tests start the
# real camd binary themselves (CARGO_BIN_EXE_camd, an armv7 executable): qemu-user passes that
# execve to the host kernel, which needs a binfmt_misc entry to hand it to qemu-arm. Needs
# root (or an already registered handler, e.g. from Debian's qemu-user-binfmt). Idempotent.
set -euo pipefail
source "$(dirname "$0")/env.sh"

probe=$(mktemp -d)
trap 'rm -rf "$probe"' EXIT
# The smallest armv7 program at hand: a shell-free check that exec of an ARM ELF works.
runs_arm() {
  printf 'int main(void){return 0;}\n' >"$probe/t.c"
  "$CROSS_LINKER" -static -O0 -o "$probe/t" "$probe/t.c" 2>/dev/null && "$probe/t" 2>/dev/null
}
if runs_arm; then
  echo "cross: armv7 binaries already run through binfmt_misc"
  exit 0
fi
if [ "$(id -u)" -ne 0 ]; then
  echo "cross: armv7 executables cannot be run directly and registering qemu-arm with binfmt_misc needs root" >&2
  echo "cross: (install Debian's qemu-user-binfmt, or run as root)" >&2
  exit 1
fi
if [ ! -e /proc/sys/fs/binfmt_misc/register ]; then
  mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
fi
qemu=$(command -v "$CROSS_QEMU")
name=camd-qemu-arm
if [ ! -e "/proc/sys/fs/binfmt_misc/$name" ]; then
  # ELF32, little endian, EM_ARM (0x28), ET_EXEC or ET_DYN; the same magic/mask as Debian's
  # qemu-user-binfmt entry for qemu-arm.
  magic='\x7fELF\x01\x01\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x02\x00\x28\x00'
  mask='\xff\xff\xff\xff\xff\xff\xff\x00\xff\xff\xff\xff\xff\xff\xff\xff\xfe\xff\xff\xff'
  printf ':%s:M::%s:%s:%s:' "$name" "$magic" "$mask" "$qemu" >/proc/sys/fs/binfmt_misc/register
fi
if ! runs_arm; then
  echo "cross: registered $name with binfmt_misc, yet an armv7 binary still does not run" >&2
  exit 1
fi
echo "cross: registered $qemu for armv7 binaries (binfmt_misc entry $name)"
