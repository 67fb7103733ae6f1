#!/usr/bin/env bash
# Start the processes of one host of a multi-host cell, each connecting to a
# zenohd router (deploy/zenohd.json5). Example, camera/world host:
#   ROUTER=tcp/10.0.0.5:7447 deploy/host-launch.sh world scenarios/two-arrows.toml
# an arm host:
#   ROUTER=tcp/10.0.0.5:7447 deploy/host-launch.sh arm scenarios/two-arrows.toml left
# Logs go to ./logs/<process>.log; Ctrl-C stops this host's processes.
set -euo pipefail
role=${1:?role: world | arm | sim}
scenario=${2:?scenario file}
arm=${3:-}
router=${ROUTER:?set ROUTER to the router endpoint, e.g. tcp/10.0.0.5:7447}
prefix=${PREFIX:-bgbg}
bin=${BIN:-target/debug}
mkdir -p logs
common=(--scenario "$scenario" --hub "$router" --prefix "$prefix")
pids=()
start() { local name=$1; shift; "$@" >"logs/$name.log" 2>&1 & pids+=($!); echo "$name: pid $!"; }
case "$role" in
  world) start tag-filter "$bin/tag-filter" "${common[@]}"
         start world-state "$bin/world-state" "${common[@]}" ;;
  sim)   start sim-world "$bin/sim-world" "${common[@]}" ;;
  arm)   : "${arm:?arm name}"
         start "kinova-bridge-$arm" "$bin/kinova-bridge" --arm "$arm" --backend sim "${common[@]}"
         start "agent-arm-$arm" "$bin/agent-arm" --arm "$arm" "${common[@]}" ;;
  *) echo "unknown role $role" >&2; exit 2 ;;
esac
trap 'kill "${pids[@]}" 2>/dev/null; wait' INT TERM
wait
