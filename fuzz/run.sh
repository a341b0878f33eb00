#!/usr/bin/env bash
# Runs every fuzz target (or those in $TARGETS) for $1 seconds (default 60) or $2 executions, whichever comes first
# (default: no execution limit), from the committed seed corpora (`cargo run --release --bin
# seeds` writes them again); prints libFuzzer's final counts per target. Exit 1 on a crash.
set -euo pipefail
cd "$(dirname "$0")"
secs=${1:-60}
runs=${2:--1}
targets=${TARGETS:-crio_frame crio_control frd_csv uff58 beam_toml rig_toml param_set log_file}
[ -d corpus/log_file ] || cargo run -q --release --bin seeds
mkdir -p target
for t in $targets; do
    mkdir -p "corpus/$t.run"
    if ! cargo +nightly fuzz run -O "$t" "corpus/$t.run" "corpus/$t" -- \
        -max_total_time="$secs" -runs="$runs" -print_final_stats=1 2>"target/$t.log"; then
        echo "$t: crash or timeout (see artifacts/$t and target/$t.log)"
        exit 1
    fi
    n=$(awk '/^stat::number_of_executed_units/ {print $2}' "target/$t.log")
    echo "$t: $n executions, 0 crashes, 0 timeouts"
done
