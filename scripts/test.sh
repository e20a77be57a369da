#!/usr/bin/env bash
# Install everything (scripts/setup.sh) and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
# The report's browser test needs Chromium; install it where we can (it is skipped, with the
# reason printed, where we cannot).
if ! command -v chromium >/dev/null 2>&1 && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  echo "test: installing chromium for the report's browser test"
  apt-get update -qq >/dev/null 2>&1 || true
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1 \
    || echo "test: could not install chromium; the browser test will be skipped"
fi
# Both cores (pytest-xdist, one process per core), and a hung test fails with its traceback
# instead of stalling the run (pytest-timeout, 15 min per test).
exec .venv/bin/python -m pytest -q -rs -n auto --timeout 900 "$@"
