#!/usr/bin/env bash
# Set up mitsuba-btf from a fresh clone: .venv, the package with its test extras,
# and (when root on Debian/Ubuntu without a usable libLLVM) libllvm19 for the
# fast llvm_ad_rgb variant.  Idempotent; safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

have_good_llvm() {
  # A libLLVM of major version 16-20 on the loader's paths (drjit 1.5 aborts with 15).
  # The candidates are collected first and matched after: under pipefail, a pipeline whose
  # `ls` matched no file (or whose grep -q closed it early) fails even when a match exists.
  # LLVM_SEARCH_DIRS (space-separated) replaces the default folders and skips ldconfig (tests).
  local names="" d
  if [ -z "${LLVM_SEARCH_DIRS:-}" ]; then
    names="$(ldconfig -p 2>/dev/null || true)"
  fi
  for d in ${LLVM_SEARCH_DIRS:-/usr/lib/* /usr/lib /usr/lib64 /usr/local/lib}; do
    [ -d "$d" ] || continue
    names="$names
$(ls "$d" 2>/dev/null || true)"
  done
  grep -qE 'libLLVM(-(1[6-9]|20)|\.so\.(1[6-9]|20))' <<<"$names"
}

# `setup.sh --check-llvm` answers only that question (exit 0: a usable libLLVM is present).
if [ "${1:-}" = "--check-llvm" ]; then
  have_good_llvm
  exit
fi

if ! have_good_llvm; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing libllvm19 for the fast llvm_ad_rgb variant"
    apt-get update -qq >/dev/null 2>&1 || true
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null 2>&1 \
      || echo "setup: could not install libllvm19; mitsuba-btf will use the slow scalar_rgb variant"
  else
    echo "setup: no libLLVM 16-20 found and not root on Debian/Ubuntu; mitsuba-btf will use scalar_rgb"
  fi
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
# setuptools' build backend warns on every editable install ("Editable installation ... folders with
# the same name"), which is noise for this checkout: the warning filter reaches its subprocess.
PYTHONWARNINGS=ignore .venv/bin/python -m pip install -q -e '.[test]'
# The whole output is read (no `| head`, which closes the pipe on a still-writing command).
info="$(.venv/bin/mitsuba-btf info)"
echo "setup: done (${info%%$'\n'*})"
