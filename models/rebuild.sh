#!/usr/bin/env bash
# Rebuild a shipped model from nothing and check it is the committed one.
#
#   models/rebuild.sh [--install] [MODEL]
#
#   MODEL            what it is (all: the paper configuration, 200,000 iterations, seed 0,
#                    unless said; demonstrations from `tactile-sim demos`, seed 1)
#   default          BioTac, NL dynamics, NJ inverse dynamics (what tactiled runs)
#   ll               BioTac, LL dynamics (locally linear), LL inverse dynamics (baseline)
#   no-lat-struct    BioTac, NL/NJ trained without latent structure (no L_MDS, L_CDP; baseline),
#                    at half the paper's learning rate (at the paper's, L_ID diverges at
#                    iteration 37,344)
#   dome             the dome skin, NL/NJ
#   pad              the flat pad skin, NL/NJ
#   ellipsoid        the ellipsoidal fingertip of sensors/ellipsoid.toml (a sensor that exists
#                    only as a file), NL/NJ
#   all              each of the above in turn
#
# Without --install the rebuilt model is compared with models/MODEL.safetensors and its
# evaluation with models/MODEL.eval.json, and the committed files are kept; with --install they
# are replaced. Training is deterministic for any thread count, so a rebuilt model's SHA-256
# equals the committed one's; a difference is reported and the exit code is 1. Since issue 32
# `tactile-sim demos` no longer repeats a sample where one demonstration ends and the next
# begins, so the demonstrations, and a model rebuilt from them, differ from those the shipped
# models were trained on (2026-12-18): until they are rebuilt with --install (and
# docs/EVALUATION.md measured again), this script reports the difference. About 2 minutes
# of training per model on a 2-core machine (LL: about 3), plus the build and the evaluation.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

install=0
model=default
for arg in "$@"; do
    case "$arg" in
    --install) install=1 ;;
    default | ll | no-lat-struct | dome | pad | ellipsoid | all) model="$arg" ;;
    *)
        echo "usage: models/rebuild.sh [--install] [default|ll|no-lat-struct|dome|pad|ellipsoid|all]" >&2
        exit 2
        ;;
    esac
done
if [ "$model" = all ]; then
    flags=()
    if [ "$install" = 1 ]; then flags=(--install); fi
    for m in default ll no-lat-struct dome pad ellipsoid; do
        "$0" "${flags[@]}" "$m"
    done
    exit 0
fi
# The skin as the simulator builds it and the sensor file training checks the recording against.
skin_args=(--geometry biotac)
sensor=sensors/biotac.toml
train_args=()
learning_rate=
case "$model" in
ll) train_args=(--dynamics LL) ;;
no-lat-struct)
    train_args=(--no-lat-struct)
    learning_rate=0.0005
    ;;
dome | pad)
    skin_args=(--geometry "$model")
    sensor="sensors/$model.toml"
    ;;
ellipsoid)
    skin_args=(--sensor sensors/ellipsoid.toml)
    sensor=sensors/ellipsoid.toml
    ;;
esac

export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
target="${CARGO_TARGET_DIR:-target}"
cargo build --release -p tactile-hil-sim -p tactile-trainer

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# The settings the shipped models were made with: one candidate, the split by whole contact
# (issue 32 made three candidates and 2 s blocks the defaults).
trainer_config="$work/trainer.toml"
sed -e "s/^candidates = .*/candidates = 1/" -e "s/^split_block_s = .*/split_block_s = 0.0/" \
    config/trainer.toml >"$trainer_config"
grep -q "^candidates = 1\$" "$trainer_config"
grep -q "^split_block_s = 0.0\$" "$trainer_config"
if [ -n "$learning_rate" ]; then
    sed -i "s/^learning_rate = .*/learning_rate = $learning_rate/" "$trainer_config"
    grep -q "^learning_rate = $learning_rate\$" "$trainer_config"
fi
# The repository's configuration files (equal to the defaults), so a /etc/tactile/*.toml on this
# machine cannot change the result.
"$target/release/tactile-sim" --config config/sim.toml "${skin_args[@]}" \
    demos --out "$work/demos.mcap"
# GNU time, when installed, adds the wall time and peak memory (maximum resident set size).
timer=()
if [ -x /usr/bin/time ]; then timer=(/usr/bin/time -v); fi
"${timer[@]}" "$target/release/tactile-train" --config "$trainer_config" \
    train "$work/demos.mcap" --sensor "$sensor" --out "$work/$model.safetensors" "${train_args[@]}" \
    --no-progress
"$target/release/tactile-train" --config "$trainer_config" \
    eval "$work/$model.safetensors" "$work/demos.mcap" --json >"$work/$model.eval.json"
"$target/release/tactile-train" --config "$trainer_config" \
    eval "$work/$model.safetensors" "$work/demos.mcap"

new="$(sha256sum "$work/$model.safetensors" | cut -d' ' -f1)"
old="$(sha256sum "models/$model.safetensors" 2>/dev/null | cut -d' ' -f1 || true)"
echo "rebuilt model sha256 $new"
echo "shipped model sha256 ${old:-none}"

if [ "$install" = 1 ]; then
    cp "$work/$model.safetensors" "models/$model.safetensors"
    cp "$work/$model.eval.json" "models/$model.eval.json"
    echo "installed models/$model.safetensors and models/$model.eval.json"
elif [ "$new" = "$old" ] && cmp -s "$work/$model.eval.json" "models/$model.eval.json"; then
    echo "the rebuilt model and its evaluation equal the shipped ones"
else
    echo "the rebuilt model differs from the shipped one (see the evaluation above;" \
        "models/$model.eval.json is the shipped model's)" >&2
    diff <(tr ',' '\n' <"models/$model.eval.json") <(tr ',' '\n' <"$work/$model.eval.json") >&2 || true
    exit 1
fi
