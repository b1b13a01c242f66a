# Sourced by compare.sh and eval_vs_sitl.sh: one lockstep flight of the policy in sitl.
# policy_flight WORLD SEED OUT: sitl flies WORLD's default mission of SEED with `autopilot
# --policy $policy` in lockstep (binaries in $bin, links on $gcs and $port); sitl's exit report
# goes to OUT; $SITL_ARGS, if set, are more flags for sitl.
policy_flight() {
  # shellcheck disable=SC2086
  "$bin/sitl" --world "$1" --seed "$2" --lockstep --wait-for-policy --default-mission \
    --auto-start ${SITL_ARGS:-} --exit-when-done --duration-s 300 --udp "$gcs" --autopilot-port "$port" \
    >"$3" 2>/dev/null &
  local sp=$!
  "$bin/autopilot" --policy "$policy" --lockstep --connect "udpout:127.0.0.1:$port" \
    --quiet >/dev/null 2>&1 &
  local ap=$!
  wait "$sp" || true
  kill -INT "$ap" 2>/dev/null || true
  wait "$ap" 2>/dev/null || true
}
