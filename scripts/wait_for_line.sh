# Sourced by demo.sh and fleet.sh. wait_for_line FILE PATTERN PID: waits until FILE has a line
# matching PATTERN (grep's basic regex), at most 30 s and not past process PID's exit; the
# status says whether the line came.
wait_for_line() {
  local end=$((SECONDS + 30))
  while ((SECONDS < end)); do
    grep -q "$2" "$1" 2>/dev/null && return 0
    kill -0 "$3" 2>/dev/null || break
    sleep 0.01
  done
  grep -q "$2" "$1" 2>/dev/null
}
