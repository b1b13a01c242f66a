#!/usr/bin/env bash
# `make bench`: every benchmark figure of the README, as `name: value` lines, in one run on
# this machine (release build). Each figure's reference is printed beside it where the issue
# names one.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

echo "# physics (issue 19): sitl bench against L2F's own batched physics (the l2f package: Crazyflie, RK4 100 Hz, 256 vehicles, all cores), 3 rounds alternating in this run (goal >= 2x)"
"$bin/sitl" bench --preset crazyflie --vehicles 256 --dt 0.01 --seconds 3
scripts/physics_vs_l2f.sh 3 256 3
echo "# physics (issue 19): the cost per vehicle-step from 16 to 4096 vehicles (goal: flat)"
for n in 16 64 256 1024 4096; do
  "$bin/sitl" bench --preset crazyflie --vehicles "$n" --dt 0.01 --seconds 2 \
    | sed -n "s/^ns_per_vehicle_step: /physics${n}_ns_per_vehicle_step: /p"
done

echo "# flight controller: 16 vehicles flying the default mission, then holding, in lockstep, no policy (goal >= 200)"
"$bin/sitl" --vehicles 16 --lockstep --default-mission --auto-start --duration-s 600 \
  --udp 24550 --autopilot-port 24540 2>/dev/null | grep -E "realtime_factor|vehicle_steps|missions_completed"

echo "# the shipped policy against the classical baseline (the own controller alone), default missions of seeds 1-10 per world, lockstep (goal: faster, same success)"
if [[ -f policies/uav.onnx ]]; then
  scripts/compare.sh 1 10 | grep -v '^#'
else
  echo "# (no policies/uav.onnx: nothing to compare)"
fi

echo "# robustness (issue 17): the shipped policies (the default uav of the robust curriculum, uav_nominal and uav_stack) and the baseline under each perturbation, default missions of seeds 1-20 per world, lockstep (goal: policy >= 0.95 everywhere, no more crashes than the baseline, faster)"
for model in uav uav_nominal uav_stack; do
  if [[ -f "policies/$model.onnx" ]]; then
    .venv/bin/python scripts/robustness.py --first 1 --last 20 --jobs 2 \
      --policy "policies/$model.onnx" 2>/dev/null | sed "s/^/${model}_/"
  fi
done

echo "# fleet: 16 vehicles fly the default open mission with the shipped policy, one autopilot process (batch inference) on the fleet's shared link; fleet16_ports_: a port per vehicle, the reference"
if [[ -f policies/uav.onnx ]]; then
  GCS_PORT=24554 POLICY_PORT=24600 scripts/fleet.sh 16 open 1 2>/dev/null \
    | grep -E "^(realtime_factor|missions_completed|crashes|gates_passed_by_policy|links|inferences|tick_p99_us):" \
    | sed 's/^/fleet16_/'
  PORTS=1 GCS_PORT=24554 POLICY_PORT=24600 scripts/fleet.sh 16 open 1 2>/dev/null \
    | sed -n -e 's/^realtime_factor: \(.*\)/fleet16_ports_realtime_factor: \1 x/p'
fi

echo "# fleets (issue 19): the physics alone at a fleet's rate (px4_quad, 1 kHz, 256 vehicles, all cores); 255 vehicles at 100x real time need 25500000 vehicle-steps/s of it"
"$bin/sitl" bench --preset px4_quad --vehicles 256 --dt 0.001 --seconds 3 \
  | sed -n -e 's/^steps_per_s: /physics_fleet_rate_steps_per_s: /p' \
    -e 's/^ns_per_vehicle_step: /physics_fleet_rate_ns_per_vehicle_step: /p'
echo "# fleets (issue 19): the own controller, lockstep, the default open mission flown to its end by 16, 64 and 255 vehicles in one sitl (goal: 255 at >= 100x real time)"
for n in 16 64 255; do
  "$bin/sitl" --vehicles "$n" --lockstep --default-mission --auto-start --exit-when-done \
    --udp 24556 --autopilot-port 24700 2>/dev/null \
    | sed -n -e "s/^realtime_factor: \(.*\)/fleet_own${n}_realtime_factor: \1 x/p" \
      -e "s/^missions_completed: \(.*\)/fleet_own${n}_missions_completed: \1 missions/p"
done

echo "# fleet (issue 19): 255 vehicles flown by one batched autopilot (one inference per tick for all the states waiting) on the shared link, lockstep, the default open mission (goal >= 20x real time); fleet255_wall_*: where sitl's wall time went (starting: until the autopilot was heard; stepping the vehicles, sending, waiting for the autopilot's commands); fleet255_ports_: a port per vehicle, the reference"
if [[ -f policies/uav.onnx ]]; then
  GCS_PORT=24558 POLICY_PORT=25000 scripts/fleet.sh 255 open 1 2>/dev/null \
    | sed -n -e 's/^realtime_factor: \(.*\)/fleet255_realtime_factor: \1 x/p' \
      -e 's/^\(missions_completed\|crashes\|links\|inferences\|ticks\): \(.*\)/fleet255_\1: \2/p' \
      -e 's/^wall_\(starting\|stepping\|sending\|waiting\)_s: \(.*\)/fleet255_wall_\1: \2 s/p'
  PORTS=1 GCS_PORT=24558 POLICY_PORT=25000 scripts/fleet.sh 255 open 1 2>/dev/null \
    | sed -n -e 's/^realtime_factor: \(.*\)/fleet255_ports_realtime_factor: \1 x/p'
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
echo "# the tick as in flight: paced at the model's rate (asleep in between), without and with the warm-up before each slot (issue 19: in-flight tick p99 <= 50 us)"
"$bin/autopilot" --policy "$policy" --bench --bench-paced --no-warm-up --ticks 1500 | grep -E "_us:" | sed 's/^/paced_cold_/'
"$bin/autopilot" --policy "$policy" --bench --bench-paced --ticks 1500 | grep -E "_us:" | sed 's/^/paced_warm_/'

echo "# the tick in flight (issue 19: in-flight tick p99 <= 50 us): the shipped policy at its rate against sitl in real time, the default mission, 11 s"
"$bin/sitl" --default-mission --auto-start --duration-s 13 --udp 24560 --autopilot-port 24562 >/dev/null 2>&1 &
sitl_pid=$!
sleep 1
"$bin/autopilot" --policy "$policy" --connect udpout:127.0.0.1:24562 --duration-s 11 --quiet 2>/dev/null \
  | grep -E "^(inference_p50_us|inference_p99_us|tick_p50_us|tick_p99_us|missed_deadlines|timer_slots|warm_ups):" | sed 's/^/inflight_/' || true
kill -INT "$sitl_pid" 2>/dev/null || true
wait "$sitl_pid" 2>/dev/null || true

echo "# where the in-flight tick's output goes (issue 19): one 64-byte loopback send per 20 ms, the receiver blocked in recv (as sitl is) or spinning, the sender asleep, warmed 200 us before, spinning, or back to back (no Rust of ours in the path)"
cargo build --release --quiet -p autopilot --example send_cost
target/release/examples/send_cost 250 20000 | grep -E "^(send_|stalls_)"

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

echo "# hover in a 2 s budget (issue 19: success >= 0.95 at B = 2 on an idle 2-core machine, seeds 1-4)"
for seed in 1 2 3 4; do
  "$bin/train" learn --config training/configs/hover.toml --time-budget-s 2 --seed "$seed" \
    --out "$tmp/hover$seed.onnx" --no-tensorboard --quiet >/dev/null
  "$bin/train" eval --config training/configs/hover.toml --policy "$tmp/hover$seed.onnx" \
    --episodes 100 --seed 7 | sed -n "s/^success_rate: /hover2s_seed${seed}_success_rate: /p"
done

echo "# training loop: SB3 PPO reference 8606 env steps/s (goal 20x = 172120); rollout_s and update_s, and the updates' dense products (update_gflop, update_gflop_per_s: against the kernels' rate a core in cargo bench -p training --bench mlp)"
"$bin/train" bench --config training/configs/paper.toml --seconds 20 \
  | grep -E "^(env_steps_per_s|rollout_s|update_s|update_gflop|update_gflop_per_s):"

echo "# the environment from Python (issue 20): uav_policy's Gymnasium VectorEnv against L2F's Python vector env, random actions, 1 to 1024 agents (goal >= 1x at every size, >= 1 M steps/s at 256); training on Ray with 1 and 2 rollout actors against train learn, same config and steps"
.venv/bin/python scripts/pyenv_bench.py
