#!/bin/sh
# The large-render measurement of results/serving_2026-12-24.md: the recon node replays
# the bundled bag and trains, started with the malloc settings the launch gives its nodes;
# after a small warm-up render, a Cyclone DDS peer asks twice for a 2048x2048 pinhole view
# with depth together with a 64x64 one; the node's VmRSS / VmHWM are printed before,
# after each pair and 6 s later (past the transport's 4-s history cleaning), with each
# reply's latency and round trip (ms).
# Run from the repository root, after `cargo build --bins`, in a loopback-only namespace:
#   unshare -n sh results/scripts/render_memory.sh
# (GLIBC_TUNABLES= in front of it measures the glibc default instead.)
set -u
ip link set lo up
D=$(mktemp -d)
S=results/scripts
GLIBC_TUNABLES=${GLIBC_TUNABLES-glibc.malloc.mmap_threshold=4194304} \
  target/debug/stitch4d-recon bags/intersection_s1.mcap --profile ci > "$D/recon.log" 2>&1 & pid=$!
rss() { grep -E "VmRSS|VmHWM" /proc/$pid/status | tr -s ' ' | tr '\n' ' '; echo; }
export CYCLONEDDS_URI="file://$(pwd)/tests/py/cyclonedds-loopback.xml"
P=.venv/bin/python; C=tests/py/dds_render_client.py
$P $C --requests $S/render_memory_small.json --out "$D/warm" --min-step 30 --timeout 200 --in-flight 1 > "$D/c0.log" 2>&1
echo "before (after a small warm-up): $(rss)"
for k in 1 2; do
  $P $C --requests $S/render_memory_pair.json --out "$D/p$k" --min-step 30 --timeout 400 > "$D/c$k.log" 2>&1
  echo "after pair $k: $(rss)"
  $P -c "import json;[print(' id', x['id'], 'status', x['status'], 'latency', round(x['latency_ms']), 'round trip', round(x['round_trip_ms'])) for x in json.load(open('$D/p$k/results.json'))]"
  sleep 6; echo "6 s later: $(rss)"
done
kill -INT $pid; wait $pid
echo "ERROR lines in the node's log: $(grep -c ERROR "$D/recon.log")"
