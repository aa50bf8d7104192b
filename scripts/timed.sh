#!/usr/bin/env bash
# Run a command and append its wall-clock time to a JSON-lines log (the `make reproduce` split).
#   scripts/timed.sh LOG STAGE -- command ...
# A stage rerun after a stop appends another line; the split sums the lines of each stage.
set -euo pipefail
log="$1"; stage="$2"; shift 3
mkdir -p "$(dirname "$log")"
t0=$(date +%s.%N)
status=0
"$@" || status=$?
t1=$(date +%s.%N)
printf '{"stage": "%s", "seconds": %.1f, "exit": %d, "finished": "%s", "host": "%s", "cores": %d}\n' \
  "$stage" "$(awk -v a="$t0" -v b="$t1" 'BEGIN { print b - a }')" "$status" "$(date -u +%FT%TZ)" "$(hostname)" "$(nproc)" >> "$log"
exit $status
