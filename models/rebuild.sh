#!/usr/bin/env bash
# Rebuild the shipped default model from nothing and check it is the committed one.
#
#   models/rebuild.sh            rebuild in a temporary directory, compare, keep the committed files
#   models/rebuild.sh --install  rebuild and replace models/default.* with the result
#
# Steps: build the simulator and the trainer (release), write the paper-scale demonstration set
# (`tactile-sim demos`, seeded), train the paper configuration (200,000 iterations, seeded),
# evaluate it. Training is deterministic for any thread count, so the rebuilt model's SHA-256
# equals the committed one's and its evaluation equals models/default.eval.json; a difference is
# reported and the exit code is 1. About 11 minutes on a 2-core machine (plus the build).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."

install=0
case "${1:-}" in
"") ;;
--install) install=1 ;;
*)
    echo "usage: models/rebuild.sh [--install]" >&2
    exit 2
    ;;
esac

export RAYON_NUM_THREADS="${RAYON_NUM_THREADS:-1}"
target="${CARGO_TARGET_DIR:-target}"
cargo build --release -p tactile-hil-sim -p tactile-trainer

work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
# The repository's configuration files (equal to the defaults), so a /etc/tactile/*.toml on this
# machine cannot change the result.
"$target/release/tactile-sim" --config config/sim.toml demos --out "$work/demos.mcap"
# GNU time, when installed, adds the wall time and peak memory (maximum resident set size).
timer=()
if [ -x /usr/bin/time ]; then timer=(/usr/bin/time -v); fi
"${timer[@]}" "$target/release/tactile-train" --config config/trainer.toml \
    train "$work/demos.mcap" --out "$work/default.safetensors" --no-progress
"$target/release/tactile-train" --config config/trainer.toml \
    eval "$work/default.safetensors" "$work/demos.mcap" --json >"$work/default.eval.json"
"$target/release/tactile-train" --config config/trainer.toml \
    eval "$work/default.safetensors" "$work/demos.mcap"

new="$(sha256sum "$work/default.safetensors" | cut -d' ' -f1)"
old="$(sha256sum models/default.safetensors 2>/dev/null | cut -d' ' -f1 || true)"
echo "rebuilt model sha256 $new"
echo "shipped model sha256 ${old:-none}"

if [ "$install" = 1 ]; then
    cp "$work/default.safetensors" models/default.safetensors
    cp "$work/default.eval.json" models/default.eval.json
    echo "installed models/default.safetensors and models/default.eval.json"
elif [ "$new" = "$old" ] && cmp -s "$work/default.eval.json" models/default.eval.json; then
    echo "the rebuilt model and its evaluation equal the shipped ones"
else
    echo "the rebuilt model differs from the shipped one (see the evaluation above;" \
        "models/default.eval.json is the shipped model's)" >&2
    diff <(tr ',' '\n' <models/default.eval.json) <(tr ',' '\n' <"$work/default.eval.json") >&2 || true
    exit 1
fi
