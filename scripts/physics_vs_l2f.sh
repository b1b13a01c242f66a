#!/usr/bin/env bash
# Issue 19's physics figure: `sitl bench` against L2F's own batched physics (scripts/l2f_bench.py),
# the same vehicle class, RK4 at 100 Hz, the same number of vehicles, alternating ROUNDS times in
# one run so that both see the same load. Each round measures all cores and one thread
# (OMP_NUM_THREADS=1 against sitl's steps_per_s_one_thread). L2F's all-core figure is the better
# of OpenMP's default (its threads spin between steps: fastest on an idle machine, 10-100 times
# slower when other work holds a core) and OMP_WAIT_POLICY=passive (they sleep), so that the
# reference is never a straw man. Prints each round's figures, then the ratios' ranges over the
# rounds, as `name: value unit` lines.
# Usage: scripts/physics_vs_l2f.sh [ROUNDS=3] [VEHICLES=256] [SECONDS=3]
set -euo pipefail
cd "$(dirname "$0")/.."
rounds=${1:-3}
n=${2:-256}
secs=${3:-3}
sitl=target/release/sitl
py=.venv/bin/python
field() { sed -n "s/^$1: \([0-9.]*\).*/\1/p"; }
ratio() { awk -v a="$1" -v b="$2" 'BEGIN { printf "%.2f", a / b }'; }
range() { sort -n | awk -v name="$1" 'NR == 1 { lo = $1 } { hi = $1 }
  END { printf "%s_min: %s x\n%s_max: %s x\n", name, lo, name, hi }'; }
all=()
one=()
for ((r = 1; r <= rounds; r++)); do
  out=$("$sitl" bench --preset crazyflie --vehicles "$n" --dt 0.01 --seconds "$secs")
  ours=$(field steps_per_s <<<"$out")
  ours1=$(field steps_per_s_one_thread <<<"$out")
  ref_spin=$("$py" scripts/l2f_bench.py --vehicles "$n" --seconds "$secs" | field steps_per_s)
  ref_sleep=$(OMP_WAIT_POLICY=passive "$py" scripts/l2f_bench.py --vehicles "$n" \
    --seconds "$secs" | field steps_per_s)
  ref=$(awk -v a="$ref_spin" -v b="$ref_sleep" 'BEGIN { print (a > b ? a : b) }')
  ref1=$(OMP_NUM_THREADS=1 "$py" scripts/l2f_bench.py --vehicles "$n" --seconds "$secs" \
    | field steps_per_s)
  if [[ -z "$ours" || -z "$ours1" || -z "$ref_spin" || -z "$ref_sleep" || -z "$ref1" ]]; then
    echo "physics_vs_l2f: round $r: a bench printed no steps_per_s" >&2
    exit 1
  fi
  all+=("$(ratio "$ours" "$ref")")
  one+=("$(ratio "$ours1" "$ref1")")
  echo "round${r}_sitl_steps_per_s: $ours vehicle-steps/s"
  echo "round${r}_l2f_steps_per_s_omp_default: $ref_spin vehicle-steps/s"
  echo "round${r}_l2f_steps_per_s_omp_passive: $ref_sleep vehicle-steps/s"
  echo "round${r}_l2f_steps_per_s: $ref vehicle-steps/s"
  echo "round${r}_ratio_vs_l2f: ${all[-1]} x"
  echo "round${r}_sitl_steps_per_s_one_thread: $ours1 vehicle-steps/s"
  echo "round${r}_l2f_steps_per_s_one_thread: $ref1 vehicle-steps/s"
  echo "round${r}_ratio_vs_l2f_one_thread: ${one[-1]} x"
done
echo "vehicles: $n"
printf '%s\n' "${all[@]}" | range ratio_vs_l2f
printf '%s\n' "${one[@]}" | range ratio_vs_l2f_one_thread
