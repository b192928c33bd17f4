#!/bin/sh
# The large-render memory measurement of results/serving_2026-12-24.md: the recon node
# replays the bundled bag and trains; after a small warm-up render, a Cyclone DDS peer
# asks twice for a 2048x2048 pinhole view with depth together with a 64x64 one; the
# node's VmRSS / VmHWM are printed before, after each pair and 5 s later, and each
# reply's latency and round trip (ms).
# Run from the repository root, after `cargo build --bins`, in a loopback-only namespace:
#   unshare -n sh results/scripts/render_memory.sh
set -u
ip link set lo up
D=$(mktemp -d)
S=results/scripts
target/debug/stitch4d-recon bags/intersection_s1.mcap --profile ci > "$D/recon.log" 2>&1 & pid=$!
rss() { grep -E "VmRSS|VmHWM" /proc/$pid/status | tr -s ' ' | tr '\n' ' '; echo; }
export CYCLONEDDS_URI="file://$(pwd)/tests/py/cyclonedds-loopback.xml"
P=.venv/bin/python; C=tests/py/dds_render_client.py
$P $C --requests $S/render_memory_small.json --out "$D/warm" --min-step 30 --timeout 200 --in-flight 1 > "$D/c0.log" 2>&1
echo "before (after a small warm-up): $(rss)"
for k in 1 2; do
  $P $C --requests $S/render_memory_pair.json --out "$D/p$k" --min-step 30 --timeout 200 > "$D/c$k.log" 2>&1
  echo "after pair $k: $(rss)"
  $P -c "import json;[print(' id', x['id'], 'status', x['status'], 'latency', round(x['latency_ms']), 'round trip', round(x['round_trip_ms'])) for x in json.load(open('$D/p$k/results.json'))]"
done
sleep 5; echo "5 s later: $(rss)"
kill -INT $pid; wait $pid
