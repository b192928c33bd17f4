#!/usr/bin/env bash
# One short run on a machine with a real GPU (a lent device machine, or a user's GPU
# server): the GPU parity tests on the hardware adapter, then the rasterizer bench and a
# short training run on the CPU reference and on the GPU side by side. Everything goes to
# $OUT (default out/gpu_check): gpu_tests.log, bench.json, bench.txt, train_{cpu,gpu}.log.
#
#   OUT=/tmp/out bash tests/gpu_device_check.sh            # builds first (needs the crates)
#   STITCH4D_BIN=path/to/stitch4d bash tests/gpu_device_check.sh   # a binary built elsewhere
#
# STITCH4D_GPU_ADAPTER=<name substring> picks the adapter; `auto` refuses CPU adapters, so
# the GPU rows are a real GPU or the run says there is none.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${OUT:-out/gpu_check}
mkdir -p "$out"
command -v nvidia-smi >/dev/null && nvidia-smi -L | tee "$out/device.txt" || true
if [ -z "${STITCH4D_BIN:-}" ]; then
  cargo build -q
  STITCH4D_REQUIRE_GPU=1 cargo test -q --lib gpu:: -- --nocapture 2>&1 | tee "$out/gpu_tests.log" \
    | grep -E "test result|GPU vs|relative L2" || true
  bin=target/debug/stitch4d
else
  bin=$STITCH4D_BIN
fi
"$bin" bench --backend cpu,auto --quick --runs 5 --train-batch 4 --json > "$out/bench.json"
"$bin" bench --backend cpu,auto --quick --runs 5 --train-batch 4 | tee "$out/bench.txt"
for b in cpu auto; do
  t0=$(date +%s)
  "$bin" train bags/intersection_s1.mcap --out "$out/train_$b" --iterations 300 \
    --backend "$b" > "$out/train_$b.log" 2>&1 || echo "train $b failed" >&2
  echo "train --backend $b: $(( $(date +%s) - t0 )) s" | tee -a "$out/train_$b.log"
  grep -E "PSNR|backend" "$out/train_$b.log" | tail -3
done
