#!/usr/bin/env bash
# Several vehicles at once, as the paper's Figures 7 and 8 show: `sitl --vehicles N` and one
# `autopilot --policy --vehicles N` process serving all N policy links (own system ids) with
# one batched inference per control step, in lockstep, all flying the world's default mission.
# Prints sitl's fleet figures, then the autopilot's.
# Usage: scripts/fleet.sh [N=16] [open|urban] [SEED=1]; POLICY=... to fly another model;
# PER_VEHICLE=1 runs one autopilot process per vehicle instead; PORTS=1 gives the one autopilot a
# link (a port) per vehicle instead of the fleet's shared one (sitl --fleet-port, autopilot
# --shared-link); SPLIT=K shares the fleet's link among K autopilot processes, each flying a
# run of system ids (their lockstep rounds can then overlap sitl's physics).
set -euo pipefail
cd "$(dirname "$0")/.."
n=${1:-16}
world=${2:-open}
seed=${3:-1}
bin=target/release
policy=${POLICY:-policies/uav.onnx}
gcs_port=${GCS_PORT:-14550}
base=${POLICY_PORT:-24600}
[[ -f "$policy" ]] || { echo "fleet: no $policy" >&2; exit 1; }
(( n >= 1 && n <= 255 )) || { echo "fleet: N must be 1..255" >&2; exit 1; }
# Ports as sitl assigns them (base + i, skipping the GCS port).
port_of() {
  local p=$((base + $1))
  if (( base <= gcs_port && p >= gcs_port )); then p=$((p + 1)); fi
  echo "$p"
}
tmp=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$tmp"
}
trap cleanup EXIT
shared=0
if [[ "${PER_VEHICLE:-0}" != 1 && "${PORTS:-0}" != 1 ]]; then shared=1; fi
if (( shared )); then policy_link=(--fleet-port "$base"); else policy_link=(--autopilot-port "$base"); fi
"$bin/sitl" --vehicles "$n" --world "$world" --seed "$seed" --default-mission --lockstep \
  --wait-for-policy --auto-start --exit-when-done --duration-s 300 \
  --udp "$gcs_port" "${policy_link[@]}" >"$tmp/sitl.out" 2>"$tmp/sitl.err" &
sitl_pid=$!
# The autopilots start once sitl's links are bound: one started before has its first datagrams
# refused and asks again only 100 ms later (a second before 2026-12-25), time that counts in
# this run's wall time (sitl's `wall_starting_s`). At most 30 s, and not past a sitl that exited.
source scripts/wait_for_line.sh
wait_for_line "$tmp/sitl.err" '^sitl: links bound' "$sitl_pid" || true
if [[ "${PER_VEHICLE:-0}" == 1 ]]; then
  for ((i = 0; i < n; i++)); do
    "$bin/autopilot" --policy "$policy" --lockstep --quiet --sysid $((1 + i)) \
      --connect "udpout:127.0.0.1:$(port_of "$i")" >"$tmp/ap$i.out" 2>&1 &
    pids+=($!)
  done
elif (( shared )); then
  k=${SPLIT:-1}
  (( k >= 1 && k <= n )) || { echo "fleet: SPLIT must be 1..N" >&2; exit 1; }
  first=1
  for ((j = 0; j < k; j++)); do
    m=$(( (n - first + 1) / (k - j) ))
    "$bin/autopilot" --policy "$policy" --lockstep --quiet --sysid "$first" --shared-link \
      --vehicles "$m" --connect "udpout:127.0.0.1:$base" >"$tmp/ap$j.out" 2>&1 &
    pids+=($!)
    first=$((first + m))
  done
else
  # One --connect per vehicle (the ports as sitl numbers them for this GCS port).
  links=()
  for ((i = 0; i < n; i++)); do links+=(--connect "udpout:127.0.0.1:$(port_of "$i")"); done
  "$bin/autopilot" --policy "$policy" --lockstep --quiet --sysid 1 "${links[@]}" \
    >"$tmp/ap0.out" 2>&1 &
  pids+=($!)
fi
status=0
wait "$sitl_pid" || status=$?
cat "$tmp/sitl.out"
for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
wait "${pids[@]}" 2>/dev/null || true
pids=()
if [[ "${PER_VEHICLE:-0}" != 1 ]]; then
  grep -E '^(links|ticks|inferences|inference_p99_us|tick_p99_us):' "$tmp/ap0.out" || true
fi
exit "$status"
