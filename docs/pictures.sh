#!/usr/bin/env bash
# Makes the README's pictures from the release binaries (build them first, as the README's demo
# command does):
#   docs/img/eval/   the closed-loop demo's figures (`tactile-sim eval --plot`): summary.png and
#                    trial-NNN.png
#   docs/img/top.png `tactilectl top` on a live system (simulator and daemon in real time, the
#                    finger servoing toward a captured target), the screen read with tmux and
#                    drawn by docs/screen_png.py
# Needs tmux (Debian: apt-get install tmux) and Pillow (pip install pillow).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bin=target/release
for b in tactile-sim tactiled tactilectl; do
    [ -x "$bin/$b" ] || { echo "pictures.sh: $bin/$b is missing: run the README's demo command first" >&2; exit 1; }
done
command -v tmux >/dev/null || { echo "pictures.sh: needs tmux" >&2; exit 1; }
python3 -c 'import PIL' 2>/dev/null || { echo "pictures.sh: needs Pillow (pip install pillow)" >&2; exit 1; }

# 1. The demo's figures (PICTURES=top: only the dashboard).
if [ "${PICTURES:-all}" != top ]; then
    rm -rf docs/img/eval
    "$bin/tactile-sim" eval --trials 8 --mode realtime --plot docs/img/eval
fi

# 2. The dashboard on a live system, under a prefix of its own.
work=$(mktemp -d)
prefix="pictures-$$"
session="pictures-$$"
cleanup() {
    tmux -L "$session" kill-server 2>/dev/null || true
    kill "${sim:-}" "${daemon:-}" 2>/dev/null || true
    wait 2>/dev/null || true
    rm -rf "$work"
}
trap cleanup EXIT
cat > "$work/daemon.toml" <<EOF
[ipc]
prefix = "$prefix"
[model]
path = "$PWD/models/default.safetensors"
[realtime]
sched_fifo = false
lock_memory = false
EOF
cat > "$work/sim.toml" <<EOF
[ipc]
prefix = "$prefix"
[sim]
mode = "realtime"
EOF
"$bin/tactile-sim" --config "$work/sim.toml" run 2>/dev/null &
sim=$!
"$bin/tactiled" --config "$work/daemon.toml" 2>/dev/null &
daemon=$!
ctl() { "$bin/tactilectl" --prefix "$prefix" "$@"; }
sim_ctl() { "$bin/tactile-sim" --config "$work/sim.toml" ctl "$@" >/dev/null; }
# Calibrated off contact: the status says no_contact.
for _ in $(seq 100); do
    ctl status 2>/dev/null | grep -q "no_contact" && break
    sleep 0.1
done
sleep 1
tmux -L "$session" new-session -d -s top -x 120 -y 42 "$bin/tactilectl --prefix $prefix top"
sleep 2
sim_ctl place-contact -- -0.006 0.3 2
sleep 3
ctl target capture >/dev/null
sim_ctl place-contact -- -0.011 -0.2 2
sleep 3
tmux -L "$session" send-keys -t top e
sleep 1.2
tmux -L "$session" capture-pane -p -e -t top > "$work/top.txt"
tmux -L "$session" send-keys -t top d q
mkdir -p docs/img
python3 docs/screen_png.py "$work/top.txt" docs/img/top.png
echo "pictures.sh: wrote docs/img/eval/ and docs/img/top.png"
