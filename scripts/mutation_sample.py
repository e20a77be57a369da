"""Mutant sampling for ``scripts/mutation.sh``: draw, resume and estimate.

A scope whose every mutant takes hours on two cores is measured in two strata: the mutants an
earlier run already tested (their share is exact), and a uniform random sample of the rest (its
share estimates the rest's).  The estimate over the whole scope weights the sampled share by the
size of the stratum it was drawn from, and its 95 % interval is the Wilson interval of the sampled
share carried through that weighting.

Usage (paths are a scope's scratch files):

    mutation_sample.py draw RESULTS N SEED OUTDIR [PATTERNS]  # writes OUTDIR/sample.txt, OUTDIR/unchecked.txt
    mutation_sample.py pending RESULTS OUTDIR       # sampled names not tested yet, one per line
    mutation_sample.py estimate RESULTS OUTDIR TARGET
    mutation_sample.py merge KEPT RUN OUT              # the newest status of each mutant over both
    mutation_sample.py survivors RESULTS               # the survivors' names, one per line

``RESULTS`` is ``mutmut results --all true``'s output: lines ``    name: status``.  ``PATTERNS``
(comma-separated shell patterns of mutant names, e.g. ``*x_build_candidate_table__mutmut_*``)
narrows the stratum to the unchecked mutants they match, so a part of a scope can be sampled
on its own; the unchecked mutants outside it are then neither tested nor estimated, and
``estimate`` says how many they are.  ``draw`` keeps
an existing sample (a re-run continues it rather than drawing again), or grows it to a larger N.
``estimate`` exits 1 when the interval's upper end is under the target, 0 otherwise, and says
which of the two it is.
"""
from __future__ import annotations

import fnmatch
import math
import random
import sys
from pathlib import Path

KILLED = ("killed", "timeout", "segfault")
TESTED = KILLED + ("survived",)


def read_results(path: str | Path) -> dict[str, str]:
    """``{mutant name: status}`` from ``mutmut results --all true``'s output."""
    out = {}
    for line in Path(path).read_text().splitlines():
        name, sep, status = line.strip().rpartition(": ")
        if sep and name:
            out[name] = status
    return out


def draw(results: dict[str, str], n: int, seed: int,
         patterns: list[str] | None = None) -> tuple[list[str], list[str]]:
    """``(sample, unchecked)``: ``n`` names drawn uniformly, without replacement, from the unchecked
    ones (those matching one of ``patterns``, when given)."""
    unchecked = sorted(k for k, v in results.items() if v == "not checked"
                       and (patterns is None or any(fnmatch.fnmatchcase(k, p) for p in patterns)))
    return extend([], unchecked, n, seed), unchecked


def extend(sample: list[str], stratum: list[str], n: int, seed: int) -> list[str]:
    """``sample`` grown to ``n`` names of ``stratum``: the new ones drawn uniformly from those not in it
    (a uniform sample of a uniform sample's remainder, so the whole is uniform too)."""
    have = set(sample)
    rest = [k for k in stratum if k not in have]
    extra = random.Random(seed + len(sample)).sample(rest, min(n - len(sample), len(rest)))
    return sorted(have | set(extra))


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion ``k / n`` (``(0, 1)`` when ``n`` is 0)."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, centre - half), min(1.0, centre + half)


def estimate(results: dict[str, str], sample: list[str], unchecked: list[str]) -> dict:
    """Exact counts outside the sampled stratum, the sample's, and the weighted estimate of the kill share.

    The stratum is ``unchecked`` (the names not tested when the sample was drawn); ``sample``'s
    members not tested yet (an interrupted run) are left out of the sample's size.
    """
    stratum = set(unchecked)
    outside = [v for k, v in results.items() if k not in stratum]
    k_c = sum(v in KILLED for v in outside)
    t_c = sum(v in TESTED for v in outside)
    done = [results.get(k, "not checked") for k in sample]
    done = [v for v in done if v != "not checked"]
    k_s = sum(v in KILLED for v in done)
    t_s = sum(v in TESTED for v in done)
    # Each sampled mutant stands for len(stratum) / len(done) of the stratum.
    f = len(stratum) / len(done) if done else 0.0
    tested = t_c + f * t_s
    # A sample holding the whole stratum is a census: no sampling error is left.
    census = bool(stratum) and len(done) == len(stratum) and t_s > 0
    lo, hi = (k_s / t_s, k_s / t_s) if census else wilson(k_s, t_s)
    rate = (k_c + f * k_s) / tested if tested else float("nan")
    low = (k_c + f * t_s * lo) / tested if tested else float("nan")
    high = (k_c + f * t_s * hi) / tested if tested else float("nan")
    # Mutants neither tested nor in the stratum (a stratum narrowed by patterns) are left out.
    left_out = sum(v == "not checked" for k, v in results.items() if k not in stratum)
    return dict(killed_exact=k_c, tested_exact=t_c, stratum=len(stratum), sampled=len(done), left_out=left_out,
                killed_sampled=k_s, tested_sampled=t_s, rate=rate, low=low, high=high, census=census)


def merge(kept: dict[str, str], run: dict[str, str]) -> dict[str, str]:
    """Over ``run``'s mutants: ``run``'s status where it tested one, else ``kept``'s (mutmut forgets
    every result when a test file changes; the tests only grow, so a kill stays a kill and a kept
    survivor is pessimistic)."""
    return {k: kept.get(k, v) if v == "not checked" else v for k, v in run.items()}


def _names(path: Path) -> list[str]:
    return [s for s in path.read_text().split() if s] if path.exists() else []


USAGE = {"draw": (4, 5), "pending": (2,), "estimate": (3,), "merge": (3,), "survivors": (1,)}


def main(argv: list[str]) -> int:
    cmd, args = (argv[0], argv[1:]) if argv else ("", [])
    if len(args) not in USAGE.get(cmd, ()):
        counts = {c: " or ".join(map(str, n)) for c, n in USAGE.items()}
        print(f"mutation_sample.py: expected one of {', '.join(f'{c} ({n} arguments)' for c, n in counts.items())},"
              f" got {' '.join(argv) or 'nothing'}", file=sys.stderr)
        return 2
    if cmd == "draw":
        results, n, seed, out = read_results(args[0]), int(args[1]), int(args[2]), Path(args[3])
        if (out / "sample.txt").exists():
            sample, stratum = _names(out / "sample.txt"), _names(out / "unchecked.txt")
            if n > len(sample):  # a larger sample: the rest drawn uniformly from the stratum's remainder
                more = extend(sample, stratum, n, seed)
                (out / "sample.txt").write_text("".join(f"{k}\n" for k in more))
                print(f"   extended the sample in {out / 'sample.txt'} from {len(sample)} to {len(more)}")
            else:
                print(f"   continuing the sample in {out / 'sample.txt'}")
            return 0
        patterns = [p for p in args[4].split(",") if p] if len(args) == 5 and args[4] else None
        sample, unchecked = draw(results, n, seed, patterns)
        (out / "unchecked.txt").write_text("".join(f"{k}\n" for k in unchecked))
        (out / "sample.txt").write_text("".join(f"{k}\n" for k in sample))
        among = f" matching {','.join(patterns)}" if patterns else ""
        print(f"   drew {len(sample)} of the {len(unchecked)} mutants{among} not tested yet (seed {seed})")
        return 0
    if cmd == "pending":
        results, out = read_results(args[0]), Path(args[1])
        print("\n".join(k for k in _names(out / "sample.txt") if results.get(k, "not checked") == "not checked"))
        return 0
    if cmd == "estimate":
        results, out, target = read_results(args[0]), Path(args[1]), float(args[2])
        e = estimate(results, _names(out / "sample.txt"), _names(out / "unchecked.txt"))
        print(f"   tested before the sample: killed {e['killed_exact']} of {e['tested_exact']}; "
              f"sample: killed {e['killed_sampled']} of {e['tested_sampled']} tested "
              f"({e['sampled']} run of the {e['stratum']} not tested before)")
        verdict = ("meets" if e["low"] >= target / 100 else
                   "MISSES" if e["high"] < target / 100 else "undecided (the interval holds the target)")
        where = ("the whole scope" if not e["left_out"] else
                 f"the tested mutants and the sampled stratum ({e['left_out']} untested outside it left out)")
        spread = ("every mutant of the stratum run: exact" if e["census"] else
                  f"95 % interval {100 * e['low']:.1f}-{100 * e['high']:.1f} %")
        print(f"   estimated over {where}: {100 * e['rate']:.1f} % killed ({spread}), target {target:g} %: {verdict}")
        return 1 if verdict == "MISSES" else 0
    if cmd == "merge":
        m = merge(read_results(args[0]), read_results(args[1]))
        Path(args[2]).write_text("".join(f"    {k}: {v}\n" for k, v in sorted(m.items())))
        return 0
    if cmd == "survivors":
        print("\n".join(k for k, v in read_results(args[0]).items() if v == "survived"))
        return 0
    return 2  # not reached: USAGE names every command


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
