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
# Rendering needs EGL + Mesa (software OpenGL on CPU); Debian packages when missing and we are root.
if ! ldconfig -p 2>/dev/null | grep -q "libEGL_mesa.so" && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  pk="libegl1 libegl-mesa0 libgl1-mesa-dri libgl1 libglx-mesa0 libgles2"
  (apt-get install -y -qq $pk >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 &&
    apt-get install -y -qq $pk >/dev/null 2>&1; }) || echo "install.sh: could not install the EGL/Mesa libraries"
fi
"$PY" -m pip install --quiet --no-deps "mediapipe==0.10.14"
"$PY" -m pip install --quiet -e ".${extra}"
# three.js for the browser viewer (and the tests that open our GLB files with it), from npm
# into web/node_modules; node/npm come from Debian when missing and we may install packages.
if ! command -v npm >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  (apt-get install -y -qq nodejs npm >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 &&
    apt-get install -y -qq nodejs npm >/dev/null 2>&1; }) || echo "install.sh: could not install node/npm"
fi
if command -v npm >/dev/null 2>&1; then
  npm install --prefix web --no-audit --no-fund --silent >/dev/null || echo "install.sh: npm install failed"
else
  echo "install.sh: no npm: the 3D viewer needs three.js (web/node_modules); GLB tests with three.js skip"
fi
# Chromium for the browser tests of the web app (Playwright drives the system browser; it
# never downloads one): Debian's package when missing and we are root.
if [ -n "$extra" ] && ! command -v chromium >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
  (apt-get install -y -qq chromium >/dev/null 2>&1 || { apt-get update -qq >/dev/null 2>&1 &&
    apt-get install -y -qq chromium >/dev/null 2>&1; }) || echo "install.sh: could not install chromium (browser tests skip)"
fi
# Build the Anny body model's cache once per machine (about 1-2 minutes the
# first time, instant afterwards): $ANNY_CACHE_DIR or ~/.cache/mosculp/anny.
"$PY" -m mosculp.body.model
