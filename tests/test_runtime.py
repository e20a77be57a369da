import os
import subprocess
import sys

import pytest

from mitsuba_btf import runtime
from conftest import run_cli


@pytest.mark.parametrize("name,major", [
    ("libLLVM-15.so", 15), ("libLLVM-15.so.1", 15), ("libLLVM-14.0.6.so.1", 14),
    ("libLLVM.so.19.1", 19), ("libLLVM-19.so", 19), ("libLLVM-18.dylib", 18), ("libfoo.so", None)])
def test_llvm_version_from_name(name, major):
    assert runtime.llvm_major_from_path("/usr/lib/" + name) == major


def test_bad_llvm_refused_by_version(tmp_path, monkeypatch):
    fake = tmp_path / "libLLVM-15.so.1"
    fake.write_bytes(b"not a library")
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(fake))
    path, major, reason = runtime.find_libllvm()
    assert path is None and major == 15 and "aborts" in reason
    monkeypatch.delenv("MITSUBA_BTF_VARIANT", raising=False)
    monkeypatch.setattr(runtime, "cuda_usable", lambda: False)
    c = runtime.choose_variant()
    assert c.variant == "scalar_rgb" and c.warnings and "libllvm19" in c.warnings[0]
    assert "DRJIT_LIBLLVM_PATH" not in os.environ  # hidden from drjit


def test_missing_env_path(tmp_path, monkeypatch):
    monkeypatch.setenv("DRJIT_LIBLLVM_PATH", str(tmp_path / "nope.so"))
    assert runtime.find_libllvm()[0] is None


def test_candidates_sorted_newest_first():
    c = runtime.find_libllvm_candidates()
    assert [m for m, _ in c] == sorted((m for m, _ in c), reverse=True)


def test_info_falls_back_to_scalar_with_bad_llvm(tmp_path):
    bad = "/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1"
    if not os.path.exists(bad):
        bad = str(tmp_path / "libLLVM-15.so")
        open(bad, "wb").write(b"\x7fELF")
    env = {"DRJIT_LIBLLVM_PATH": bad}
    env.pop("MITSUBA_BTF_VARIANT", None)
    r = run_cli("info", env={**env, "MITSUBA_BTF_VARIANT": ""})
    assert r.returncode == 0, r.stderr
    assert "scalar_rgb" in r.stdout
    warn = [l for l in r.stderr.splitlines() if "scalar_rgb" in l]
    assert len(warn) == 1 and "libllvm19" in warn[0]


def test_info_reports_llvm_when_available():
    path, major, _ = runtime.find_libllvm()
    if path is None:
        pytest.skip("no usable libLLVM on this machine")
    r = run_cli("info", env={"MITSUBA_BTF_VARIANT": ""})
    assert r.returncode == 0 and "llvm_ad_rgb" in r.stdout and f"version {major}" in r.stdout


def test_variant_switch_reregisters_plugins():
    code = r"""
import mitsuba_btf, mitsuba as mi
from mitsuba_btf import runtime
seen = []
runtime.register_plugin_hook(lambda v: seen.append(v))
first = mi.variant()
mitsuba_btf.set_variant('scalar_rgb')
assert mi.variant() == 'scalar_rgb'
mitsuba_btf.set_variant(first)
assert seen == [first, 'scalar_rgb', first], seen
print('ok')
"""
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "ok" in r.stdout, r.stderr


def test_import_keeps_the_variant_the_user_set_and_registers_the_plugin_for_it():
    code = ("import mitsuba as mi; mi.set_variant('scalar_rgb'); import mitsuba_btf; "
            "assert mi.variant() == 'scalar_rgb', mi.variant(); "
            "from mitsuba_btf.plugin import btf_class; import mitsuba_btf.plugin as p; "
            "assert {k[2] for k in p._classes} == {'scalar_rgb'}, p._classes; print('kept')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "kept" in r.stdout, r.stderr[-2000:]


def test_a_spectral_variant_set_before_import_is_kept_with_one_warning_and_refused_by_set_variant():
    code = ("import mitsuba as mi; mi.set_variant('scalar_spectral'); import mitsuba_btf; "
            "assert mi.variant() == 'scalar_spectral', mi.variant(); import mitsuba_btf.plugin as p; "
            "assert not any('spectral' in k[2] for k in p._classes), p._classes\n"
            "try:\n    mitsuba_btf.set_variant('scalar_spectral')\nexcept ValueError as e:\n    print('refused', e)\n"
            "assert mi.variant() == 'scalar_spectral'; print('kept')")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0 and "kept" in r.stdout, r.stderr[-2000:]
    assert "refused" in r.stdout and "not supported" in r.stdout and "_rgb or _mono" in r.stdout
    warn = [ln for ln in r.stderr.splitlines() if "mitsuba_btf" in ln]
    assert len(warn) == 1 and "scalar_spectral" in warn[0] and "no btf plugin" in warn[0], r.stderr


SETUP = os.path.join(os.path.dirname(__file__), "..", "scripts", "setup.sh")


def _check_llvm(dirs: list[str]) -> int:
    env = dict(os.environ, LLVM_SEARCH_DIRS=" ".join(dirs))
    return subprocess.run(["bash", SETUP, "--check-llvm"], env=env,
                          capture_output=True).returncode


def test_setup_refuses_llvm_15_and_finds_19_beside_an_empty_folder(tmp_path):
    old, new, empty = tmp_path / "old", tmp_path / "new", tmp_path / "empty"
    for d in (old, new, empty):
        d.mkdir()
    (old / "libLLVM-15.so.1").touch()
    (new / "libLLVM.so.19.1").touch()
    assert _check_llvm([str(old)]) == 1
    # The empty and missing folders come first: under pipefail their failing `ls` must not
    # hide the match in the last one.
    assert _check_llvm([str(empty), str(tmp_path / "missing"), str(old), str(new)]) == 0


def test_setup_on_a_set_up_checkout_prints_only_its_done_line():
    """No pip/setuptools noise, no 'Broken pipe', no apt-get where a usable libLLVM is present."""
    if not os.access(os.path.join(os.path.dirname(SETUP), "..", ".venv", "bin", "python"), os.X_OK):
        pytest.skip("no .venv: setup has not run here")
    if _check_llvm_system() != 0:
        pytest.skip("no usable libLLVM here: setup would install one")
    r = subprocess.run(["bash", SETUP], capture_output=True, text=True, timeout=600)
    lines = [ln for ln in (r.stdout + r.stderr).splitlines() if ln.strip()]
    assert r.returncode == 0 and len(lines) == 1 and lines[0].startswith("setup: done ("), r.stdout + r.stderr


def _check_llvm_system() -> int:
    return subprocess.run(["bash", SETUP, "--check-llvm"], capture_output=True).returncode
