#!/usr/bin/env bash
# Set up fabrivla-rl on a fresh Debian machine: system libraries (OSMesa, Chromium), a virtual environment
# in .venv, the CPU build of PyTorch and the package with its test tools and the LIBERO and
# ManiSkill3 extras. Idempotent.
set -euo pipefail
cd "$(dirname "$0")/.."

# MuJoCo renders off-screen through OSMesa (software OpenGL) on machines without a GPU.
if ! ldconfig -p 2>/dev/null | grep -q 'libOSMesa\.so'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing libosmesa6 (software OpenGL for MuJoCo rendering)"
    apt-get install -y -q libosmesa6 >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q libosmesa6 >/dev/null; }
  else
    echo "setup: MuJoCo rendering needs Debian's libosmesa6; install it with: sudo apt-get install -y libosmesa6" >&2
    exit 1
  fi
fi

# The review-page test drives a real headless browser: Debian's Chromium and its driver
# (never a browser download, which fails offline).
# Optional: without it everything else works and that one test is skipped with a one-line reason.
if ! command -v chromium >/dev/null || ! command -v chromedriver >/dev/null; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    echo "setup: installing chromium and chromium-driver (the review-page browser test)"
    apt-get install -y -q chromium chromium-driver >/dev/null 2>&1 \
      || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q chromium chromium-driver >/dev/null 2>&1; } \
      || echo "setup: could not install chromium; the browser test will be skipped (sudo apt-get install -y chromium chromium-driver)" >&2
  else
    echo "setup: the browser test needs Debian's Chromium (skipped without it): sudo apt-get install -y chromium chromium-driver" >&2
  fi
fi

PYTHON=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
# The CPU wheel first: an unpinned torch would pull a multi-GB CUDA build.
.venv/bin/pip install -q --disable-pip-version-check torch==2.13.0
# The LIBERO extra (robosuite, LIBERO's scenes and initial states) and the ManiSkill3 extra are part of
# the test set-up; torch stays the CPU build installed above (neither extra asks for another).
# uv installs the rest (about 1 min here, against 4 with pip; it does not look where the CPU torch
# wheel lies, hence pip above); pip does it where uv cannot be installed. Both write the bytecode
# (uv only when asked): where PYTHONDONTWRITEBYTECODE is set, as on this machine, a process would
# otherwise compile TorchRL, SciPy, pandas, transformers ... from source each time it starts
# (measured: importing the stack 16 s without, 8 s with; every spawned worker and CLI test pays it).
PACKAGE=(-e ".[test,serve,libero,maniskill]" torch==2.13.0)
if ! { .venv/bin/pip install -q --disable-pip-version-check uv 2>/dev/null \
  && .venv/bin/uv pip install -q --compile-bytecode --python .venv/bin/python "${PACKAGE[@]}"; }; then
  echo "setup: uv could not install the package; installing with pip (slower)" >&2
  .venv/bin/pip install -q --disable-pip-version-check "${PACKAGE[@]}"
fi
# openpi's own client, for the test that calls `fabrivla-rl serve` with it: its metadata pins
# numpy<2, which its websocket client does not need (it imports msgpack, websockets and numpy only)
.venv/bin/pip install -q --disable-pip-version-check --no-deps openpi-client==0.1.2
# this package's own modules too (an edited module is recompiled in memory, as without them)
.venv/bin/python -m compileall -q fabrivla_rl >/dev/null || true
echo "setup: ready (.venv)"
