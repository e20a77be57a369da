#!/usr/bin/env bash
# Set up mitsuba-btf from a fresh clone: .venv, the package with its test extras,
# and (when root on Debian/Ubuntu without a usable libLLVM) libllvm19 for the
# fast llvm_ad_rgb variant.  Idempotent; safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

have_good_llvm() {
  # A libLLVM of major version 16-20 on the loader's paths (drjit 1.5 aborts with 15).
  { ldconfig -p 2>/dev/null | grep -oE 'libLLVM(-[0-9]+|\.so\.[0-9]+)' ;
    ls /usr/lib/*/libLLVM* /usr/lib/libLLVM* /usr/lib64/libLLVM* 2>/dev/null ; } |
    grep -qE 'libLLVM(-(1[6-9]|20)|\.so\.(1[6-9]|20))'
}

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
.venv/bin/python -m pip install -q -e '.[test]'
echo "setup: done ($(.venv/bin/mitsuba-btf info | head -1))"
