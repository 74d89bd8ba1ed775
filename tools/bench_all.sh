#!/usr/bin/env bash
# Re-run every benchmark and rewrite its section of BENCHMARKS.md (about 25 minutes).
# Run it on a machine nothing else is using: the real-time sections measure the machine.
#   tools/bench_all.sh            # all of them
#   tools/bench_all.sh cycle loop # only these (names as in tools/bench_NAME.py)
set -uo pipefail
cd "$(dirname "$0")/.."
py=${PYTHON:-.venv/bin/python}

run() {  # name, then the tool's arguments
    local name=$1
    shift
    if [ "${#selected[@]}" -gt 0 ] && [[ ! " ${selected[*]} " =~ " ${name} " ]]; then
        return
    fi
    echo "== ${name} $*"
    if ! "$py" "tools/bench_${name}.py" --write "$@"; then
        failed+=("${name}")
    fi
}
failed=()

selected=("$@")
run codec
run plant
run emulator
run cycle
run control
run calibration
run calibrate_commands
run loop --realtime-s 60
run telemetry
run realtime --iterations 30000 --repeats 1  # 60 s per variant, emulator in a thread
run realtime --iterations 60000 --repeats 1 --emulator external --spawn-emulator \
    -c config/hardware/tcp_loopback.yaml --set bus.control_rate_hz=1000 \
    --set bus.accept_overload=true  # 60 s at 1 kHz, drives in another process
run xproc
if [ "${#failed[@]}" -gt 0 ]; then
    echo "failed: ${failed[*]}" >&2
    exit 1
fi
