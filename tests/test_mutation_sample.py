"""scripts/mutation_sample.py: the sampled strata of a mutation run and their estimate."""
import importlib.util
import math
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "mutation_sample.py"


@pytest.fixture(scope="module")
def ms():
    spec = importlib.util.spec_from_file_location("mutation_sample", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _results_file(tmp_path, statuses):
    p = tmp_path / "results.txt"
    p.write_text("".join(f"    pkg.x_f__mutmut_{k}: {v}\n" for k, v in statuses.items()))
    return p


def test_draw_is_uniform_without_replacement_seeded_and_from_the_unchecked_only(ms):
    results = {f"m{i}": ("not checked" if i % 3 else ("killed", "survived", "no tests")[i % 2]) for i in range(300)}
    sample, unchecked = ms.draw(results, 50, seed=4)
    assert unchecked == sorted(k for k, v in results.items() if v == "not checked")
    assert len(sample) == len(set(sample)) == 50 and set(sample) <= set(unchecked)
    assert ms.draw(results, 50, seed=4)[0] == sample and ms.draw(results, 50, seed=5)[0] != sample
    assert ms.draw(results, 10_000, seed=4)[0] == unchecked  # more than there are: all of them
    # Uniform: over many seeds every unchecked name is drawn about n / |U| of the time.
    counts = dict.fromkeys(unchecked, 0)
    for seed in range(400):
        for k in ms.draw(results, 50, seed)[0]:
            counts[k] += 1
    expected = 400 * 50 / len(unchecked)
    assert max(abs(c - expected) for c in counts.values()) < 5 * math.sqrt(expected)


def test_wilson_interval_matches_its_closed_form(ms):
    lo, hi = ms.wilson(45, 50)
    # The Wilson interval of 45 / 50 at z = 1.96 (from the formula: 0.7864, 0.9565).
    assert lo == pytest.approx(0.78640, abs=1e-4) and hi == pytest.approx(0.95652, abs=1e-4)
    assert ms.wilson(0, 0) == (0.0, 1.0)
    assert ms.wilson(10, 10)[1] == 1.0 and ms.wilson(0, 10)[0] == 0.0


def test_estimate_weights_the_sample_by_its_stratum(ms):
    # Tested before: 80 killed, 20 survived.  Stratum: 1000 unchecked, of which 40 sampled:
    # 30 killed, 6 survived, 2 without tests, 2 not reached yet.
    results = {f"a{i}": "killed" for i in range(80)} | {f"b{i}": "survived" for i in range(20)}
    results |= {f"n{i}": "no tests" for i in range(5)}
    unchecked = [f"u{i}" for i in range(1000)]
    sample = unchecked[:40]
    status = ["killed"] * 29 + ["timeout"] + ["survived"] * 6 + ["no tests"] * 2 + ["not checked"] * 2
    results |= dict(zip(sample, status)) | {k: "not checked" for k in unchecked[40:]}
    e = ms.estimate(results, sample, unchecked)
    assert (e["killed_exact"], e["tested_exact"]) == (80, 100)
    assert (e["sampled"], e["killed_sampled"], e["tested_sampled"]) == (38, 30, 36)
    f = 1000 / 38
    assert e["rate"] == pytest.approx((80 + f * 30) / (100 + f * 36), rel=1e-12)
    lo, hi = ms.wilson(30, 36)
    assert e["low"] == pytest.approx((80 + f * 36 * lo) / (100 + f * 36), rel=1e-12)
    assert e["high"] == pytest.approx((80 + f * 36 * hi) / (100 + f * 36), rel=1e-12)
    assert e["low"] < e["rate"] < e["high"]


def test_command_line_draws_once_resumes_and_decides_against_the_target(ms, tmp_path, capsys):
    statuses = {i: ("killed" if i < 10 else "not checked") for i in range(110)}
    res = _results_file(tmp_path, statuses)
    assert ms.main(["draw", str(res), "20", "0", str(tmp_path)]) == 0
    sample = (tmp_path / "sample.txt").read_text().split()
    assert len(sample) == 20 and len((tmp_path / "unchecked.txt").read_text().split()) == 100
    ms.main(["draw", str(res), "10", "1", str(tmp_path)])  # an existing sample is continued
    assert (tmp_path / "sample.txt").read_text().split() == sample
    # Half the sample tested (all killed): pending is the other half.
    tested = {int(k.rsplit("_", 1)[1]) for k in sample[:10]}
    statuses |= {i: "killed" for i in tested}
    res = _results_file(tmp_path, statuses)
    capsys.readouterr()
    ms.main(["pending", str(res), str(tmp_path)])
    assert capsys.readouterr().out.split() == sample[10:]
    assert ms.main(["estimate", str(res), str(tmp_path), "90"]) == 0
    assert "100.0 % killed" in capsys.readouterr().out
    # 9 of the 10 tested so far killed: an estimate over 90 % whose interval reaches below it.
    statuses[int(sample[0].rsplit("_", 1)[1])] = "survived"
    res = _results_file(tmp_path, statuses)
    assert ms.main(["estimate", str(res), str(tmp_path), "90"]) == 0
    out = capsys.readouterr().out
    assert "undecided" in out and "MISSES" not in out and ": meets" not in out
    # Every sampled mutant survived: the whole scope's estimate is far under 90 %.
    statuses |= {int(k.rsplit("_", 1)[1]): "survived" for k in sample}
    res = _results_file(tmp_path, statuses)
    assert ms.main(["estimate", str(res), str(tmp_path), "90"]) == 1
    assert "MISSES" in capsys.readouterr().out
    assert ms.main(["nonsense"]) == 2


def test_merge_keeps_the_newest_status_over_the_current_mutants(ms, tmp_path, capsys):
    kept = {"a": "killed", "b": "survived", "c": "survived", "gone": "killed"}
    run = {"a": "not checked", "b": "killed", "c": "not checked", "d": "not checked", "e": "survived"}
    assert ms.merge(kept, run) == {"a": "killed", "b": "killed", "c": "survived", "d": "not checked",
                                   "e": "survived"}
    k, r = tmp_path / "k.txt", tmp_path / "r.txt"
    k.write_text("".join(f"    {n}: {v}\n" for n, v in kept.items()))
    r.write_text("".join(f"    {n}: {v}\n" for n, v in run.items()))
    assert ms.main(["merge", str(k), str(r), str(k)]) == 0  # in place, as mutation.sh does
    assert ms.read_results(k) == ms.merge(kept, run)
    ms.main(["survivors", str(k)])
    assert capsys.readouterr().out.split() == ["c", "e"]


def test_a_sample_grows_uniformly_from_the_rest_of_its_stratum(ms, tmp_path):
    stratum = [f"u{i:03d}" for i in range(60)]
    first = ms.extend([], stratum, 20, 0)
    grown = ms.extend(first, stratum, 35, 0)
    assert set(first) <= set(grown) <= set(stratum) and len(grown) == 35
    assert ms.extend(first, stratum, 500, 0) == sorted(stratum)
    counts = dict.fromkeys(stratum, 0)
    for seed in range(300):  # every name is as likely to be in the grown sample: 35 / 60
        for k in ms.extend(ms.extend([], stratum, 20, seed), stratum, 35, seed):
            counts[k] += 1
    assert max(abs(c - 300 * 35 / 60) for c in counts.values()) < 5 * math.sqrt(300 * 35 / 60 * 25 / 60)
    # Through the command line: the unchecked list stays the stratum drawn from.
    res = _results_file(tmp_path, {i: "not checked" for i in range(60)})
    ms.main(["draw", str(res), "20", "0", str(tmp_path)])
    before = (tmp_path / "sample.txt").read_text().split()
    ms.main(["draw", str(res), "35", "0", str(tmp_path)])
    after = (tmp_path / "sample.txt").read_text().split()
    assert set(before) < set(after) and len(after) == 35
    assert len((tmp_path / "unchecked.txt").read_text().split()) == 60


def test_patterns_narrow_the_stratum_and_the_estimate_names_what_it_leaves_out(ms, tmp_path, capsys):
    # 40 unchecked mutants of f, 60 of g, 10 killed of g: a sample of f's alone.
    lines = [f"    pkg.x_f__mutmut_{i}: not checked\n" for i in range(40)]
    lines += [f"    pkg.x_g__mutmut_{i}: {'killed' if i < 10 else 'not checked'}\n" for i in range(70)]
    res = tmp_path / "results.txt"
    res.write_text("".join(lines))
    results = ms.read_results(res)
    sample, stratum = ms.draw(results, 8, 3, ["*x_f__mutmut_*"])
    assert stratum == sorted(f"pkg.x_f__mutmut_{i}" for i in range(40)) and set(sample) <= set(stratum)
    assert ms.main(["draw", str(res), "8", "3", str(tmp_path), "*x_f__mutmut_*,*x_h_*"]) == 0
    assert (tmp_path / "sample.txt").read_text().split() == sample
    assert "matching *x_f__mutmut_*,*x_h_*" in capsys.readouterr().out
    # The sample tested: 6 killed, 2 survived.  Its 40 stand for 30 killed; with g's 10 exact: 40 of 50.
    for i, name in enumerate(sample):
        results[name] = "killed" if i < 6 else "survived"
    e = ms.estimate(results, sample, stratum)
    assert e["left_out"] == 60 and e["stratum"] == 40 and e["killed_exact"] == 10
    assert e["rate"] == pytest.approx(40 / 50)
    res.write_text("".join(f"    {k}: {v}\n" for k, v in results.items()))
    assert ms.main(["estimate", str(res), str(tmp_path), "80"]) == 0
    out = capsys.readouterr().out
    assert "80.0 % killed" in out and "(60 untested outside it left out)" in out
    # Without patterns, the same call draws from every unchecked mutant.
    assert len(ms.draw(results | {n: "not checked" for n in sample}, 1000, 0)[1]) == 100
    assert ms.main(["draw", str(res), "8"]) == 2


def test_a_sample_of_the_whole_stratum_is_exact(ms, tmp_path, capsys):
    """Every mutant of the stratum run: the figure is a count, so its interval is the point; one
    mutant short, the Wilson interval returns."""
    results = {f"a{i}": "killed" for i in range(50)}
    unchecked = [f"u{i}" for i in range(20)]
    results |= {k: ("survived" if i < 2 else "killed") for i, k in enumerate(unchecked)}
    e = ms.estimate(results, unchecked, unchecked)
    assert e["census"] and e["rate"] == e["low"] == e["high"] == pytest.approx(68 / 70)
    part = ms.estimate(results | {"u19": "not checked"}, unchecked, unchecked)
    assert not part["census"] and part["low"] < part["rate"] < part["high"]
    res = tmp_path / "results.txt"
    res.write_text("".join(f"    {k}: {v}\n" for k, v in results.items()))
    (tmp_path / "sample.txt").write_text("\n".join(unchecked))
    (tmp_path / "unchecked.txt").write_text("\n".join(unchecked))
    assert ms.main(["estimate", str(res), str(tmp_path), "97"]) == 0
    out = capsys.readouterr().out
    assert "97.1 % killed (every mutant of the stratum run: exact), target 97 %: meets" in out
