#!/bin/sh
# Runs INSIDE the vcan VM (started by hil-vcan.sh), on the real SocketCAN vcan0:
#   candump -L records everything; canmon monitor runs live;
#   phase A: canmon emulate flies SCENARIO; cangen adds LOAD_FPS frames/s (id 0x7F0) from its first
#            frame until the end of phase B (so the bus is never silent between the phases);
#   phase B (if PLAYER_LOG is given): MonitorReset, then canplayer plays PLAYER_LOG (exactly paced,
#            300 frames/s + the load: the monitor's capacity without the emulator's);
#   then canmon replay of candump's log.
# usage: inside.sh PYTHON OUTDIR SCENARIO LOAD_FPS MODEL|- PLAYER_LOG|-   (OUTDIR: a VCANVM_RW folder)
# Everything goes to OUTDIR; the host compares it afterwards (check.py).
set -u
PY=$1 OUT=$2 SCEN=$3 LOAD=${4:-0} MODEL=${5:--} PLAYER=${6:--}
MARG=; [ "$MODEL" != - ] && MARG="--model $MODEL"   # default: the shipped model
HERE=$(cd "$(dirname "$0")" && pwd)
GATE=/run/canmon-hil
mkdir -p $GATE
up() { cut -d' ' -f1 /proc/uptime; }
say() { echo "inside: $(up)s $*"; echo "$(up) $*" >> "$OUT/steps.txt"; }
waitfor() {  # waitfor WHAT PID SECONDS TEST...: poll TEST every 0.1 s while PID lives
  what=$1 pid=$2 secs=$3; shift 3; n=0
  until "$@"; do
    kill -0 "$pid" 2>/dev/null || { say "$what: process $pid died"; return 1; }
    n=$((n + 1)); [ $n -gt $((secs * 10)) ] && { say "$what: not within $secs s"; return 1; }
    sleep 0.1
  done
}
stop_wait() {  # stop_wait PID SECONDS: SIGTERM, SIGKILL after SECONDS; sets RC (137: had to be killed)
  kill -TERM "$1" 2>/dev/null; n=0
  while kill -0 "$1" 2>/dev/null && [ $n -lt $(($2 * 10)) ]; do sleep 0.1; n=$((n + 1)); done
  kill -0 "$1" 2>/dev/null && { say "process $1 ignored SIGTERM for $2 s: killed"; kill -KILL "$1"; }
  wait "$1"; RC=$?
}
stop_all() { for p in ${CG:-} ${EMU:-} ${REP:-} ${MON:-} ${CD:-}; do kill "$p" 2>/dev/null; done; }
: > "$OUT/steps.txt"
say "start"
ip -details link show vcan0 | head -3
"$PY" -c 'import sys, can; print("python", sys.version.split()[0], sys.executable, "prefix", sys.prefix, "python-can", can.__version__)' \
  || { say "the venv python does not run in the VM"; exit 10; }
say "python ok"

# vcan has no flow control: a reader that falls behind loses frames once its socket buffer is full.
# python-can has no receive-buffer option, so give every socket 8 MB by default (candump: -r).
echo 8388608 > /proc/sys/net/core/rmem_default && echo 16777216 > /proc/sys/net/core/rmem_max
say "rmem_default $(cat /proc/sys/net/core/rmem_default)"
# candump writes to the guest's tmpfs, a line at a time (the host copy is made at the end)
stdbuf -oL candump -L -r 8388608 vcan0 > $GATE/candump.log 2> "$OUT/candump.err" &
CD=$!
"$PY" -m canmon monitor -i socketcan -c vcan0 --no-table --log "$OUT/monitor.log" --report "$OUT/monitor.json" \
  --duration 1200 $MARG > "$OUT/monitor.out" 2> "$OUT/monitor.err" &
MON=$!
"$PY" "$HERE/gated.py" $GATE emulator -- emulate -i socketcan -c vcan0 --scenario "$SCEN" --log "$OUT/emulator.log" \
  2> "$OUT/emulator.err" &
EMU=$!
"$PY" "$HERE/gated.py" $GATE replay -- replay "$OUT/candump.log" --output "$OUT/replay.flags.log" \
  --report "$OUT/replay.json" $MARG > "$OUT/replay.out" 2>&1 &
REP=$!
waitfor "monitor ready" $MON 300 grep -Eq '^(t=[^ ]+ )?PLA=' "$OUT/monitor.out" || { cat "$OUT/monitor.err"; stop_all; exit 11; }
say "monitor ready"
waitfor "emulator ready" $EMU 300 test -e $GATE/emulator.ready || { cat "$OUT/emulator.err"; stop_all; exit 12; }
waitfor "replay ready" $REP 300 test -e $GATE/replay.ready || { cat "$OUT/replay.out"; stop_all; exit 13; }
say "emulator and replay imported"

say "flight start"
touch $GATE/emulator.go
sensor_seen() { grep -qE '^\([0-9.]+\) vcan0 10[012]#' $GATE/candump.log; }
waitfor "first sensor frame" $EMU 300 sensor_seen || { cat "$OUT/emulator.err"; stop_all; exit 14; }
say "first sensor frame"
CG=
if [ "$LOAD" -gt 0 ]; then   # only once the flight runs: the monitor's clock starts with any frame
  cangen vcan0 -I 7F0 -L 8 -D i -g $((1000 / LOAD)) &
  CG=$!
fi
wait $EMU; ERC=$?
say "flight done, emulator rc=$ERC"
# The monitor may lag behind the bus. Once it has fed every queued frame, 0.2 s of silence makes it
# let time pass by the clock: a status line with signal_lost, timed after the last sensor frame on
# the bus, says it has drained (candump's timestamps and the monitor's clock are both the kernel's;
# the monitor prints flight time, seconds since the first sensor frame, so the last one is taken as that).
drain() {
  FIRST=$(grep -m 1 -E '^\([0-9.]+\) vcan0 10[012]#' $GATE/candump.log | cut -d')' -f1 | tr -d '(')
  LAST=$(grep -E '^\([0-9.]+\) vcan0 10[012]#' $GATE/candump.log | tail -n 1 | cut -d')' -f1 | tr -d '(')
  say "$1: last sensor frame at $LAST"
  drained() { awk -v t="$LAST" -v t0="$FIRST" -F'[= ]' \
    '/^t=/ && $2 + 0 > t - t0 + 0.1 && /signal_lost/ { f = 1 } END { exit !f }' "$OUT/monitor.out"; }
  waitfor "$1: monitor drained" $MON 120 drained
  say "$1: monitor drained"
}
drain "phase A"
PRC=0
if [ "$PLAYER" != - ]; then
  cansend vcan0 1F2#FF   # MonitorReset, all channels: phase A's latched flags are cleared
  sleep 0.5
  say "phase B start: canplayer $PLAYER"
  canplayer -I "$PLAYER" vcan0=vcan0; PRC=$?
  say "phase B done, canplayer rc=$PRC"
  drain "phase B"
fi
[ -n "$CG" ] && kill $CG
stop_wait $MON 60; MRC=$RC
say "monitor stopped rc=$MRC"
sleep 0.2
stop_wait $CD 10
cp $GATE/candump.log "$OUT/candump.log"
say "candump stopped"
touch $GATE/replay.go
wait $REP; RRC=$?
say "replay done rc=$RRC"
echo "$ERC $MRC $RRC $PRC" > "$OUT/rcs.txt"
[ $ERC -eq 0 ] && [ $MRC -eq 0 ] && [ $RRC -eq 0 ] && [ $PRC -eq 0 ]
