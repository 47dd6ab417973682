#!/usr/bin/env bash
# The test command: installs what a fresh machine lacks, then runs every test.
# Usage: bash scripts/test.sh
set -euo pipefail
cd "$(dirname "$0")/.."
# Tests that need ../shared, the dev evaluation brackets or Python's cross-check packages skip
# with a message where they are missing; with SHARPHDR_REQUIRE_DATA=1 (as .ci/run sets it)
# they fail instead.
# Python is only used for cross-checks against the independent scorer in ../shared/eval.
if command -v python3 >/dev/null; then
  python3 -c "import numpy, scipy, cv2, skimage, OpenEXR, piexif" 2>/dev/null ||
    python3 -m pip install --quiet numpy scipy opencv-python-headless openexr scikit-image piexif ||
    echo "warning: could not install the Python cross-check packages; those tests will skip (fail under SHARPHDR_REQUIRE_DATA)" >&2
fi
# The synthetic evaluation brackets (real HDR images, curves and kernels from ../shared/data),
# used by the end-to-end tests; built once, reused.
EVAL_DEV="${SHARPHDR_EVAL_DEV:-$PWD/target/evalout/dev}"
if [ -d ../shared/eval ] && python3 -c "import cv2, OpenEXR, piexif, scipy" 2>/dev/null; then
  if [ ! -f "$EVAL_DEV/.complete" ]; then
    (cd ../shared/eval && python3 bench.py build dev "$EVAL_DEV" >/dev/null) && touch "$EVAL_DEV/.complete"
  fi
  export SHARPHDR_EVAL_DEV="$EVAL_DEV"
fi
# /bin/kill (procps) for the interrupt tests, which signal a running merge
[ -x /bin/kill ] || [ -x /usr/bin/kill ] || { apt-get update -qq && apt-get install -y -qq procps >/dev/null; } ||
  echo "warning: could not install procps (kill); the interrupt tests will fail" >&2
# Headless Chromium for the HTML report test (skips with a message where it cannot be installed)
command -v chromium >/dev/null || { apt-get update -qq && apt-get install -y -qq chromium >/dev/null; } ||
  echo "warning: could not install chromium; the browser tests will skip" >&2
cargo test --workspace --all-targets
# the library's documentation examples (--all-targets leaves doctests out)
cargo test --doc -p sharphdr
# The Python package (python/): built by pip through maturin into a virtual environment under
# target/, in the dev profile (dependencies optimised, as `cargo test` builds them; a release
# build would take minutes more), then its tests, which compare it with the command line
# built above. `pip install ./python` alone builds in release.
if command -v python3 >/dev/null; then
  VENV=target/pyvenv
  [ -x "$VENV/bin/python" ] || python3 -m venv "$VENV"
  "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check "maturin>=1.7,<2" pytest numpy
  # (the build backend runs the environment's `maturin` from PATH)
  PATH="$PWD/$VENV/bin:$PATH" MATURIN_PEP517_ARGS="--profile dev" \
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check --no-build-isolation ./python
  SHARPHDR_CLI="$PWD/target/debug/sharphdr" "$VENV/bin/python" -m pytest -q python/tests
elif [ "${SHARPHDR_REQUIRE_DATA:-0}" = 1 ]; then
  echo "error: python3 is needed for the Python package's tests" >&2
  exit 1
else
  echo "warning: no python3; the Python package's tests are skipped" >&2
fi
