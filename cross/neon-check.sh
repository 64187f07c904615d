#!/usr/bin/env bash
# Checks that the tile processor's hot kernels in the armv7 camd binary really use NEON, and
# reports the stripped binary size (goal < 8 MB).
#
#   cross/neon-check.sh [BINARY]      (default: target/armv7-unknown-linux-gnueabihf/release/camd)
#
# The kernels' symbol patterns come from cross/neon-symbols.txt (owned by the tile-processor
# code): one extended regular expression per line, matched against demangled symbol names
# (e.g. `camd::tileproc::kernels::dtt::dct2d_8x8`); blank lines and `#` comments are ignored.
# For every pattern the script disassembles each matching function and counts NEON vector
# arithmetic: data-processing instructions (arithmetic, logic, shifts, compares, permutes) on
# q registers, or on d registers with a NEON element type (.i8/.u16/.s32/.f32 ...; VFP scalar
# maths uses s registers or .f64); moves and broadcasts (vmov/vmvn/vdup, as in memcpy or
# zeroing) do not count. Vector loads/stores (vld1/vst1...) are reported separately. It fails when the pattern file is
# missing or empty, when a pattern matches no function in the binary (renamed, inlined away,
# or not linked in), or when a pattern's functions contain no NEON arithmetic.
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
source "$here/env.sh"

binary=${1:-$CARGO_TARGET_DIR/$CROSS_TARGET/release/camd}
patterns_file=${NEON_SYMBOLS:-$here/neon-symbols.txt}
size_goal=$((8 * 1024 * 1024))

fail() {
  echo "neon-check: FAIL: $*" >&2
  exit 1
}

[ -f "$binary" ] || fail "no armv7 binary at $binary (run cross/build-armv7.sh first)"
command -v "$CROSS_OBJDUMP" >/dev/null || fail "$CROSS_OBJDUMP missing (cross/install-armv7-toolchain.sh)"
nm_tool=${CROSS_OBJDUMP%objdump}nm
if ! file_info=$("$CROSS_OBJDUMP" -f "$binary" 2>/dev/null) || ! grep -q 'elf32-littlearm' <<<"$file_info"; then
  fail "$binary is not an armv7 ELF binary"
fi

# Stripped size: what goes into the camera's root file system.
stripped=$(mktemp)
trap 'rm -f "$stripped"' EXIT
"$CROSS_STRIP" -o "$stripped" "$binary"
size=$(stat -c %s "$stripped")
size_mib=$(awk -v s="$size" 'BEGIN { printf "%.2f", s / 1048576 }')
if [ "$size" -lt "$size_goal" ]; then
  echo "neon-check: stripped binary size: $size bytes ($size_mib MiB), goal < 8 MiB: ok"
else
  echo "neon-check: stripped binary size: $size bytes ($size_mib MiB), goal < 8 MiB: OVER GOAL"
fi

[ -f "$patterns_file" ] || fail "no kernel symbol list at $patterns_file: the tile processor lists its hot-kernel symbol patterns there (one regex per line)"
mapfile -t patterns < <(sed -e 's/[[:space:]]*#.*$//' -e 's/^[[:space:]]*//' -e 's/[[:space:]]*$//' "$patterns_file" | grep -v '^$' || true)
[ ${#patterns[@]} -gt 0 ] || fail "$patterns_file lists no symbol patterns"

# Function symbols: demangled names (without the legacy-mangling hash suffix ::h<16 hex>) in
# one file, "address size" on the same line of another, so patterns match whole names.
names=$(mktemp)
ranges=$(mktemp)
trap 'rm -f "$stripped" "$names" "$ranges"' EXIT
"$nm_tool" --defined-only --demangle -S "$binary" |
  awk 'NF >= 4 && $3 ~ /^[tTwW]$/ {
         name = $4; for (i = 5; i <= NF; i++) name = name " " $i
         print $1, $2 >ranges; print name }' ranges="$ranges" |
  sed -E 's/::h[0-9a-f]+$//' >"$names"
[ -s "$names" ] || fail "$binary has no function symbols (stripped?): check the unstripped build output"

# Counts NEON arithmetic and vector memory instructions in one address range.
count_neon() {
  local start=$1 stop=$2
  "$CROSS_OBJDUMP" -d --no-show-raw-insn --start-address="$start" --stop-address="$stop" "$binary" |
    awk '
      /^[[:space:]]+[0-9a-f]+:/ {
        insns++
        line = $0; sub(/^[[:space:]]+[0-9a-f]+:[[:space:]]+/, "", line)
        split(line, part, /[[:space:]]+/); op = part[1]; args = substr(line, length(op) + 1)
        sub(/;.*/, "", args); sub(/@.*/, "", args)
        if (op !~ /^v/) next
        if (op ~ /^v(ld|st)[1-4]/) { mem++; next }
        if (op ~ /^v(ldr|str|ldm|stm|push|pop|mrs|msr)/) next
        base = op; sub(/\..*/, "", base)
        # Register moves and broadcasts (zeroing, memcpy) say nothing about vectorised maths.
        if (base ~ /^v(mov|mvn|dup)[a-z]*$/) next
        if (args ~ /(^|[^a-z0-9])q[0-9]+/) { neon++; next }
        if (args ~ /(^|[^a-z0-9])d[0-9]+/ && op ~ /\.(i|s|u|p)(8|16|32|64)|\.f32/ && op !~ /\.f64/ && args !~ /(^|[^a-z0-9])s[0-9]+/) neon++
      }
      END { printf "%d %d %d\n", neon + 0, mem + 0, insns + 0 }'
}

status=0
grand=0
for pattern in "${patterns[@]}"; do
  matches=$(grep -nE -- "$pattern" "$names" | cut -d: -f1 || true)
  if [ -z "$matches" ]; then
    echo "neon-check: pattern '$pattern': no function in the binary matches (renamed, inlined, or not linked into camd?)"
    status=1
    continue
  fi
  pattern_neon=0
  for line in $matches; do
    read -r addr size < <(sed -n "${line}p" "$ranges")
    name=$(sed -n "${line}p" "$names")
    start=$((16#$addr))
    stop=$((start + 16#$size))
    read -r neon mem insns < <(count_neon "$start" "$stop")
    printf 'neon-check:   %6d NEON ops %5d vector ld/st %6d insns  %s\n' "$neon" "$mem" "$insns" "$name"
    pattern_neon=$((pattern_neon + neon))
  done
  if [ "$pattern_neon" -eq 0 ]; then
    echo "neon-check: pattern '$pattern': its functions contain no NEON vector arithmetic"
    status=1
  else
    echo "neon-check: pattern '$pattern': $pattern_neon NEON vector instructions"
  fi
  grand=$((grand + pattern_neon))
done

[ "$status" -eq 0 ] || fail "hot kernels without NEON (see above); $grand NEON instructions in total"
echo "neon-check: ok: ${#patterns[@]} kernel patterns, $grand NEON vector instructions"
