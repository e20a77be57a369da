"""``docs/evaluation.md`` is generated from ``docs/data/*.json`` (``scripts/write_evaluation.py``)."""

import json
import shutil
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import write_evaluation  # noqa: E402


def test_the_committed_page_is_what_the_committed_json_gives():
    assert (ROOT / "docs" / "evaluation.md").read_text() == write_evaluation.render_page(ROOT / "docs" / "data"), \
        "docs/evaluation.md is stale: run scripts/write_evaluation.py"


def _row(v):
    return {"psnr": [v, v + 0.2, v - 0.2], "flip": [0.1, 0.1, 0.1]}


def _scene_doc():
    a = {k: _row(v) for k, v in (("floor", 33.0), ("ours", 27.25), ("ours_true_relief", 28.0), ("true_grid", 29.0),
                                 ("bump", 24.0), ("oracle", 26.0), ("principled", 23.5))}
    b = {k: _row(v) for k, v in (("floor", 32.0), ("ours", 25.5), ("bump", 24.5), ("principled", 26.0))}
    return {"code_version": "f" * 40, "variant": "llvm_ad_rgb",
            "setup": {"width": 64, "spp": 8, "seeds": 3, "ref_spp": 64},
            "materials": {"pebbles": {"set": "tune", "times": {}, "tables": {"a": {"plane": a}, "b": {"plane": b},
                                                                             "guide": {"plane": dict(b)}}}}}


def test_the_page_shows_the_json_numbers_and_follows_them(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(ROOT / "docs" / "data", data)
    doc = _scene_doc()
    (data / "scene.json").write_text(json.dumps(doc))
    page = write_evaluation.render_page(data)
    # Means ± spread over the seeds, as the JSON holds them; the verdicts follow the targets.
    assert "| pebbles | tune | plane | 33.00 ± 0.16 / 0.100 | 27.25 ± 0.16 / 0.100 |" in page
    assert "eval_scene.py --width 64 --spp 8 --json" in page
    assert "bump+3dB met, principled+3dB met, flip MISSED, oracle-3dB met" in page
    assert "above bump met, above principled MISSED" in page
    assert "every target met on 0 of 1 (material, scene) rows" in page
    doc["materials"]["pebbles"]["tables"]["a"]["plane"]["ours"] = _row(31.5)
    doc["materials"]["pebbles"]["tables"]["a"]["plane"]["ours"]["flip"] = [0.01] * 3
    (data / "scene.json").write_text(json.dumps(doc))
    page2 = write_evaluation.render_page(data)
    assert "31.50 ± 0.16 / 0.010" in page2 and "27.25 ± 0.16" not in page2
    assert "every target met on 1 of 1 (material, scene) rows" in page2
    photos = json.loads((data / "photos.json").read_text())
    rock = photos["objects"]["rock"]["summary"]["ours"]["psnr"]
    assert f"**{rock:.2f}**" in page
    grid = json.loads((data / "grid.json").read_text())
    m, r = next(iter(grid["materials"].items()))
    sc, row = next(iter(r["tables"].items()))
    v = row["floor"]["psnr"]
    assert f"| {m} | {r['set']} | {sc} | {sum(v) / len(v):.2f} ±" in page and "eval_grid.py --grids" in page


def test_a_missing_source_is_named_and_bad_input_refused(tmp_path, capsys):
    (tmp_path / "data").mkdir()
    page = write_evaluation.render_page(tmp_path / "data")
    assert "no `data/scene.json`" in page and "no `data/photos.json`" in page
    (tmp_path / "data" / "scene.json").write_text("{}")
    assert write_evaluation.main(["--data", str(tmp_path / "data"), "--out", str(tmp_path / "e.md")]) == 2
    assert "unreadable results" in capsys.readouterr().err
    assert not (tmp_path / "e.md").exists()
    assert write_evaluation.main(["--data", str(tmp_path / "nope")]) == 2


def test_the_speed_sections_show_the_benchmarks_figures_and_their_verdicts(tmp_path):
    data = tmp_path / "data"
    data.mkdir()
    btf = {"material": "pebbles", "size": 256, "cpus": 2, "load_average_before": 0.4, "load_average_after": 1.9,
           "image": {"block_copy_wall": 0.039, "block_copy_cpu": 0.043, "reference_prep_wall": 0.017,
                     "template_wall": 0.061, "n": 30},
           "templates": {"4/2": {"noise": 0.11, "seconds": 0.058}, "8/4": {"noise": 0.1, "seconds": 0.091}},
           "grid": {"settings": 3600, "total_s": 330.0, "estimate_s": 1.0, "cpu_per_image": 0.181, "full": True,
                    "workers": 2, "refs": 3, "target_min": 4}}
    plugin = {"rounds": 5, "settings": 6561, "size": 64, "variant": "llvm_ad_rgb", "load_average": [0.3, 0.8],
              "modes": {"diffuse + bitmap": {"cold_s": 1.0, "warm_s": 0.2, "compiling_processes": 0},
                        "btf eq8 + bilinear": {"cold_s": 2.5, "warm_s": 0.39, "target": 2.0, "compiling_processes": 1},
                        "btf stochastic": {"cold_s": 1.2, "warm_s": 0.3, "target": 1.3, "compiling_processes": 0}}}
    (data / "bench_btf.json").write_text(json.dumps(btf))
    (data / "bench_plugin.json").write_text(json.dumps(plugin))
    page = write_evaluation.render_page(data)
    assert "median 0.039 s wall, 0.043 s CPU over 30 settings (target <= 0.1 s: met)" in page
    assert "4/2: 0.110 (1.10×), 58 ms (0.64×)" in page
    assert "5.5 min, the full grid measured (target <= 4 min: MISSED)" in page
    assert "| btf eq8 + bilinear | 2.500 | 2.50 | 0.390 | 1.95 | 1 of 4 | <= 2: cold MISSED, warm met |" in page
    assert "| btf stochastic | 1.200 | 1.20 | 0.300 | 1.50 | 0 of 4 | <= 1.3: cold met, warm MISSED |" in page
    btf["grid"].update(full=False, settings=60, estimate_s=210.0)
    (data / "bench_btf.json").write_text(json.dumps(btf))
    page = write_evaluation.render_page(data)
    assert "3.5 min, extrapolated from 60 settings (not a full run) (target <= 4 min: met)" in page
