#!/bin/bash
# hil-vcan.sh - the canmon rig on real SocketCAN: boot the vcan VM (run-in-vm.sh), run candump,
# canmon monitor and canmon emulate on vcan0 inside it (inside.sh), then check on the host that
# candump's log replays to the same SensorHealth frames as the live monitor sent (check.py).
#
# usage: tools/vcan-vm/hil-vcan.sh [OUTDIR]        (default OUTDIR: out/vcan-vm under the repo)
# env:   PYTHON     the venv python, by its venv path (default: <repo>/.venv/bin/python)
#        LOAD_FPS   extra cangen frames/s (id 0x7F0) on vcan0 (default 100: 300 sensor + 100 = 400 frames/s)
#        SCENARIO   emulator scenario (default: flight.toml here)
#        MODEL      ONNX model for the monitor and the replay (default: the shipped models/ one)
#        PHASE_B=0  skip the second phase (canplayer plays the flight at exactly 300 frames/s, + the load)
#        HOST_REPLAY=1  also replay candump.log on the host and compare
#        VCANVM_*   see run-in-vm.sh (VCANVM_TIMEOUT defaults to 600 here, VCANVM_LOG to OUTDIR/console.log)
# exit status: 0 pass, 1 a check failed, 120 the host cannot run the VM, 124 timeout, 125 the VM did not boot;
#        OUTDIR/vcan-result.json is written whenever the VM ran: a run that did not finish says the stage it reached
set -u
HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
PY="${PYTHON:-$ROOT/.venv/bin/python}"
case "$PY" in /*) ;; *) PY="$PWD/$PY";; esac   # absolute, but not resolved: the venv is found through its path
OUT="${1:-$ROOT/out/vcan-vm}"
mkdir -p "$OUT" && OUT="$(cd "$OUT" && pwd)"
rm -f "$OUT"/*.log "$OUT"/*.json "$OUT"/*.out "$OUT"/*.err "$OUT"/*.txt  # a fresh run
SCEN="${SCENARIO:-$HERE/flight.toml}"
PLAYER=-
if [ "${PHASE_B:-1}" != 0 ]; then
  PLAYER="$OUT/player.log"
  "$PY" "$HERE/player_log.py" "$SCEN" "$PLAYER" 0 || exit 1   # the load comes from cangen
fi
TIMEOUT="${VCANVM_TIMEOUT:-600}"
CONSOLE="${VCANVM_LOG:-$OUT/console.log}"
t0=$(date +%s.%N)
VCANVM_RW="$OUT" VCANVM_TIMEOUT="$TIMEOUT" VCANVM_LOG="$CONSOLE" "$HERE/run-in-vm.sh" \
  "$(printf '%q ' sh "$HERE/inside.sh" "$PY" "$OUT" "$SCEN" "${LOAD_FPS:-100}" "${MODEL:--}" "$PLAYER")"
rc=$?
wall=$(awk -v a="$t0" -v b="$(date +%s.%N)" 'BEGIN { printf "%.1f", b - a }')
echo "hil-vcan: VM command exited $rc after ${wall} s wall"
[ $rc -eq 120 ] && exit 120
"$PY" "$HERE/check.py" "$OUT" --vm-rc "$rc" --vm-wall "$wall" --timeout "$TIMEOUT" --console "$CONSOLE" \
  ${HOST_REPLAY:+--host-replay} ${MODEL:+--model "$MODEL"}
crc=$?
case $rc in 124|125) exit $rc;; esac   # check.py has said the stage the run reached
exit $crc
