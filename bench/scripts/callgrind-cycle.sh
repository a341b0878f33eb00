#!/usr/bin/env bash
# Instruction counts of io's and the loop's cycle under callgrind, which counts repeatably where
# seconds are noisy: the rig in lockstep for N samples (io and the loop started by hand, one of
# them under valgrind at a time), then the per-call inclusive counts of the functions on the
# sample → command path (bench/scripts/callgrind_calls.py).
#
#   bench/scripts/callgrind-cycle.sh [BIN_DIR] [SAMPLES]     (BIN_DIR: target/release)
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
bin=${1:-$here/../../target/release}
n=${2:-5000}
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
cat > "$out/rig.toml" <<TOML
rig = "cg$$"
beam = "$here/../../configs/beam.toml"
rate_hz = 10000.0
placement = "any"
[io]
disturbance = { kind = "random", rms = 0.2, f_min = 1.0, f_max = 1000.0, seed = 7 }
TOML
seconds=$(python3 -c "print($n / 10000)")
pattern='Subscriber.*::receive$|Publisher.*::send_copy$|Publisher.*::loan_uninit$|SampleMutUninit.*::send$|SampleMut.*::send$|Notifier.*::notify$|Kernel::step$|Simulator::measure$|Simulator::advance$|Simulator::prepare$|Outputs::tick$|take_answer$|cycle::newest$|Cycle.*::answer$|Cycle.*::tick$'
run() { # which process runs under valgrind: io or loop
    local vg=(valgrind --tool=callgrind --callgrind-out-file="$out/$1.cg")
    local io=("$bin/modalrt-io" "$out/rig.toml" --lockstep --seconds "$seconds")
    local lp=("$bin/modalrt-loop" "$out/rig.toml" --lockstep)
    if [ "$1" = loop ]; then lp=("${vg[@]}" "${lp[@]}"); else io=("${vg[@]}" "${io[@]}"); fi
    "${lp[@]}" > "$out/loop.log" 2>&1 &
    local lpid=$!
    sleep 6
    "${io[@]}" > "$out/io.log" 2>&1
    kill -INT "$lpid" 2>/dev/null || true
    wait "$lpid" 2>/dev/null || true
    echo "== $1 under callgrind ($n lockstep samples; $(tail -1 "$out/io.log" | cut -c1-60))"
    python3 "$here/callgrind_calls.py" "$out/$1.cg" "$pattern"
}
run loop
run io
