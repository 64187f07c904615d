#!/usr/bin/env bash
# Long soak of the real camd: tests/soak.rs (which CI runs for 3 minutes as part of the suite)
# for N minutes, its figures printed at the end. Not part of CI.
#
#   scripts/soak.sh [--minutes N]     (default 30)
set -euo pipefail
cd "$(dirname "$0")/.."

minutes=30
while [ $# -gt 0 ]; do
  case "$1" in
    --minutes) minutes=${2:?--minutes needs a number}; shift 2 ;;
    -h|--help) sed -n '2,5p' "$0" | sed 's/^# \{0,1\}//'; exit 0 ;;
    *) echo "soak: unknown argument '$1'" >&2; exit 2 ;;
  esac
done
[[ "$minutes" =~ ^[0-9]+$ ]] && [ "$minutes" -ge 1 ] || {
  echo "soak: --minutes must be a whole number of at least 1, got '$minutes'" >&2
  exit 2
}

echo "soak: $minutes minutes"
CAMD_SOAK_SECONDS=$((minutes * 60)) exec cargo test --locked --test soak -- --nocapture
