#!/usr/bin/env bash
# The GPU backend on a machine with an NVIDIA GPU, in one go (under 8 minutes on an H100
# with 16 cores, most of it the cold build): build, parity tests on the real adapter,
# benchmarks, and a short table to paste into a closing note.
#   scripts/gpu-check.sh            (OUT=dir keeps the JSON lines; default /tmp/sectio-gpu)
# A dry run on a machine without one, on lavapipe and small sizes:
#   SOFTWARE_OK=1 SIZES=16,24 CUT_SIZE=24 RENDER_SIZE=20 STEPS=20 REALTIME_PARTICLES=2000 \
#     REALTIME_SECONDS=0.05 scripts/gpu-check.sh
set -euo pipefail
sizes=${SIZES:-64,100,160}
cut_size=${CUT_SIZE:-160}
steps=${STEPS:-500}
render_size=${RENDER_SIZE:-100}
realtime_particles=${REALTIME_PARTICLES:-100000,1000000}
realtime_seconds=${REALTIME_SECONDS:-0.5}
backend=auto
[ "${SOFTWARE_OK:-0}" = 1 ] && backend=gpu
root=$(cd "$(dirname "$0")/.." && pwd)
scenes=${SECTIO_SCENES:-$root/scenes}
[ -z "${SECTIO_BIN:-}" ] && cd "$root"
out=${OUT:-/tmp/sectio-gpu}
mkdir -p "$out"
export SECTIO_REQUIRE_GPU=1
start=$(date +%s)

echo "== machine"
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null || echo "(no nvidia-smi)"
nproc

# From a bundle (scripts/gpu-bundle.sh: SECTIO_BIN and PARITY_BIN set by its run.sh) there
# is nothing to build; from a checkout, build here.
if [ -n "${SECTIO_BIN:-}" ]; then
  sectio="$SECTIO_BIN"
  echo "== prebuilt: $sectio"
else
  echo "== build ($(cargo --version))"
  cargo build --release -q -p sectio
  sectio="$root/target/release/sectio"
fi
"$sectio" info --adapters | tee "$out/adapters.txt"
if [ "$backend" = auto ] && grep -q "auto picks cpu" "$out/adapters.txt"; then
  echo "gpu-check: wgpu sees no hardware adapter (is the NVIDIA Vulkan driver installed?)" >&2
  exit 1
fi

echo "== parity tests on the hardware adapter"
if [ -n "${PARITY_BIN:-}" ]; then
  parity() { "$PARITY_BIN" --test-threads 1 --nocapture; }
else
  parity() { cargo test --release -q -p sectio-gpu -- --nocapture; }
fi
parity > "$out/parity.txt" 2>&1 || {
  tail -n 40 "$out/parity.txt"; echo "gpu-check: parity tests FAILED" >&2; exit 1; }
grep -E "engines differ|identical|test result" "$out/parity.txt"

echo "== benchmarks"
: > "$out/bench.jsonl"
# The CPU backend on the same machine first, as the baseline of the same run.
"$sectio" bench --backend cpu --size "${sizes##*,}" --json | tee -a "$out/bench.jsonl"
"$sectio" bench --backend "$backend" --size "$sizes" --steps "$steps" --reps 5 --json | tee -a "$out/bench.jsonl"
"$sectio" bench --backend "$backend" --size "$cut_size" --cut --json | tee -a "$out/bench.jsonl"
# The particle contacts: a box cut in two and falling, the step with and without them.
"$sectio" bench --backend "$backend" --size "${sizes##*,}" --contacts --steps "$steps" --json | tee -a "$out/bench.jsonl"
# The viewer's target: frames/s at 1M particles while simulating, offscreen at 1920x1080.
"$sectio" bench --backend "$backend" --size "${render_size}" --render 1920x1080 --frames 120 --json | tee -a "$out/bench.jsonl"
# The real-time factor of paper-soft scaled up, the whole loop (a read-back per frame):
# both solvers on the GPU, and on the CPU of the same machine as the baseline.
"$sectio" bench --backend "$backend" --realtime "$scenes/paper-soft.toml" --particles "$realtime_particles" \
  --seconds "$realtime_seconds" --json | tee -a "$out/bench.jsonl"
"$sectio" bench --backend cpu --realtime "$scenes/paper-soft.toml" --particles "${realtime_particles%%,*}" \
  --seconds "$realtime_seconds" --json | tee -a "$out/bench.jsonl"

echo "== table ($(( $(date +%s) - start )) s so far)"
python3 - "$out/bench.jsonl" <<'PY'
import json, sys
rows = [json.loads(l) for l in open(sys.argv[1]) if l.strip()]
H100_BW = 3.35e12  # bytes/s, H100 SXM HBM3
print(f"bandwidth limit of the step at 56 B/particle-step on an H100: {H100_BW / 56 / 1e9:.0f} G particle-steps/s")
print("| measurement | engine | figure |")
print("|---|---|---|")
rate = lambda v: f"{v/1e9:.2f} G" if v >= 1e9 else f"{v/1e6:.1f} M"
for r in rows:
    if r["bench"] == "step":
        print(f"| step {r['n']}^3 ({r['particles']:,} particles) | {r['engine']} | "
              f"{rate(r['particle_steps_per_s'])} particle-steps/s "
              f"({r['median_s']/r['steps']*1e3:.3f} ms/step, {r['implied_gb_per_s']:.1f} GB/s) |")
    elif r["bench"] == "contacts":
        print(f"| contacts {r['n']}^3 cut in two, {r['candidates']:,} can touch | {r['engine']} | "
              f"{r['contacts_ms']:.3f} ms/step = {r['contacts_over_step']:.2f} of the step ({r['step_ms']:.3f} ms) |")
    elif r["bench"] == "realtime":
        print(f"| real time, {r['scene']} at {r['particles']:,} particles, {r['integrator']} (dt {r['dt_s']:.2e} s) | {r['engine']} | "
              f"{r['realtime_factor']:.3f}x real time ({r['steps_per_s']:.1f} steps/s) |")
    elif r["bench"] == "render":
        print(f"| viewer frame {r['n']}^3 ({r['particles']:,} particles), {r['width']}x{r['height']} | {r['engine']} | "
              f"{r['frames_per_s']:.1f} frames/s, one simulation step per frame |")
    else:
        for a in r["algorithms"]:
            print(f"| blade move {r['n']}^3, {a['algorithm']} | {r['engine']} | "
                  f"median {a['median_ms']:.3f} ms, max {a['max_ms']:.3f} ms; "
                  f"pieces {a['pieces_median_ms']:.3f} ms median |")
PY
echo "gpu-check: done in $(( $(date +%s) - start )) s"
