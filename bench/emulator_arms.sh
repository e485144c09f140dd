#!/usr/bin/env bash
# CPU share of the Baxter emulator moving one arm vs both (#18), enabled and idle, 30 s each,
# from /proc/PID/stat (utime + stime, in clock ticks of 10 ms) against a local rosmaster.
# Usage: bench/emulator_arms.sh [PORT]   (needs .venv-ros: ./dev makes it)
set -euo pipefail
cd "$(dirname "$0")/.."
port=${1:-11399}
export ROS_MASTER_URI=http://127.0.0.1:$port ROS_IP=127.0.0.1 ROS_LOG_DIR=${TMPDIR:-/tmp}/bioimp-roslog
python=.venv-ros/bin/python
"$python" "$(command -v rosmaster || echo /usr/bin/rosmaster)" --core -p "$port" >/dev/null 2>&1 &
master=$!
trap 'kill $master 2>/dev/null || true' EXIT
sleep 3  # rosmaster takes ~1 s to listen; a benchmark, not a test
for arms in left left,right; do
  log=$(mktemp)
  "$python" -m services.baxter_gateway.emulator --start-enabled --arms "$arms" >"$log" 2>&1 &
  pid=$!
  sleep 8  # imports and loading the URDFs
  a=$(awk '{print $14 + $15}' "/proc/$pid/stat"); sleep 30; b=$(awk '{print $14 + $15}' "/proc/$pid/stat")
  kill "$pid"; wait "$pid" || true
  echo "arms=$arms cpu=$(( (b - a) * 100 / 3000 ))% load=$(cut -d' ' -f1 /proc/loadavg) $(grep -h '"stopped"' "$log")"
  rm -f "$log"
done
