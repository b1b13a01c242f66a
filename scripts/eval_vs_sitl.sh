#!/usr/bin/env bash
# The training environment against sitl on the same missions: for each world and each seed, the
# policy flies the world's default mission once in `train eval` (one episode, observations exact),
# once in `train eval` with `task.obs_wire_quantised = true` (observations as the policy link
# carries them) and once in sitl in lockstep (`autopilot --policy`). A flight succeeds with all 11
# gates (in sitl: all by the policy, no crash).
# Usage: scripts/eval_vs_sitl.sh [FIRST_SEED=1] [LAST_SEED=30]; POLICY=... CONFIG=... for others.
# Prints one `#` line per mission, then `name: value` lines: failures of each, and on how many
# missions eval (exact, quantised) and sitl disagree.
set -euo pipefail
cd "$(dirname "$0")/.."
first=${1:-1}
last=${2:-30}
bin=target/release
policy=${POLICY:-policies/uav.onnx}
config=${CONFIG:-training/configs/gates_recover.toml}
gcs=${GCS_PORT:-24571}
port=${POLICY_PORT:-24572}
[[ -f "$policy" ]] || { echo "eval_vs_sitl: no $policy" >&2; exit 1; }
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
field() { sed -n "s/^$1: //p" "$2"; }
# shellcheck source=scripts/flights.sh
source scripts/flights.sh

# One eval episode on the default mission of (world, seed); prints 1 for a success, else 0.
eval_one() {
  sed -e "s/^world = .*/world = \"$1\"/" -e "s/^mission_seed = .*/mission_seed = $2/" \
    -e "s/^missions = .*/missions = 1/" -e "s/^resample_missions = .*/resample_missions = false/" \
    "$config" >"$tmp/c.toml"
  if [[ "$3" == quantised ]]; then
    sed -i 's/^\[task\]$/[task]\nobs_wire_quantised = true/' "$tmp/c.toml"
  fi
  "$bin/train" eval --policy "$policy" --config "$tmp/c.toml" --episodes 1 --seed 7 >"$tmp/e.out"
  [[ "$(field success_rate "$tmp/e.out")" == 1.0000 ]] && echo 1 || echo 0
}

n=0 fe=0 fq=0 fs=0 de=0 dq=0 deq=0
for world in open urban; do
  for ((seed = first; seed <= last; seed++)); do
    e=$(eval_one "$world" "$seed" exact)
    q=$(eval_one "$world" "$seed" quantised)
    policy_flight "$world" "$seed" "$tmp/p.out"
    s=0
    [[ "$(field gates_passed_by_policy "$tmp/p.out")" == 11 && "$(field crashes "$tmp/p.out")" == 0 ]] && s=1
    n=$((n + 1))
    fe=$((fe + 1 - e)) fq=$((fq + 1 - q)) fs=$((fs + 1 - s))
    [[ $e != "$s" ]] && de=$((de + 1))
    [[ $q != "$s" ]] && dq=$((dq + 1))
    [[ $e != "$q" ]] && deq=$((deq + 1))
    echo "# $world seed $seed: eval $e, eval quantised $q, sitl $s"
  done
done
echo "missions: $n"
echo "eval_failures: $fe"
echo "eval_quantised_failures: $fq"
echo "sitl_failures: $fs"
echo "eval_vs_sitl_disagree: $de"
echo "eval_quantised_vs_sitl_disagree: $dq"
echo "eval_vs_eval_quantised_disagree: $deq"
