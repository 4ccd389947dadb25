#!/usr/bin/env bash
# Everything the GPU check needs, built here into one folder for a GPU machine without
# network access: a portable release binary (no `-C target-cpu=native`, which
# .cargo/config.toml sets for this machine: the GPU machine's CPU may differ), the GPU
# parity tests (`cargo test --no-run`), the shipped scenes, the Vulkan loader as a .deb
# (a GPU machine may lack it) and run.sh, which unpacks the loader, points Vulkan at
# NVIDIA's driver and runs gpu-check.sh from the folder: parity on the real adapter, then
# the GPU figures as one table.
#   scripts/gpu-bundle.sh [DIR]          (default target/gpu-bundle; at most 60 MiB)
#   DIR/run.sh                           (on the GPU machine; OUT=dir keeps the JSON lines)
# A dry run here, on lavapipe and small sizes:
#   SOFTWARE_OK=1 SIZES=16,24 CUT_SIZE=24 RENDER_SIZE=20 STEPS=20 REALTIME_PARTICLES=2000 \
#     REALTIME_SECONDS=0.05 target/gpu-bundle/run.sh
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
dir=$(mkdir -p "${1:-target/gpu-bundle}" && cd "${1:-target/gpu-bundle}" && pwd)
# Its own target folder, so the portable build does not replace this machine's.
export CARGO_TARGET_DIR="$root/target/portable"
export RUSTFLAGS="-C target-cpu=x86-64-v2"
echo "gpu-bundle: building portable binaries ($RUSTFLAGS) into $CARGO_TARGET_DIR"
cargo build --release -q -p sectio
parity=$(cargo test --release -q -p sectio-gpu --test parity --no-run --message-format=json \
  | python3 -c 'import json,sys
for l in sys.stdin:
    m = json.loads(l)
    if m.get("reason") == "compiler-artifact" and m.get("executable") and m["target"]["name"] == "parity":
        print(m["executable"])')
rm -rf "${dir:?}"/*
mkdir -p "$dir/deb"
cp "$CARGO_TARGET_DIR/release/sectio" "$dir/sectio"
cp "$parity" "$dir/parity"
strip "$dir/sectio" "$dir/parity" 2>/dev/null || true
cp -r scenes "$dir/scenes"
cp scripts/gpu-check.sh "$dir/"
if ! (cd "$dir/deb" && apt-get download -q libvulkan1 >/dev/null 2>&1); then
  echo "gpu-bundle: could not download libvulkan1 (no apt here?): the GPU machine needs its own Vulkan loader" >&2
fi
cat > "$dir/run.sh" <<'RUN'
#!/usr/bin/env bash
# Run from anywhere on the GPU machine: the parity tests on the real adapter and the GPU
# figures (scripts/gpu-bundle.sh made this folder).
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
if ! ldconfig -p 2>/dev/null | grep -q libvulkan.so.1; then
  for f in "$here"/deb/*.deb; do [ -e "$f" ] && dpkg -x "$f" /; done
  ldconfig 2>/dev/null || true
fi
nvidia_icd=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
if [ -z "${VK_DRIVER_FILES:-}" ] && [ -e "$nvidia_icd" ]; then
  export VK_DRIVER_FILES="$nvidia_icd"
fi
export SECTIO_BIN="$here/sectio" PARITY_BIN="$here/parity" SECTIO_SCENES="$here/scenes"
exec bash "$here/gpu-check.sh"
RUN
chmod +x "$dir/run.sh" "$dir/gpu-check.sh"
size=$(du -sm "$dir" | cut -f1)
echo "gpu-bundle: $dir, ${size} MiB:"
ls -la "$dir"
if [ "$size" -gt 60 ]; then
  echo "gpu-bundle: ${size} MiB is more than the 60 MiB a bundle may take" >&2
  exit 1
fi
