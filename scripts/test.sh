#!/usr/bin/env bash
# Install everything (scripts/setup.sh) and run the test suite.
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh
exec .venv/bin/python -m pytest -q "$@"
