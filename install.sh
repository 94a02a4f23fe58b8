#!/usr/bin/env bash
# Installs mosculp and everything it needs into the active Python (3.11).
#   bash install.sh          library + command line
#   bash install.sh --test   also the test tools
set -euo pipefail
cd "$(dirname "$0")"
PY=${PYTHON:-python3}
extra=""
[ "${1:-}" = "--test" ] && extra="[test]"

# pip installs into the active Python on purpose: no note on running it as root.
export PIP_ROOT_USER_ACTION=ignore
# pip, less one note that only a machine's pip configuration causes: a local index it names
# (file:...) with no page for the project asked for. Every other line and pip's exit status pass.
pip_() {
  { "$PY" -m pip "$@" 2>&1 1>&3 3>&- |
      sed -E "/^WARNING: Location 'file:[^']*' is ignored: it is neither a file nor a directory\.\$/d" >&2; } 3>&1
}
# Debian packages, only as root and where apt-get exists; a failure prints one line (what then skips).
apt_() {
  local why=$1; shift
  command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ] || return 0
  (apt-get install -y -qq "$@" >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 &&
    apt-get install -y -qq "$@" >/dev/null 2>&1; }) || echo "install.sh: could not install $* ($why)"
}

# Rendering needs EGL + Mesa (software OpenGL on CPU).
if ! ldconfig -p 2>/dev/null | grep -q "libEGL_mesa.so"; then
  apt_ "rendering needs them" libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglx-mesa0 libgles2
fi
pip_ install --quiet -e ".${extra}"

# The BlazePose models: two .tflite files read out of the mediapipe==0.10.14 wheel, which is
# downloaded (never installed: its own dependencies are not needed), their sizes and SHA-256
# checked against mosculp.keypoints.blazepose. Skipped when the installed ones check out.
if ! models=$("$PY" -m mosculp.keypoints.blazepose 2>/dev/null); then
  wheels=$(mktemp -d)
  trap 'rm -rf "$wheels"' EXIT
  pip_ download --quiet --no-deps --only-binary=:all: -d "$wheels" \
    "$("$PY" -c 'from mosculp.keypoints.blazepose import MEDIAPIPE; print(MEDIAPIPE)')"
  models=$("$PY" -m mosculp.keypoints.blazepose "$wheels"/mediapipe-*.whl)
  rm -rf "$wheels"
fi

# three.js for the browser viewer (and the tests that open our GLB files with it), from npm
# into web/node_modules; node/npm come from Debian when missing.
command -v npm >/dev/null 2>&1 || apt_ "the 3D viewer needs three.js" nodejs npm
if command -v npm >/dev/null 2>&1; then
  npm install --prefix web --no-audit --no-fund --silent >/dev/null || echo "install.sh: npm install failed"
  # BlazePose heavy (mosculp track --detector heavy), from npm's @mediapipe/pose, size and SHA-256 checked
  heavy=web/node_modules/@mediapipe/pose/pose_landmark_heavy.tflite
  [ -f "$heavy" ] && { "$PY" -m mosculp.keypoints.blazepose --heavy "$heavy" >/dev/null ||
    echo "install.sh: the heavy BlazePose model did not check out (--detector heavy will say so)"; }
else
  echo "install.sh: no npm: the 3D viewer needs three.js (web/node_modules); GLB tests with three.js skip;" \
       "--detector heavy needs npm's @mediapipe/pose"
fi
if [ -n "$extra" ]; then
  # Chromium for the browser tests of the web app (Playwright drives the system browser; it
  # never downloads one), PrusaSlicer and admesh for the print tests: Debian's, when missing.
  command -v chromium >/dev/null 2>&1 || apt_ "browser tests skip" chromium
  { command -v prusa-slicer && command -v admesh; } >/dev/null 2>&1 ||
    apt_ "slicer tests skip" prusa-slicer admesh
fi
# Build the Anny body model's cache once per machine (about 1-2 minutes the
# first time, instant afterwards): $ANNY_CACHE_DIR or ~/.cache/mosculp/anny.
"$PY" -m mosculp.body.model
what="mosculp $("$PY" -c 'from importlib.metadata import version; print(version("mosculp"))')"
[ -n "$extra" ] && what="$what with its test tools"
echo "install.sh: installed $what (editable, from $(pwd)) for $("$PY" -c 'import sys; print(sys.executable)'); BlazePose models in $models"
