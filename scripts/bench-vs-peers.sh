#!/usr/bin/env bash
# Sectio's CPU step against the Taichi peer (../shared/peers), measured in the same run on
# the same machine, alternating so that both see the same load. Prints a ratio.
#   scripts/bench-vs-peers.sh [N] [ROUNDS]
set -euo pipefail
n=${1:-100}
rounds=${2:-3}
root=$(cd "$(dirname "$0")/.." && pwd)
peers=${PEERS_DIR:-$root/../shared/peers}
venv=${PEERS_VENV:-$HOME/.peers-venv}
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
  "$venv/bin/pip" install -q taichi numpy
fi
cargo build --release -q --manifest-path "$root/Cargo.toml"
sectio="$root/target/release/sectio"
for r in $(seq "$rounds"); do
  (cd "$peers" && "$venv/bin/python" bench.py --impl taichi --n "$n" --steps 15 --reps 3) | tail -n 1 > /tmp/sectio-peer.json
  "$sectio" bench --size "$n" --steps 15 --reps 3 --json > /tmp/sectio-own.json
  python3 - /tmp/sectio-peer.json /tmp/sectio-own.json "$r" <<'PY'
import json, sys
peer = json.load(open(sys.argv[1])); own = json.load(open(sys.argv[2]))
p, o = peer["particle_steps_per_s"], own["particle_steps_per_s"]
print(f"round {sys.argv[3]}: {own['n']}^3  taichi {p/1e6:6.1f} M/s   sectio ({own['engine']}) {o/1e6:6.1f} M/s   ratio {o/p:4.1f}x")
PY
done
