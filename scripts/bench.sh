#!/usr/bin/env bash
# `make bench`: every benchmark figure of the README, as `name: value` lines, in one run on
# this machine (release build). Each figure's reference is printed beside it where the issue
# names one.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

echo "# physics: L2F reference 4.8e6 vehicle-steps/s (Crazyflie, RK4 100 Hz, 256 vehicles, 2 cores)"
"$bin/sitl" bench --preset crazyflie --vehicles 256 --dt 0.01 --seconds 3

echo "# flight controller: 16 vehicles flying the default mission, then holding, in lockstep, no policy (goal >= 200)"
"$bin/sitl" --vehicles 16 --lockstep --default-mission --auto-start --duration-s 600 \
  --udp 24550 --autopilot-port 24540 2>/dev/null | grep -E "realtime_factor|vehicle_steps|missions_completed"

echo "# classical baseline: the own controller alone, default mission of each world"
for world in open urban; do
  out=$("$bin/sitl" --world "$world" --seed 1 --lockstep --default-mission --auto-start \
        --exit-when-done --udp 24551 --autopilot-port 24541 2>/dev/null)
  t=$(grep '^mission_time_s:' <<<"$out" | awk '{print $2}')
  ok=$(grep '^missions_completed:' <<<"$out" | awk '{print $2}')
  echo "baseline_time_s_$world: $t"
  echo "baseline_success_$world: $ok"
done

echo "# the shipped policy on the same missions (lockstep; goal: faster than the baseline, same success)"
if [[ -f policies/uav.onnx ]]; then
  for world in open urban; do
    "$bin/sitl" --world "$world" --seed 1 --lockstep --wait-for-policy --default-mission \
      --auto-start --exit-when-done --duration-s 300 --udp 24553 --autopilot-port 24543 \
      >"$tmp/p-$world.out" 2>/dev/null &
    sp=$!
    "$bin/autopilot" --policy policies/uav.onnx --lockstep --connect udpout:127.0.0.1:24543 \
      --quiet >/dev/null 2>&1 &
    ap=$!
    wait "$sp" || true
    kill -INT "$ap" 2>/dev/null || true
    wait "$ap" 2>/dev/null || true
    out=$(cat "$tmp/p-$world.out")
    by_policy=$(sed -n 's/^gates_passed_by_policy: //p' <<<"$out")
    crashes=$(sed -n 's/^crashes: //p' <<<"$out")
    ok=$(sed -n 's/^missions_completed: //p' <<<"$out")
    [[ "$by_policy" == 11 && "$crashes" == 0 ]] || ok=0
    echo "policy_time_s_$world: $(sed -n 's/^mission_time_s: //p' <<<"$out")"
    echo "policy_success_$world: $ok"
    echo "policy_gates_$world: $by_policy"
  done
else
  echo "# (no policies/uav.onnx: nothing to compare)"
fi

echo "# fleet: 16 vehicles fly the default open mission with the shipped policy, one autopilot process (batch inference)"
if [[ -f policies/uav.onnx ]]; then
  GCS_PORT=24554 POLICY_PORT=24600 scripts/fleet.sh 16 open 1 2>/dev/null \
    | grep -E "^(realtime_factor|missions_completed|crashes|gates_passed_by_policy|links|inferences|tick_p99_us):" \
    | sed 's/^/fleet16_/'
fi

echo "# policy runtime: the control tick (goal tick_p99_us <= 50)"
policy=policies/uav.onnx
if [[ ! -f "$policy" ]]; then
  layout=$("$bin/autopilot" --contract | sed -n 's/^obs_layout: //p')
  .venv/bin/python tests/py/autopilot_make_model.py "$tmp/mlp.onnx" mlp --layout "$layout" >/dev/null
  policy="$tmp/mlp.onnx"
  echo "# (no shipped policy: a 64-64 tanh MLP of the same size stands in)"
fi
"$bin/autopilot" --policy "$policy" --bench --ticks 20000 | grep -E "_us:"

echo "# policy link in real time: 250 Hz over loopback for 30 s, SCHED_FIFO (goal < 0.1 % missed)"
"$bin/sitl" --control-rate 250 --default-mission --udp 24552 --autopilot-port 24542 >/dev/null 2>&1 &
sitl_pid=$!
sleep 1
prio=()
if "$bin/autopilot" --help | grep -q -- --rt-priority; then prio=(--rt-priority 50); fi
out=$("$bin/autopilot" --policy "$policy" --connect udpout:127.0.0.1:24542 --rate 250 \
      --duration-s 30 --quiet "${prio[@]}" 2>"$tmp/rt.err" || true)
kill -INT "$sitl_pid" 2>/dev/null || true
wait "$sitl_pid" 2>/dev/null || true
grep -q "refused" "$tmp/rt.err" && echo "# (SCHED_FIFO refused here: normal priority)"
missed=$(sed -n 's/^missed_deadlines: //p' <<<"$out")
slots=$(sed -n 's/^timer_slots: //p' <<<"$out")
echo "realtime_250hz_timer_slots: $slots"
echo "realtime_250hz_missed_deadlines: $missed"
awk -v m="$missed" -v s="$slots" 'BEGIN { if (s > 0) printf "realtime_250hz_missed_pct: %.3f %%\n", 100 * m / s }'
grep -E "^tick_p99_us" <<<"$out" | sed 's/^/realtime_250hz_/'

echo "# training loop: SB3 PPO reference 8606 env steps/s (goal 20x = 172120)"
"$bin/train" bench --config training/configs/paper.toml --seconds 20 | grep -E "env_steps_per_s"
