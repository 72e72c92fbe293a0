#!/usr/bin/env bash
# The full-length robustness figures of README.md, "A sensor that misbehaves" (issue 33), from
# the release binaries (build them first, as the README's demo command does):
#   - the shipped model under each sensor condition of config/conditions/ (100 trials on SEED,
#     1 s off contact before each trial, where the daemon re-tares);
#   - a dead electrode, each of ELECTRODES in turn;
#   - the sensor watch switched off (`--servo auto_tare=false`, `--servo electrode_watch=false`)
#     beside the conditions it is for;
#   - the long session: SESSION_TRIALS targets one after another (110: about 31 simulated
#     minutes) under the warm-up drift, with and without the automatic re-tare, no calibrate
#     but the one at start-up.
# Prints a markdown row per run: success, reached, ended still (of the trials), the median final
# error, and the simulated minutes the run covered. Lockstep: the same numbers on any machine.
# Usage: docs/robustness.sh WORKDIR   (about 30 s per 100 trials on 2 cores; set SEED,
# ELECTRODES, SESSION_TRIALS to do less or more; files already in WORKDIR are reused)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:?usage: docs/robustness.sh WORKDIR}
mkdir -p "$work"
bin=target/release
[ -x "$bin/tactile-sim" ] || { echo "robustness.sh: $bin/tactile-sim is missing: run the README's demo command first" >&2; exit 1; }
seed=${SEED:-2}
electrodes=${ELECTRODES:-$(seq 1 19)}
session=${SESSION_TRIALS:-110}
model=models/default.safetensors

# run NAME TRIALS SIM_ARGS... -- EVAL_ARGS...: one evaluation into $work/NAME.json, and its row.
run() {
    local name=$1 trials=$2
    shift 2
    local sim=()
    while [ "$1" != "--" ]; do sim+=("$1"); shift; done
    shift
    local out="$work/$name.json"
    if [ ! -s "$out" ]; then
        if ! "$bin/tactile-sim" --seed "$seed" "${sim[@]}" eval --trials "$trials" --rest 1 \
            --model "$model" --json "$@" > "$out.tmp" 2> "$work/$name.err"; then
            # A run that cannot go on (the daemon refuses every target) is a result too.
            echo "| $name | failed: $(tail -n 1 "$work/$name.err" | cut -c1-160) | | | | |"
            return 0
        fi
        mv "$out.tmp" "$out"
    fi
    python3 - "$name" "$out" <<'EOF'
import json, sys
name, path = sys.argv[1], sys.argv[2]
d = json.load(open(path))
a = next(s for s in d["summary"] if s["motion"] == "all")
minutes = d["trials"][-1]["ended_at_s"] / 60 if d["trials"] else 0
print(f"| {name} | {a['successes']} / {a['trials']} | {a['reached']} | {a['still']} | "
      f"{a['median_final_error_mm']:.2f} mm | {minutes:.0f} min |")
EOF
}

echo "| run | success | reached | ended still | median final error | simulated |"
echo "|---|---:|---:|---:|---:|---:|"
for c in benign warmup noise3x spikes unit creep stuck noisy-electrode open; do
    run "$c" 100 --condition "$c" --
done
for e in $electrodes; do
    run "dead-E$e" 100 --condition dead --skin "failed_electrode=$e" --
done
run warmup-no-retare 100 --condition warmup -- --servo auto_tare=false
run dead-E10-no-watch 100 --condition dead -- --servo electrode_watch=false
run stuck-no-watch 100 --condition stuck -- --servo electrode_watch=false
run noisy-electrode-no-watch 100 --condition noisy-electrode -- --servo electrode_watch=false
run open-no-watch 100 --condition open -- --servo electrode_watch=false
run open-no-watch-no-retare 100 --condition open -- --servo electrode_watch=false --servo auto_tare=false
run session "$session" --condition warmup --
run session-no-retare "$session" --condition warmup -- --servo auto_tare=false
