#!/usr/bin/env bash
# The README's viewer pictures (viewer/screenshots/*.png), made the way a user would see them:
# flights recorded in a .tlog by sitl while `viewer` was their ground station, replayed by
# `viewer --replay` and photographed by Debian's headless Chromium (SwiftShader GL).
#   open.png   the shipped policy on the open world's default mission (seed 1), at its end
#   urban.png  the same in the urban world (the world file beside the plan draws the buildings)
#   fleet.png  16 vehicles (`sitl --vehicles 16`, one batched autopilot) in the open world
# Needs the release build, `make web` and chromium (`make screenshots` makes them first).
# Usage: scripts/screenshots.sh [OUT_DIR]   (default viewer/screenshots)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-viewer/screenshots}
bin=target/release
policy=${POLICY:-policies/uav.onnx}
mkdir -p "$out"
tmp=$(mktemp -d)
pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -INT "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
  rm -rf "$tmp"
}
trap cleanup EXIT

free_udp_port() {
  python3 -c 'import socket; s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

# Waits (at most 30 s) for the viewer writing to $1 to print its page's address.
page_url() {
  for _ in $(seq 300); do
    if grep -q '^http: ' "$1" 2>/dev/null; then
      sed -n 's/^http: //p' "$1" | head -1
      return 0
    fi
    sleep 0.1
  done
  echo "screenshots: the viewer did not start ($1)" >&2
  return 1
}

# record NAME VEHICLES SITL_ARGS...: a lockstep flight flown by the policy, the viewer live on
# its GCS port, sitl's .tlog in $tmp/NAME.tlog.
record() {
  local name=$1 n=$2
  shift 2
  local gcs base
  gcs=$(free_udp_port)
  base=$(free_udp_port)
  "$bin/viewer" --gcs "udp:127.0.0.1:$gcs" --http 127.0.0.1:0 >"$tmp/$name-live.out" 2>&1 &
  local viewer=$!
  pids+=("$viewer")
  page_url "$tmp/$name-live.out" >/dev/null
  "$bin/sitl" --udp "$gcs" --autopilot-port "$base" --vehicles "$n" --lockstep \
    --wait-for-policy --auto-start --exit-when-done --max-speed 4 --duration-s 200 \
    --tlog "$tmp/$name.tlog" "$@" >"$tmp/$name-sitl.out" 2>&1 &
  local sitl=$!
  local links=()
  for ((i = 0; i < n; i++)); do
    local p=$((base + i))
    if ((base <= gcs && p >= gcs)); then p=$((p + 1)); fi
    links+=(--connect "udpout:127.0.0.1:$p")
  done
  "$bin/autopilot" --policy "$policy" --lockstep --quiet --sysid 1 "${links[@]}" \
    >"$tmp/$name-ap.out" 2>&1 &
  local ap=$!
  pids+=("$ap")
  wait "$sitl"
  kill -INT "$ap" "$viewer" 2>/dev/null || true
  wait "$ap" "$viewer" 2>/dev/null || true
  grep -E '^(gates_passed|missions_completed|crashes):' "$tmp/$name-sitl.out" | sed "s/^/$name: /"
}

# shoot NAME QUERY VIEWER_ARGS...: replay and photograph.
shoot() {
  local name=$1 query=$2
  shift 2
  "$bin/viewer" --http 127.0.0.1:0 "$@" >"$tmp/$name-replay.out" 2>&1 &
  local viewer=$!
  pids+=("$viewer")
  local url
  url=$(page_url "$tmp/$name-replay.out")
  chromium --headless=new --no-sandbox --use-angle=swiftshader --enable-unsafe-swiftshader \
    --user-data-dir="$tmp/profile" --window-size=1280,800 --hide-scrollbars \
    --virtual-time-budget=10000 --screenshot="$out/$name.png" "$url?$query" \
    >"$tmp/$name-chromium.out" 2>&1
  kill -INT "$viewer" 2>/dev/null || true
  wait "$viewer" 2>/dev/null || true
  echo "screenshot: $out/$name.png"
}

"$bin/mission" generate --world urban --seed 1 --out "$tmp/urban.plan" >/dev/null
record open 1 --default-mission
record urban 1 --mission "$tmp/urban.plan"
record fleet 16 --default-mission
shoot open "t=end" --replay "$tmp/open.tlog"
shoot urban "t=end" --replay "$tmp/urban.tlog" --plan "$tmp/urban.plan"
# The fleet halfway through its mission.
shoot fleet "tf=0.45" --replay "$tmp/fleet.tlog"
