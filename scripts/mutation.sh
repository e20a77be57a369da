#!/usr/bin/env bash
# Mutation testing with mutmut: per scope, the share of mutants the tests kill, and the
# survivors by name.  Too slow for CI (hours for every scope on two cores): run it by hand.
#
# Usage: scripts/mutation.sh [SCOPE ...]
#   SCOPE: directions | io_btf | plugin | synthesis | blend | options | hfs | energy   (default: all eight)
#   MUTATION_TESTS: the test files to run instead of the scope's list (quoted, comma-separated, as
#   in TESTS below), e.g. '"tests/test_btf.py", "tests/test_pack.py"' for a quick partial figure.
#   MUTATION_SAMPLE=N (and MUTATION_SEED, default 0): run only N mutants drawn uniformly at random
#   from those not tested yet, and print, besides the exact figure over the tested ones, the kill
#   share over the whole scope that the sample estimates, with its 95 % interval
#   (scripts/mutation_sample.py).  A re-run continues the same sample.
#   MUTATION_ONLY (with MUTATION_SAMPLE; comma-separated shell patterns of mutant names, e.g.
#   '*x_build_candidate_table__mutmut_*,*x_build_neighbour_table__mutmut_*'): draw the sample from
#   the untested mutants these match only, to measure one part of a scope on its own.
#   MUTATION_REFRESH_TESTS=1: copy the checkout's tests/ into the scope's copy first (new tests,
#   the same mutated code).  mutmut forgets every result when a test file changes, so the script
#   keeps, in results.txt, each mutant's newest status over all runs (tests only grow: a kill stays
#   a kill; a survivor from older tests is counted as one until it runs again).
#   MUTATION_RERUN_SURVIVORS=1: run only the survivors again (after MUTATION_REFRESH_TESTS).
#   MUTATION_DIR (default /tmp/mitsuba-btf-mutation): one scratch copy per scope, so the checkout
#   itself is never mutated; a re-run continues where an interrupted one stopped (mutmut's cache).
#
# Each scope mutates its modules and runs only the test files that exercise them (mutmut further
# keeps, per mutant, the tests that call the mutated function).  Targets: >= 90 % killed
# for directions, io_btf and plugin, >= 80 % for synthesis and hfs.  "Killed" counts mutants a test
# failed on, that timed out, or under which the test process crashed (mutmut's "segfault": an
# out-of-range index reaching a compiled drjit kernel; the suite fails, so the mutant is detected);
# "survived" those every test passed on.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
py="$root/.venv/bin/python"
[ -x "$py" ] || { echo "mutation.sh: run scripts/setup.sh first (no .venv)" >&2; exit 2; }
"$py" -m pip install -q "mutmut==3.10.0"
mutmut="$root/.venv/bin/mutmut"
base="${MUTATION_DIR:-/tmp/mitsuba-btf-mutation}"

declare -A SOURCES=(
  [directions]='"mitsuba_btf/directions.py"'
  [io_btf]='"mitsuba_btf/io/btf.py"'
  [plugin]='"mitsuba_btf/plugin/*"'
  [synthesis]='"mitsuba_btf/synthesis/blockcopy.py", "mitsuba_btf/synthesis/blend.py", "mitsuba_btf/synthesis/driver.py"'
  [options]='"mitsuba_btf/synthesis/options.py"'
  [blend]='"mitsuba_btf/synthesis/blend.py"'
  [hfs]='"mitsuba_btf/recovery/hfs.py"'
  [energy]='"mitsuba_btf/recovery/energy.py"'
)
declare -A TESTS=(
  [directions]='"tests/test_directions.py"'
  [io_btf]='"tests/test_btf.py", "tests/test_pack.py", "tests/test_synthesis.py", "tests/test_damage.py", "tests/test_compress.py", "tests/test_plugin.py"'
  [plugin]='"tests/test_plugin.py", "tests/test_compress.py"'
  [synthesis]='"tests/test_synthesis.py"'
  [options]='"tests/test_synthesis.py", "-k", "option or defaults_from"'
  [blend]='"tests/test_synthesis.py", "-k", "part_level or blend or synthesize_image or quadrilinear or grid"'
  [hfs]='"tests/test_recovery.py"'
  [energy]='"tests/test_recovery.py", "-k", "energy or footprint"'
)
declare -A TARGET=([directions]=90 [io_btf]=90 [plugin]=90 [synthesis]=80 [options]=90 [blend]=80 [hfs]=80 [energy]=80)

collect() {  # $work/results.txt: the newest status of each mutant over the scope's runs
  (cd "$work" && "$mutmut" results --all true > results_run.txt 2>&1) || true
  if [ -s "$work/results.txt" ]; then
    "$py" scripts/mutation_sample.py merge "$work/results.txt" "$work/results_run.txt" "$work/results.txt"
  else
    cp "$work/results_run.txt" "$work/results.txt"
  fi
}

scopes=("$@")
[ ${#scopes[@]} -gt 0 ] || scopes=(directions io_btf plugin synthesis blend options hfs energy)
status=0
for scope in "${scopes[@]}"; do
  if [ -z "${SOURCES[$scope]:-}" ]; then
    echo "mutation.sh: unknown scope '$scope' (choose from ${!SOURCES[*]})" >&2
    exit 2
  fi
  work="$base/$scope"
  if [ ! -f "$work/pyproject.toml" ]; then
    mkdir -p "$work"
    git archive HEAD | tar -x -C "$work"
    # The whole package is copied (its data files too); only the scope's modules are mutated.
    printf '\n[tool.mutmut]\nsource_paths = ["mitsuba_btf"]\nalso_copy = ["mitsuba_btf/data", "scripts"]\nonly_mutate = [%s]\npytest_add_cli_args_test_selection = [%s]\n' \
      "${SOURCES[$scope]}" "${MUTATION_TESTS:-${TESTS[$scope]}}" >> "$work/pyproject.toml"
    # mutmut leaves decorated functions alone, and numba would compile every mutant: the compiled
    # kernels are mutated as the plain Python functions they are written as (the tests of the scope
    # use small arrays, so they run uncompiled in seconds).
    [ "$scope" != energy ] || sed -i '/^@njit(\*\*_JIT)$/d' "$work/mitsuba_btf/recovery/energy.py"
  fi
  echo "== $scope: mutating ${SOURCES[$scope]} (in $work)"
  if [ -n "${MUTATION_REFRESH_TESTS:-}" ]; then
    # The checkout's tests replace the copy's (and mutmut's own copy of them); mutmut then forgets
    # its results, and results.txt keeps each mutant's newest one (collect below).
    collect
    rm -rf "$work/tests" "$work/mutants/tests"
    cp -r tests "$work/tests"
    [ ! -d "$work/mutants" ] || cp -r tests "$work/mutants/tests"
  fi
  if [ -n "${MUTATION_SAMPLE:-}${MUTATION_RERUN_SURVIVORS:-}" ]; then
    collect
    if ! grep -qE ': (not checked|killed|survived)$' "$work/results.txt"; then
      # A fresh copy has no mutants yet: a name that matches none makes mutmut generate them (and
      # its per-test statistics) and then stop.
      (cd "$work" && "$mutmut" run "no-such-mutant" > run.log 2>&1) || true
      collect
    fi
    if [ -n "${MUTATION_RERUN_SURVIVORS:-}" ]; then
      mapfile -t named < <("$py" scripts/mutation_sample.py survivors "$work/results.txt")
    else
      "$py" scripts/mutation_sample.py draw "$work/results.txt" "$MUTATION_SAMPLE" "${MUTATION_SEED:-0}" "$work" "${MUTATION_ONLY:-}"
      mapfile -t named < <("$py" scripts/mutation_sample.py pending "$work/results.txt" "$work")
    fi
    # Named mutants run whatever their stored result: only those chosen above are named.
    [ ${#named[@]} -eq 0 ] || [ -z "${named[0]}" ] ||
      (cd "$work" && "$mutmut" run --max-children "${MUTATION_CHILDREN:-2}" "${named[@]}" > run.log 2>&1) || true
  else
    (cd "$work" && "$mutmut" run --max-children "${MUTATION_CHILDREN:-2}" > run.log 2>&1) || true
  fi
  collect
  # Lines "    name: status"; statuses as mutmut prints them.
  killed=$(grep -cE ': (killed|timeout|segfault)$' "$work/results.txt" || true)
  survived=$(grep -cE ': survived$' "$work/results.txt" || true)
  other=$(grep -cE ': (no tests|skipped|suspicious|not checked)$' "$work/results.txt" || true)
  total=$((killed + survived))
  if [ "$total" -eq 0 ]; then
    echo "   no mutant was tested (see $work/run.log)"
    status=1
    continue
  fi
  rate=$(( 1000 * killed / total ))
  verdict="meets"
  [ "$rate" -ge $(( 10 * TARGET[$scope] )) ] || verdict="MISSES"
  # With a sample, the tested mutants are not the whole scope: the estimate below decides.
  if [ -n "${MUTATION_SAMPLE:-}" ]; then
    verdict="$verdict over the tested ones"
  elif [ "$verdict" = MISSES ]; then
    status=1
  fi
  printf '   killed %d of %d (%d.%d %%), target %d %%: %s; %d not run (no covering test, skipped, or not reached by an interrupted run)\n' \
    "$killed" "$total" $((rate / 10)) $((rate % 10)) "${TARGET[$scope]}" "$verdict" "$other"
  grep -E ': survived$' "$work/results.txt" | sed 's/: survived$//; s/^ */   survivor: /' || true
  if [ -n "${MUTATION_SAMPLE:-}" ]; then
    "$py" scripts/mutation_sample.py estimate "$work/results.txt" "$work" "${TARGET[$scope]}" || status=1
  fi
done
exit $status
