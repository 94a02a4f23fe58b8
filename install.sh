#!/usr/bin/env bash
# Installs mosculp and everything it needs into the active Python (3.11).
#   bash install.sh          library + command line
#   bash install.sh --test   also the test tools
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
extra=""
[ "${1:-}" = "--test" ] && extra="[test]"
# The BlazePose models ship inside this wheel; its own dependencies (jax,
# opencv-contrib, matplotlib, ...) are not needed to read them.
"$PY" -m pip install --quiet --no-deps "mediapipe==0.10.14"
"$PY" -m pip install --quiet -e ".${extra}"
# Build the Anny body model's cache once per machine (about 1-2 minutes the
# first time, instant afterwards): $ANNY_CACHE_DIR or ~/.cache/mosculp/anny.
"$PY" -m mosculp.body.model
