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
