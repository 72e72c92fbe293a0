#!/usr/bin/env bash
# The small-data figures of docs/VALIDATION.md (issue 32), from the release binaries (build them
# first, as the README's demo command does):
#   - the 14 demonstrations a person can give (one per sub-part and motion), at SCALES of the
#     paper's contact time, recorded live (`tactile-train record` beside `tactile-sim run
#     --mode realtime --demo`) and, at 0.3, also written by the simulator (`tactile-sim demos`);
#   - each trained with `tactile-train train`'s defaults for every training seed of SEEDS (at
#     0.3) or DE_SEEDS (the other scales);
#   - each model's servo agreement (the trainer's validation figure, from its output) and its
#     closed loop (`tactile-sim eval --seed 2 --trials 100`: reached, and success = reached and
#     held still);
#   - a markdown table of every model, and Spearman's rank correlation of agreement and success.
# Usage: docs/small-data.sh WORKDIR   (about 10 minutes per 0.3 model pair on 2 cores; set
# SEEDS, DE_SEEDS, SCALES to do less; files already in WORKDIR are reused)
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
work=${1:?usage: docs/small-data.sh WORKDIR}
mkdir -p "$work"
bin=target/release
for b in tactile-sim tactile-train; do
    [ -x "$bin/$b" ] || { echo "small-data.sh: $bin/$b is missing: run the README's demo command first" >&2; exit 1; }
done
demos=0,3,6,9,12,15,18,21,25,29,33,37,41,45
seeds=${SEEDS:-0 1 2 3 4}
de_seeds=${DE_SEEDS:-0 1 2}
scales=${SCALES:-0.3 0.1 1}
export RAYON_NUM_THREADS=1

# A live recording of the demonstrations at scale $1 into $2: the recorder first, until it
# says it records, then the simulator in real time, until its demonstrations are done.
record_live() {
    local scale=$1 out=$2 prefix="small-data-$$-${1/./}"
    local log="$work/record-$scale.log"
    "$bin/tactile-train" --prefix "$prefix" record --sensor sensors/biotac.toml --out "$out" 2>"$log" &
    local rec=$!
    until grep -q "recording to" "$log" 2>/dev/null; do sleep 0.1; done
    "$bin/tactile-sim" --prefix "$prefix" run --mode realtime --demo "$demos" --scale "$scale" \
        >/dev/null 2>&1 &
    local sim=$!
    sleep 2
    until "$bin/tactile-sim" --prefix "$prefix" ctl status 2>/dev/null | grep -q "demo running 0,"; do
        sleep 0.5
    done
    kill -INT "$rec"; wait "$rec" || true
    kill -INT "$sim"; wait "$sim" || true
}

# Train $1 with seed $2 into $3, then evaluate it (files reused when present).
train_eval() {
    local rec=$1 seed=$2 model=$3
    [ -f "$model" ] || "$bin/tactile-train" train "$rec" --sensor sensors/biotac.toml --out "$model" \
        --seed "$seed" --no-progress >"${model%.safetensors}.train.txt" 2>/dev/null
    [ -f "${model%.safetensors}.eval.json" ] || "$bin/tactile-sim" eval --seed 2 --trials 100 \
        --model "$model" --json --prefix "small-data-$$-eval" >"${model%.safetensors}.eval.json" 2>/dev/null
}

for scale in $scales; do
    [ -f "$work/live-$scale.mcap" ] || record_live "$scale" "$work/live-$scale.mcap"
    if [ "$scale" = 0.3 ]; then
        [ -f "$work/offline-$scale.mcap" ] || "$bin/tactile-sim" demos --only "$demos" --scale "$scale" \
            --out "$work/offline-$scale.mcap" >/dev/null
        for s in $seeds; do
            train_eval "$work/live-$scale.mcap" "$s" "$work/live-$scale-s$s.safetensors"
            train_eval "$work/offline-$scale.mcap" "$s" "$work/offline-$scale-s$s.safetensors"
        done
    else
        for s in $de_seeds; do
            train_eval "$work/live-$scale.mcap" "$s" "$work/live-$scale-s$s.safetensors"
        done
    fi
done

python3 - "$work" <<'EOF'
import glob, json, os, re, sys
work = sys.argv[1]
rows = []
for ev in sorted(glob.glob(os.path.join(work, "*-s*.eval.json"))):
    name = os.path.basename(ev)[: -len(".eval.json")]
    path, scale, seed = re.match(r"(live|offline)-([0-9.]+)-s([0-9]+)", name).groups()
    summary = {m["motion"]: m for m in json.load(open(ev))["summary"]}["all"]
    train = open(os.path.join(work, name + ".train.txt")).read()
    agreement = float(re.search(r"servo agreement on held-out demonstrations: (-?[0-9.]+)", train).group(1))
    rec = os.path.join(work, f"{path}-{scale}.mcap")
    rows.append((float(scale), path, int(seed), agreement, summary["reached"], summary["successes"], summary["trials"]))
print("| scale | path | training seed | servo agreement | reached | success (reached and held) |")
print("|---|---|---:|---:|---:|---:|")
for r in sorted(rows):
    print(f"| {r[0]} | {r[1]} | {r[2]} | {r[3]:.3f} | {r[4]} % | {r[5]} % |")
def ranks(v):
    order = sorted(range(len(v)), key=lambda i: v[i]); r = [0.0] * len(v); i = 0
    while i < len(order):
        j = i
        while j + 1 < len(order) and v[order[j + 1]] == v[order[i]]: j += 1
        for k in order[i : j + 1]: r[k] = (i + j) / 2 + 1
        i = j + 1
    return r
def pearson(a, b):
    n = len(a); ma, mb = sum(a) / n, sum(b) / n
    sab = sum((x - ma) * (y - mb) for x, y in zip(a, b))
    saa = sum((x - ma) ** 2 for x in a); sbb = sum((y - mb) ** 2 for y in b)
    return sab / (saa * sbb) ** 0.5 if saa > 0 and sbb > 0 else float("nan")
if len(rows) >= 3:
    rho = pearson(ranks([r[3] for r in rows]), ranks([r[5] for r in rows]))
    print(f"\nSpearman's rank correlation of servo agreement and success over these {len(rows)} models: {rho:.2f}")
for path in ("live", "offline"):
    s = [r[5] for r in rows if r[1] == path and r[0] == 0.3]
    if s:
        print(f"{path} at 0.3: mean success {sum(s) / len(s):.1f} %, lowest {min(s)} % ({len(s)} seeds)")
EOF
