#!/usr/bin/env bash
# `make demo`: the shipped policy flies the default 11-checkpoint mission, driven as a ground
# station would (examples/fly_mission.py over pymavlink), then prints a summary and writes a
# .tlog and a PNG of the flown path. Usage: scripts/demo.sh [open|urban] [SEED]
set -euo pipefail
cd "$(dirname "$0")/.."
world=${1:-open}
seed=${2:-1}
bin=target/release
out=out/demo-$world-$seed
mkdir -p "$out"
gcs_port=${GCS_PORT:-14550}
policy_port=${POLICY_PORT:-14540}
speed=${SPEED:-1}
policy=${POLICY:-policies/uav.onnx}
# SPEED (sitl --speed) is for the own controller alone: the autopilot runs in real time, and
# against a faster vehicle it would answer a fraction of its states (lockstep at a speed factor
# flies, but the ground station's track and times are the wall clock's; scripts/fleet.sh 1 flies
# a policy in lockstep).
if [[ -f "$policy" && "$speed" != 1 ]]; then
  echo "demo: SPEED=$speed needs a flight without the autopilot (POLICY=none);" \
       "a policy flies the demo in real time" >&2
  exit 2
fi

"$bin/mission" generate --world "$world" --checkpoints 11 --seed "$seed" --out "$out/mission.plan"
"$bin/mission" show "$out/mission.plan"

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  for p in "${pids[@]}"; do wait "$p" 2>/dev/null || true; done
}
trap cleanup EXIT
source scripts/wait_for_line.sh

"$bin/sitl" --udp "$gcs_port" --autopilot-port "$policy_port" --world "$world" --seed "$seed" \
  --speed "$speed" --tlog "$out/sitl.tlog" >"$out/sitl.log" 2>&1 &
pids+=($!)
# The autopilot starts once sitl's links are bound (sitl's stderr line), and the mission once
# the autopilot has the state stream, home and the airframe check and waits only for gates
# (it commands from the upload on; the vehicle hands it the gates once its stream is steady).
if ! wait_for_line "$out/sitl.log" '^sitl: links bound' "${pids[0]}"; then
  echo "demo: sitl did not start; its log:" >&2; tail -n 20 "$out/sitl.log" >&2; exit 1
fi
if [[ -f "$policy" ]]; then
  "$bin/autopilot" --policy "$policy" --connect "udpout:127.0.0.1:$policy_port" \
    >"$out/autopilot.log" 2>&1 &
  pids+=($!)
  if ! wait_for_line "$out/autopilot.log" \
    '^autopilot: \(no gate at the current mission item\|waiting for the mission\|commanding\)' \
    "${pids[1]}"; then
    echo "demo: the autopilot is not linked to the vehicle; its log:" >&2
    tail -n 20 "$out/autopilot.log" >&2; exit 1
  fi
else
  echo "demo: no policy file $policy: the flight controller's own cascaded controller flies" \
       "the mission" | tee "$out/autopilot.log"
fi

status=0
.venv/bin/python examples/fly_mission.py "$out/mission.plan" \
  --connect "udpin:127.0.0.1:$gcs_port" --tlog "$out/gcs.tlog" --track "$out/track.csv" \
  --timeout-s 300 | tee "$out/summary.txt" || status=$?

cleanup
trap - EXIT
# The autopilot's whole report (from its first figure, `links:`), whose tick and inference
# percentiles are the figures the README quotes; its log's lines before that are the flight's.
echo "--- autopilot"
if grep -q '^links: ' "$out/autopilot.log"; then
  sed -n '/^links: /,$p' "$out/autopilot.log"
else
  tail -n 20 "$out/autopilot.log"
fi
echo "--- sitl"; tail -n 20 "$out/sitl.log"
"$bin/mission" show "$out/mission.plan" --track "$out/track.csv" --png "$out/flight.png" >/dev/null
echo "wrote: $out/gcs.tlog $out/sitl.tlog $out/flight.png $out/summary.txt"
exit "$status"
