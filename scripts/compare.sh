#!/usr/bin/env bash
# The policy against the classical baseline on the same missions: for each world and each seed,
# the world's default mission flown in lockstep once by the flight controller's own cascaded
# controller alone and once by `autopilot --policy`. A policy flight counts as a success only if
# the policy flew all 11 gates itself, with no crash.
# Usage: scripts/compare.sh [FIRST_SEED=1] [LAST_SEED=10]; POLICY=... flies another model,
# SITL_ARGS=... passes more flags to every sitl (e.g. SITL_ARGS=--no-noise: ideal sensors).
# Prints one `#` line per flight pair, then `name: value` lines per world: success rates, the
# mean mission time of the completed missions, and on how many seeds both completed and the
# policy was faster.
set -euo pipefail
cd "$(dirname "$0")/.."
first=${1:-1}
last=${2:-10}
bin=target/release
policy=${POLICY:-policies/uav.onnx}
gcs=${GCS_PORT:-24561}
port=${POLICY_PORT:-24562}
[[ -f "$policy" ]] || { echo "compare: no $policy" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
field() { sed -n "s/^$1: //p" "$2"; }
# shellcheck source=scripts/flights.sh
source scripts/flights.sh

for world in open urban; do
  n=0 p_ok=0 b_ok=0 faster=0 p_sum=0 b_sum=0
  for ((seed = first; seed <= last; seed++)); do
    # shellcheck disable=SC2086
    "$bin/sitl" --world "$world" --seed "$seed" --lockstep --default-mission --auto-start \
      ${SITL_ARGS:-} --exit-when-done --duration-s 300 --udp "$gcs" --autopilot-port "$port" \
      >"$tmp/b.out" 2>/dev/null
    policy_flight "$world" "$seed" "$tmp/p.out"
    bt=$(field mission_time_s "$tmp/b.out")
    bdone=$(field missions_completed "$tmp/b.out")
    pt=$(field mission_time_s "$tmp/p.out")
    pdone=$(field missions_completed "$tmp/p.out")
    pgates=$(field gates_passed_by_policy "$tmp/p.out")
    pcrash=$(field crashes "$tmp/p.out")
    [[ "$pgates" == 11 && "$pcrash" == 0 ]] || pdone=0
    n=$((n + 1))
    if [[ "$bdone" == 1 ]]; then
      b_ok=$((b_ok + 1))
      b_sum=$(awk -v a="$b_sum" -v b="$bt" 'BEGIN { print a + b }')
    fi
    if [[ "$pdone" == 1 ]]; then
      p_ok=$((p_ok + 1))
      p_sum=$(awk -v a="$p_sum" -v b="$pt" 'BEGIN { print a + b }')
    fi
    if [[ "$pdone" == 1 && "$bdone" == 1 ]] && awk -v p="$pt" -v b="$bt" 'BEGIN { exit !(p < b) }'; then
      faster=$((faster + 1))
    fi
    echo "# $world seed $seed: policy ${pt:-?} s, $pgates gates by the policy, $pcrash crashes; baseline ${bt:-?} s, completed $bdone"
  done
  awk -v w="$world" -v n="$n" -v po="$p_ok" -v bo="$b_ok" -v ps="$p_sum" -v bs="$b_sum" -v f="$faster" 'BEGIN {
    printf "policy_success_%s: %.2f\n", w, po / n
    printf "baseline_success_%s: %.2f\n", w, bo / n
    if (po > 0) printf "policy_time_s_%s: %.2f\n", w, ps / po
    if (bo > 0) printf "baseline_time_s_%s: %.2f\n", w, bs / bo
    printf "policy_faster_%s: %d of %d\n", w, f, n
  }'
done
