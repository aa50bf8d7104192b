#!/usr/bin/env bash
# Run a command and append its wall-clock time to a JSON-lines log (the `make reproduce` split).
#   scripts/timed.sh LOG STAGE -- command ...
# A stage rerun after a stop appends another line; the split sums the lines of each stage.
# A hard stop (SIGKILL, a machine going away) cannot be trapped, so while the command runs a
# heartbeat file LOG.running holds the stage and its elapsed time (updated every HEARTBEAT_S
# seconds); the next call folds a left-over heartbeat into the log as an `"exit": "killed"` line,
# so the time of interrupted stages is counted too (to within one heartbeat).
# HEARTBEAT_DIR puts the heartbeat elsewhere (as <log's folder name>.<log's name>.running): the
# Makefile points it at RUNS, which outlives the work tree where LOG lives.
set -euo pipefail
log="$1"; stage="$2"; shift 3
if [ -n "${HEARTBEAT_DIR:-}" ]; then
  mkdir -p "$HEARTBEAT_DIR"
  beat="$HEARTBEAT_DIR/$(basename "$(dirname "$log")").$(basename "$log").running"
else
  beat="$log.running"
fi
every="${HEARTBEAT_S:-30}"
mkdir -p "$(dirname "$log")"

line() {  # stage seconds exit [finished, default now]
  printf '{"stage": "%s", "seconds": %.1f, "exit": %s, "finished": "%s", "host": "%s", "cores": %d}\n' \
    "$1" "$2" "$3" "${4:-$(date -u +%FT%TZ)}" "$(hostname)" "$(nproc)"
}
elapsed() { awk -v a="$1" -v b="$(date +%s.%N)" 'BEGIN { print b - a }'; }

for left in "$beat" "$log.running"; do  # "STAGE SECONDS" of a run that never finished (also where
  if [ -s "$left" ]; then               # a run without HEARTBEAT_DIR left it)
    read -r old_stage old_seconds < "$left" || true
    last_beat=$(date -u -r "$left" +%FT%TZ)  # when it was last seen alive, not now
    [ -n "${old_stage:-}" ] && line "$old_stage" "${old_seconds:-0}" '"killed"' "$last_beat" >> "$log"
    rm -f "$left"
  fi
done

t0=$(date +%s.%N)
parent=$$
( while sleep "$every" && kill -0 "$parent" 2>/dev/null; do  # dies with this script
    printf '%s %s\n' "$stage" "$(elapsed "$t0")" > "$beat.tmp" && mv -f "$beat.tmp" "$beat"
  done ) </dev/null >/dev/null 2>&1 &  # holds no pipe of the caller open while its `sleep` ends
ticker=$!
printf '%s 0\n' "$stage" > "$beat"
status=0
"$@" || status=$?
pkill -P "$ticker" sleep 2>/dev/null || true
kill "$ticker" 2>/dev/null || true
wait "$ticker" 2>/dev/null || true
line "$stage" "$(elapsed "$t0")" "$status" >> "$log"
rm -f "$beat" "$beat.tmp"
exit $status
