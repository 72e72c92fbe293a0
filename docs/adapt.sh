#!/usr/bin/env bash
# The adaptation experiment (issue 34, README.md "The servo learns while it works"): a model
# trained on the default unit runs on a sensor under CONDITION (config/conditions/), in real
# time, with a person's list of targets (`tactile-sim eval --attach`: one target after another,
# 1 s off contact before each). Two arms side by side, the same seed: the model as trained
# ("fixed"), and `tactile-train adapt` running beside the daemon from the start ("adapt": rounds
# of ROUND_S s of live data, ITERATIONS fine-tuning iterations each, published when better).
# Prints the success of each block of BLOCK_MIN live minutes for both arms, and the adapter's
# rounds; the files stay in WORKDIR (eval JSON, adapt.jsonl, the round models).
# Each arm's tactiled statistics at its end (`tactilectl stats`: cycles, deadline misses, latency
# percentiles) are printed too; ALONE=1 runs the arms one after the other, so that the two
# daemons' figures compare the loop beside the adapter with the loop without it.
# Usage: docs/adapt.sh WORKDIR   (SEED, CONDITION, TRIALS, ROUND_S, ITERATIONS, BLOCK_MIN, ARMS,
# ALONE; about 8 minutes per seed: real time. Needs the release binaries: cargo build --release
# -p tactile-trainer -p tactile-hil-sim -p tactile-daemon -p tactile-client.)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=$(realpath -m "${1:?usage: docs/adapt.sh WORKDIR}")
mkdir -p "$work"
bin=target/release
for b in tactile-train tactile-sim tactiled tactilectl; do
    [ -x "$bin/$b" ] || { echo "adapt.sh: $bin/$b is missing: cargo build --release -p tactile-trainer -p tactile-hil-sim -p tactile-daemon -p tactile-client" >&2; exit 1; }
done
seed=${SEED:-2}
condition=${CONDITION:-spikes}
trials=${TRIALS:-30}
round_s=${ROUND_S:-60}
iterations=${ITERATIONS:-10000}
block_min=${BLOCK_MIN:-1}
export RAYON_NUM_THREADS=1

# The model in force: the default recipe (one candidate), with the checkpoint adapt starts from.
base="$work/base.safetensors"
if [ ! -s "$base.ckpt" ]; then
    sed -e "s/^candidates = .*/candidates = 1/" -e "s/^extra_candidates = .*/extra_candidates = 0/" \
        config/trainer.toml >"$work/trainer.toml"
    "$bin/tactile-sim" --config config/sim.toml demos --out "$work/demos.mcap" >&2
    "$bin/tactile-train" --config "$work/trainer.toml" train "$work/demos.mcap" \
        --sensor sensors/biotac.toml --out "$base" --no-progress >&2
fi

# arm NAME ADAPT(0|1): the daemon, the simulator under the condition, the adapter when asked, and
# the list of targets; its trials in $work/NAME.json.
arm() {
    local name=$1 adapt=$2
    # Whatever ends the arm (its last trial, an error, a signal) stops its processes: the list
    # is the subshell's own, not the function's (a local is gone when the EXIT trap runs).
    arm_pids=()
    trap 'kill "${arm_pids[@]}" 2>/dev/null || true' EXIT
    trap 'exit 130' INT TERM
    local prefix="adapt-$name-$$"
    local dir="$work/$name"
    rm -rf "$dir"
    mkdir -p "$dir"
    printf '[ipc]\nprefix = "%s"\n[model]\npath = "%s"\n[realtime]\nsched_fifo = false\nlock_memory = false\n' \
        "$prefix" "$base" >"$dir/daemon.toml"
    "$bin/tactiled" --config "$dir/daemon.toml" 2>"$dir/daemon.log" &
    arm_pids+=($!)
    "$bin/tactile-sim" --prefix "$prefix" --seed "$seed" --condition "$condition" \
        run --mode realtime 2>"$dir/sim.log" &
    arm_pids+=($!)
    sleep 2
    if [ "$adapt" = 1 ]; then
        "$bin/tactile-train" --prefix "$prefix" --config config/trainer.toml adapt --model "$base" \
            --sensor sensors/biotac.toml --demos "$work/demos.mcap" --dir "$dir" \
            --round-seconds "$round_s" \
            --iterations "$iterations" >"$dir/adapt.out" 2>"$dir/adapt.err" &
        arm_pids+=($!)
    fi
    "$bin/tactile-sim" --prefix "$prefix" --seed "$seed" eval --attach --trials "$trials" \
        --rest 1 --json >"$work/$name.json" 2>"$dir/eval.err"
    "$bin/tactilectl" --prefix "$prefix" stats --json >"$dir/stats.json"
}

# ARMS="adapt" runs the adapting arm alone (beside a fixed arm measured before).
arms=${ARMS:-fixed adapt}
pids=()
for a in $arms; do
    (arm "$a-$seed" "$([ "$a" = adapt ] && echo 1 || echo 0)") &
    pids+=($!)
    if [ "${ALONE:-0}" = 1 ]; then wait "${pids[-1]}"; fi
done
trap 'kill "${pids[@]}" 2>/dev/null || true' EXIT INT TERM
wait "${pids[@]}"

python3 - "$work" "$seed" "$block_min" <<'EOF'
import json, sys
work, seed, block = sys.argv[1], sys.argv[2], float(sys.argv[3])
rows = {}
for arm in ("fixed", "adapt"):
    d = json.load(open(f"{work}/{arm}-{seed}.json"))
    for t in d["trials"]:
        b = int(t["ended_at_s"] / 60 / block)
        ok, n = rows.setdefault(b, {}).get(arm, (0, 0))
        rows[b][arm] = (ok + (1 if t["success"] else 0), n + 1)
print(f"| live minutes | fixed model | adapting |")
print("|---|---:|---:|")
for b in sorted(rows):
    cell = lambda a: "%d / %d" % rows[b].get(a, (0, 0))
    print(f"| {b * block:g}-{(b + 1) * block:g} | {cell('fixed')} | {cell('adapt')} |")
tot = lambda a: [sum(v.get(a, (0, 0))[i] for v in rows.values()) for i in (0, 1)]
print("| all | %d / %d | %d / %d |" % (*tot("fixed"), *tot("adapt")))
try:
    for line in open(f"{work}/adapt-{seed}/adapt.jsonl"):
        r = json.loads(line)
        inc = r["incumbent"]["score"] if r.get("incumbent") else None
        cand = r["candidate"]["score"] if r.get("candidate") else None
        print(f"round {r['round']}: {r['tuples']} tuples, agreement {inc} -> {cand}, "
              f"{r['train_seconds']:.1f} s: {r['decision']}")
except FileNotFoundError:
    print("the adapter wrote no round")
for arm in ("fixed", "adapt"):
    try:
        st = json.load(open(f"{work}/{arm}-{seed}/stats.json"))["stats"]
    except FileNotFoundError:
        continue
    lat = {k: v / 1e3 for k, v in st["latency_ns"].items()}
    print(f"tactiled, {arm}: {st['cycles']} cycles, {st['deadline_misses']} deadline misses, "
          f"latency p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, p99.9 {lat['p99_9']:.0f} us, "
          f"max {lat['max']:.0f} us")
EOF
