#!/usr/bin/env bash
# Creates the Python venv the interop tests (tests/bag_interop.rs) use: <repo>/.venv with
# rosbags, mcap, mcap-ros2-support and numpy at the versions tested (requirements.txt).
set -euo pipefail
repo="$(cd "$(dirname "$0")/../.." && pwd)"
python3 -m venv "$repo/.venv"
"$repo/.venv/bin/pip" install --quiet -r "$repo/tests/py/requirements.txt"
echo "venv ready: $repo/.venv/bin/python"
