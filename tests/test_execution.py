"""The execution layer: local pool and a real Dask LocalCluster give the single-process bytes."""

import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import ROOT, run_cli
from mitsuba_btf.directions import curet_conditions, regular_grid
from mitsuba_btf.errors import InputError
from mitsuba_btf.execution import Executor

distributed = pytest.importorskip("distributed")

SMALL = dict(refs=2, seed=7, progress=False, block=dict(sizes=(9, 5), hole_size=3), template_spp=4)


@pytest.fixture(scope="module")
def cluster():
    """A real two-process LocalCluster (one thread each, as on a node with one task per core)."""
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module")
def capture_set(tmp_path_factory):
    from mitsuba_btf.render.capture import capture
    c = curet_conditions()
    keep = np.sort(np.random.default_rng(3).choice(len(c), 24, replace=False))
    out = tmp_path_factory.mktemp("cap") / "plaster"
    capture("plaster", out, c[keep], size=32, seed=1, spp=4, progress=False)
    return out


def _images(folder) -> dict:
    return {p.name: p.read_bytes() for p in sorted(Path(folder).glob("*.exr"))}


def _synthesize(cap, out, **kw):
    from mitsuba_btf.render.capture import load_truth
    from mitsuba_btf.synthesis import synthesize_btf
    t = load_truth(cap)
    return synthesize_btf(cap, t["height"], out, albedo=t["albedo"], settings=regular_grid(2, 4)[::2],
                          **{**SMALL, **kw})


@pytest.fixture(scope="module")
def reference(capture_set, tmp_path_factory):
    """The single-process BTF every other run must equal byte for byte."""
    out = tmp_path_factory.mktemp("ref") / "one.btf"
    _synthesize(capture_set, out)
    return _images(out / "images")


# ----------------------------------------------------------------------------- the executor itself
class _Pid:
    """A factory whose tasks report the process and how many times this factory was built there."""

    def __init__(self):
        self.key = "MBTF_TEST_BUILT_" + os.urandom(6).hex()

    def __call__(self):
        n = int(os.environ.get(self.key, "0")) + 1
        os.environ[self.key] = str(n)
        return lambda t: (os.getpid(), n, t * t)


def test_map_runs_every_task_once_with_one_factory_per_process(cluster):
    for ex in (Executor(), Executor(workers=2), Executor(scheduler=cluster.scheduler_address)):
        with ex:
            out = list(ex.map(_Pid(), range(20), chunk=3))
            where, here = ex.describe(), not ex.remote and ex.workers == 1
        assert sorted(t for t, _ in out) == list(range(20))
        assert all(r[2] == t * t for t, r in out)
        assert {r[1] for _, r in out} == {1}, where  # built once in each process, reused after
        pids = {r[0] for _, r in out}
        assert (pids == {os.getpid()}) if here else (os.getpid() not in pids and len(pids) <= 2), where


def test_first_task_is_submitted_first():
    with Executor() as ex:
        assert [t for t, _ in ex.map(_Pid(), [3, 1, 2], first=2)] == [2, 3, 1]


def _boom(t):
    raise InputError("x.zip:m", "unreadable image", param="p")


class _Boom:
    def __call__(self):
        return _boom


def test_a_task_error_reaches_the_caller_with_its_parts(cluster):
    for ex in (Executor(workers=2), Executor(scheduler=cluster.scheduler_address)):
        with ex, pytest.raises(InputError) as e:
            list(ex.map(_Boom(), range(4)))
        assert (e.value.path, e.value.problem, e.value.param) == ("x.zip:m", "unreadable image", "p")
    e = pickle.loads(pickle.dumps(InputError(None, "bad", param="workers")))
    assert str(e) == "workers: bad" and e.param == "workers"


class _BadFactory:
    def __call__(self):
        raise InputError(None, "cannot build", param="interpolation")


def _die(t):
    if t == 3:
        os._exit(7)  # a worker killed mid-task (out of memory, kill -9)
    return t


class _Dies:
    def __call__(self):
        return _die


@pytest.mark.timeout(120)
def test_the_pool_fails_instead_of_hanging(cluster):
    """A factory that raises, or a local worker that dies, fails the job (they used to hang)."""
    for ex in (Executor(workers=2), Executor(scheduler=cluster.scheduler_address)):
        with ex, pytest.raises(InputError, match="interpolation: cannot build"):
            list(ex.map(_BadFactory(), range(6)))
    with Executor(workers=2) as ex, pytest.raises(RuntimeError, match="worker process died"):
        list(ex.map(_Dies(), range(8)))


class _Reads:
    """A factory whose tasks return a file's text as read when the factory was built."""

    def __init__(self, path):
        self.path = str(path)

    def __call__(self):
        text = Path(self.path).read_text()
        return lambda t: text


class _Overlap:
    """Tasks that record how many of them run at once in their process."""

    def __call__(self):
        import threading
        state = {"now": 0, "most": 0}
        lock = threading.Lock()

        def run(t):
            with lock:
                state["now"] += 1
                state["most"] = max(state["most"], state["now"])
            time.sleep(0.05)
            with lock:
                state["now"] -= 1
            return state["most"]
        return run


def test_maps_on_one_cluster_never_share_a_build(cluster, tmp_path):
    f = tmp_path / "f.txt"
    with Executor(scheduler=cluster.scheduler_address) as ex:
        for text in ("OLD", "NEW", "NEWER"):  # the same path and factory bytes each time
            f.write_text(text)
            assert {r for _, r in ex.map(_Reads(f), range(4))} == {text}
        job = _Pid()
        g1, g2 = ex.map(job, range(10), chunk=1), ex.map(job, range(10, 20), chunk=1)
        first = [next(g1), next(g2)]
        rest1 = list(g1)  # finishing (and cancelling what is left of) the first does not touch the second
        rest2 = list(g2)
        assert sorted(t for t, _ in first + rest1 + rest2) == list(range(20))
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=None) as c:
        with Executor(scheduler=c.scheduler_address) as ex:
            assert max(r for _, r in ex.map(_Overlap(), range(8), chunk=1)) == 1  # one task of a job at a time


def test_a_sample_set_sent_to_a_cluster_carries_its_mask(tmp_path):
    from mitsuba_btf.io.samples import load_sample_set, write_sample_set
    imgs = [np.full((8, 8), 0.1 * (k + 1), np.float32) for k in range(3)]
    m = np.zeros((8, 8), bool)
    m[2:6, 2:6] = True
    write_sample_set(tmp_path / "s", imgs, np.array([[0, 0, 30, 0], [0, 0, 30, 90], [0, 0, 30, 180]], float),
                     mask=m)
    s = load_sample_set(tmp_path / "s")
    s.images()
    want = s.mask()
    moved = pickle.loads(pickle.dumps(s))
    for p in (tmp_path / "s").iterdir():
        p.unlink()  # a worker that cannot see the folder
    assert np.array_equal(moved.mask(), want) and want.sum() == 16
    assert np.array_equal(moved.image(2), imgs[2])


def test_a_remedy_keeps_other_braces():
    e = InputError("a.json", 'cannot parse {"a": 1}; pass {resume}', fixes={"resume": True})
    assert str(e) == 'a.json: cannot parse {"a": 1}; pass resume=True'
    assert e.message(lambda n, v: "--" + n) == 'a.json: cannot parse {"a": 1}; pass --resume'


def test_bad_arguments_and_an_unreachable_scheduler_are_refused(monkeypatch):
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(InputError, match="workers"):
            Executor(workers=bad)
    with pytest.raises(InputError, match="workers"):
        Executor(workers=2, scheduler="tcp://127.0.0.1:9")
    monkeypatch.setenv("MITSUBA_BTF_CONNECT_TIMEOUT", "1.5")
    t = time.perf_counter()
    with pytest.raises(InputError) as e:
        Executor(scheduler="tcp://127.0.0.1:9")  # the discard port: nothing listens
    assert e.value.param == "scheduler" and "cannot reach the Dask scheduler tcp://127.0.0.1:9" in str(e.value)
    assert time.perf_counter() - t < 30
    monkeypatch.setenv("MITSUBA_BTF_CONNECT_TIMEOUT", "soon")
    with pytest.raises(InputError, match="MITSUBA_BTF_CONNECT_TIMEOUT"):
        Executor(scheduler="tcp://127.0.0.1:9")


# ----------------------------------------------------------------------------- the stages on it
def test_synthesis_on_the_pool_and_the_cluster_is_bit_identical(capture_set, reference, cluster, tmp_path):
    _synthesize(capture_set, tmp_path / "pool.btf", workers=2)
    assert _images(tmp_path / "pool.btf" / "images") == reference
    _synthesize(capture_set, tmp_path / "dask.btf", scheduler=cluster.scheduler_address)
    assert _images(tmp_path / "dask.btf" / "images") == reference


def test_captures_and_ubo_export_on_the_cluster_are_bit_identical(capture_set, cluster, tmp_path):
    from mitsuba_btf.io.btf import BTF
    from mitsuba_btf.io.ubo import export_ubo_zip
    from mitsuba_btf.render.capture import capture, capture_btf
    c = curet_conditions()[::40]
    addr = cluster.scheduler_address
    capture("plaster", tmp_path / "a", c, size=16, seed=2, spp=2, progress=False, preview=True)
    capture("plaster", tmp_path / "b", c, size=16, seed=2, spp=2, progress=False, preview=True, scheduler=addr)
    assert _images(tmp_path / "a") == _images(tmp_path / "b") and len(_images(tmp_path / "a")) == len(c)
    for name in ("samples.json", "contact_sheet.png", *(f"previews/{p.name}" for p in (tmp_path / "a/previews").iterdir())):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    g = regular_grid(1, 3)
    capture_btf("plaster", tmp_path / "a.btf", g, size=16, seed=2, spp=2)
    capture_btf("plaster", tmp_path / "b.btf", g, size=16, seed=2, spp=2, scheduler=addr)
    assert _images(tmp_path / "a.btf/images") == _images(tmp_path / "b.btf/images")
    export_ubo_zip(BTF.open(tmp_path / "a.btf"), tmp_path / "a.zip")
    export_ubo_zip(BTF.open(tmp_path / "a.btf"), tmp_path / "b.zip", workers=2)
    import zipfile
    with zipfile.ZipFile(tmp_path / "a.zip") as a, zipfile.ZipFile(tmp_path / "b.zip") as b:
        assert a.namelist() == b.namelist() and len(a.namelist()) == 6561  # members in the UBO order
        assert all(a.read(n) == b.read(n) for n in a.namelist())


def test_ubo_import_on_the_pool_is_bit_identical_and_names_a_bad_member(tmp_path):
    import zipfile
    from mitsuba_btf.io.ubo import import_ubo_zip
    rng = np.random.default_rng(0)
    import imageio.v3 as iio
    with zipfile.ZipFile(tmp_path / "m.zip", "w") as zf:
        for k, (tl, pl) in enumerate([(0, 0), (15, 60), (30, 90), (45, 120), (60, 18), (75, 345)]):
            img = rng.integers(0, 255, (8, 8, 3), dtype=np.uint8)
            zf.writestr(f"tv000_pv000/{k:05d} tl{tl:03d} pl{pl:03d} tv000 pv000.jpg",
                        iio.imwrite("<bytes>", img, extension=".jpg"))
    import_ubo_zip(tmp_path / "m.zip", tmp_path / "one.btf")
    import_ubo_zip(tmp_path / "m.zip", tmp_path / "two.btf", workers=2)
    assert _images(tmp_path / "one.btf/images") == _images(tmp_path / "two.btf/images")
    with zipfile.ZipFile(tmp_path / "m.zip", "a") as zf:
        zf.writestr("tv000_pv000/00006 tl075 pl000 tv000 pv000.jpg", b"not a jpeg")
    with pytest.raises(InputError, match=r"m\.zip:tv000_pv000/00006 tl075.*unreadable image"):
        import_ubo_zip(tmp_path / "m.zip", tmp_path / "bad.btf", workers=2)
    assert not (tmp_path / "bad.btf").exists()


def test_a_worker_killed_mid_run_is_replaced_and_the_result_is_identical(capture_set, reference, tmp_path):
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as c, \
            distributed.Client(c) as client:
        pids = list(client.run(os.getpid).values())
        killed = []

        def kill_one(i):
            if not killed:  # after the first image: the other tasks are queued or running on both workers
                os.kill(pids[0], signal.SIGKILL)
                killed.append(i)

        _synthesize(capture_set, tmp_path / "k.btf", scheduler=c.scheduler_address, callback=kill_one)
        assert killed
        assert pids[0] not in client.run(os.getpid).values()  # that process is gone (its nanny started another)
    assert _images(tmp_path / "k.btf" / "images") == reference


_CLIENT = """
import sys
sys.path.insert(0, {tests!r})
import test_execution as t
t._synthesize(sys.argv[1], sys.argv[2], scheduler=sys.argv[3], resume=True)
"""


def test_a_lost_client_resumes_to_the_same_bytes(capture_set, reference, cluster, tmp_path):
    out = tmp_path / "lost.btf"
    code = _CLIENT.format(tests=str(ROOT / "tests"))
    p = subprocess.Popen([sys.executable, "-c", code, str(capture_set), str(out), cluster.scheduler_address],
                         cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.time() + 240
    while time.time() < deadline and p.poll() is None:
        log = out / "index.jsonl"
        if log.is_file() and 2 <= len(log.read_text().splitlines()):
            break
        time.sleep(0.02)
    assert p.poll() is None, "the client finished before it could be killed: " + p.stderr.read().decode()[-2000:]
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    from mitsuba_btf.io.btf import BTF
    assert 0 < len(BTF.open(out).check()["done"]) < len(reference)
    p = subprocess.run([sys.executable, "-c", code, str(capture_set), str(out), cluster.scheduler_address],
                       cwd=ROOT, capture_output=True, timeout=300)
    assert p.returncode == 0, p.stderr.decode()[-2000:]
    assert _images(out / "images") == reference


def test_cli_scheduler_unreachable_is_one_line_exit_2_and_nothing_written(capture_set, tmp_path):
    from mitsuba_btf.render.capture import load_truth  # noqa: F401  (the capture's truth is on disk)
    h = capture_set / "truth" / "height.exr"
    env = {"MITSUBA_BTF_CONNECT_TIMEOUT": "1"}
    for args in (("synthesize", capture_set, "--height", h, tmp_path / "o.btf", "--grid", "1x2"),
                 ("capture", "plaster", tmp_path / "cap", "--size", "16", "--conditions", "grid:1x2"),
                 ("synthesize", capture_set, "--height", h, tmp_path / "o.btf", "--workers", "2")):
        r = run_cli(*args, "--scheduler", "tcp://127.0.0.1:9", env=env)
        assert r.returncode == 2, r.stderr
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("mitsuba-btf: error: argument --"), r.stderr
        assert ("--workers" in lines[0]) == ("--workers" in args), lines[0]
        assert not (tmp_path / "o.btf").exists() and not (tmp_path / "cap").exists()
    r = run_cli(*args[:-2], env={**env, "MITSUBA_BTF_SCHEDULER": "tcp://127.0.0.1:9"})
    assert r.returncode == 2 and "cannot reach the Dask scheduler tcp://127.0.0.1:9" in r.stderr, r.stderr
    # An explicit worker count is a request for local processes, whatever the environment says.
    r = run_cli(*args, "--grid", "1x1", "--quiet", env={**env, "MITSUBA_BTF_SCHEDULER": "tcp://127.0.0.1:9"})
    assert r.returncode == 0 and (tmp_path / "o.btf" / "index.jsonl").is_file(), r.stderr


def test_a_ubo2014_import_refuses_the_flags_it_cannot_use(tmp_path):
    (tmp_path / "x.btf").write_bytes(b"\0" * 64)
    for flag, *value in (("--workers", "2"), ("--scheduler", "tcp://127.0.0.1:9"), ("--resume",)):
        r = run_cli("ubo", "import", tmp_path / "x.btf", tmp_path / "out.btf", flag, *value)
        assert r.returncode == 2 and r.stderr.strip().splitlines() == [
            f"mitsuba-btf: error: argument {flag}: applies to UBO2003/ATRIUM zips; a UBO2014 file is read in "
            "this process (btf-extractor)"], r.stderr
        assert not (tmp_path / "out.btf").exists()


def test_the_demo_pipeline_on_a_cluster_makes_the_one_process_samples_and_btf(cluster, tmp_path):
    from mitsuba_btf.pipeline import Pipeline, PipelineConfig
    small = dict(grid=(2, 4), capture_size=32, work_size=32, synth_size=48, scene_width=96, scene_spp=4, demo=True)
    def cluster_tasks_done():
        p = cluster.scheduler.task_prefixes.get("dask_run")
        return 0 if p is None else p.state_counts["memory"]
    Pipeline(tmp_path / "here", PipelineConfig(workers=1, **small), progress=False).run(until="btf")
    before = cluster_tasks_done()
    Pipeline(tmp_path / "dask", PipelineConfig(scheduler=cluster.scheduler_address, **small), progress=False).run(
        until="btf")
    assert cluster_tasks_done() - before >= 205 // 8  # the capture and the BTF went through the cluster
    for sub in ("samples", "material.btf/images"):
        here, there = _images(tmp_path / "here" / sub), _images(tmp_path / "dask" / sub)
        assert here == there and len(here) in (205, 64), sub
