"""Where a job's tasks run: in this process, in a local process pool, or on a Dask cluster.

A *job* is a picklable task factory and a list of small, picklable tasks (a
setting's index, a zip member's bytes).  Each worker process calls the
factory once, keeps what it returns (a synthesizer with its template
renderer and caches, a capture renderer) and runs every task it gets with
it.  Results come back to the calling process in completion order; the
caller alone writes them (its BTF, sample folder or zip), so:

- the output's index and resume logic stay the single source of truth, and a
  cluster needs no shared file system for its outputs (nor for the inputs the
  factory carries);
- results cannot depend on the number of workers or on the order they finish
  in, as long as a task's result is a function of the task (every stage seeds
  its random choices from the setting's index);
- a killed caller leaves no half-written output behind: what it wrote is
  atomic, and ``resume`` finishes the job.

Where the tasks run (:class:`Executor`):

- ``scheduler``: the address of a Dask ``distributed`` scheduler (``tcp://host:8786``; any
  cluster: dask-jobqueue, dask-kubernetes, ``dask scheduler`` by hand).  Each
  Dask worker process selects this process's Mitsuba variant itself, sets
  drjit's thread count to its own thread count, builds the job's factory
  once, and runs one task of the job at a time (renderers and caches are not
  thread-safe; the threads serve drjit).  A worker that dies mid-task (even ``kill -9``) has its tasks
  rescheduled by Dask on the others.  Needs ``pip install 'mitsuba-btf[dask]'``.
  The command line's ``--scheduler`` defaults to ``MITSUBA_BTF_SCHEDULER``.
- else ``workers > 1``: that many local processes (``spawn``); they exit when
  this process disappears, and one that dies fails the job with an error
  (never a hang).
- else this process.

A few tasks per worker are in flight at a time (:data:`IN_FLIGHT_PER_WORKER`),
so finished results never pile up in the caller's memory ahead of its writes.
The factory travels to a cluster once, as a task of its own that the
scheduler keeps (so a worker lost with it can have it recomputed), not with
each task.
"""

from __future__ import annotations

import itertools
import os
import sys
import threading
import warnings
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from typing import Any

from .errors import InputError

#: Environment variable naming the default Dask scheduler address.
SCHEDULER_ENV = "MITSUBA_BTF_SCHEDULER"
#: Seconds to wait for the scheduler before refusing the run (environment override).
CONNECT_TIMEOUT_ENV = "MITSUBA_BTF_CONNECT_TIMEOUT"
DEFAULT_CONNECT_TIMEOUT_S = 10.0
#: The most tasks one cluster task carries when ``chunk`` is not given.
MAX_AUTO_CHUNK = 8
#: Tasks (cluster tasks) submitted ahead per worker: enough to keep it busy, few enough that
#: finished results do not pile up in the caller's memory ahead of its writes.
IN_FLIGHT_PER_WORKER = 4


def default_workers() -> int:
    """Local worker processes used when none are asked for: one per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))  # a container's or taskset's cores, not the host's
    except AttributeError:  # no affinity on this platform
        return max(1, os.cpu_count() or 1)


@contextmanager
def progress_bar(enabled: bool, total: int, desc: str, initial: int = 0, **tqdm_options) -> Iterator[Callable[[], None]]:
    """A tqdm bar of images (``unit="img"``) while the block runs, when ``enabled``; yields ``advance()``.

    The one progress display of the package's long loops: ``advance()`` counts
    one finished image (a no-op when disabled), and the bar is closed however
    the block ends.
    """
    if not enabled:
        yield lambda: None
        return
    from tqdm import tqdm
    bar = tqdm(total=total, initial=initial, desc=desc, unit="img", **tqdm_options)
    try:
        yield lambda: bar.update(1)
    finally:
        bar.close()


def default_scheduler() -> str | None:
    """The scheduler address of ``MITSUBA_BTF_SCHEDULER`` (None when unset or empty)."""
    return os.environ.get(SCHEDULER_ENV) or None


def _connect_timeout() -> float:
    raw = os.environ.get(CONNECT_TIMEOUT_ENV)
    if not raw:
        return DEFAULT_CONNECT_TIMEOUT_S
    try:
        t = float(raw)
    except ValueError:
        t = -1.0
    if not t > 0:
        raise InputError(None, f"{CONNECT_TIMEOUT_ENV} must be a number of seconds > 0, got {raw!r}")
    return t


class Executor:
    """Runs the tasks of jobs here, in a local process pool or on a Dask cluster.

    Parameters
    ----------
    workers : int
        Local worker processes; 1 (default) runs the tasks in this process.
        Leave it at 1 with ``scheduler``: the cluster's workers run the tasks.
    scheduler : str, optional
        A Dask scheduler address (``tcp://host:8786``).  Connected at
        construction, so an unreachable one is refused before anything is
        written.  The command line's default is ``MITSUBA_BTF_SCHEDULER``
        (:func:`default_scheduler`); the library reads no environment.

    Use as a context manager; :meth:`map` runs one job.
    """

    def __init__(self, workers: int = 1, scheduler: str | None = None):
        if not (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1):
            raise InputError(None, f"must be an integer >= 1, got {workers!r}", param="workers")
        if scheduler is not None and workers != 1:
            raise InputError(None, "applies to local processes; with a scheduler the cluster's workers run the "
                                   "tasks", param="workers")
        if scheduler is not None and not (isinstance(scheduler, str) and scheduler.strip()):
            raise InputError(None, f"must be a scheduler address such as tcp://host:8786, got {scheduler!r}",
                             param="scheduler")
        self.scheduler = scheduler
        self.workers = int(workers)
        self.client = None
        if scheduler is not None:
            self.client = _connect(scheduler)

    @property
    def remote(self) -> bool:
        """True when the tasks run on a cluster (which may not share this machine's files)."""
        return self.client is not None

    def __enter__(self) -> "Executor":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Disconnect from the scheduler (the cluster itself keeps running)."""
        if self.client is not None:
            self.client.close()
            self.client = None

    def describe(self) -> str:
        """Where the tasks run, in words (logs, benchmark output)."""
        if self.client is not None:
            n = self.client.nthreads()
            return f"Dask scheduler {self.scheduler} ({len(n)} workers, {sum(n.values())} threads)"
        return "this process" if self.workers == 1 else f"{self.workers} local processes"

    def map(self, factory: Callable[[], Callable[[Any], Any]], tasks: Iterable, chunk: int | None = None,
            first: int | None = None) -> Iterator[tuple[Any, Any]]:
        """Yield ``(task, factory()(task))`` for every task, in completion order.

        Parameters
        ----------
        factory : picklable callable
            Called once per worker process; returns the function a task is run with.
        tasks : iterable of picklable objects
        chunk : int, optional
            Tasks per cluster task.  Default: up to 8, keeping at least 8
            cluster tasks per worker; each costs about 4–5 ms of scheduling
            (``scripts/bench_distributed.py``), a twentieth of a 64² image.
        first : int, optional
            Submit this task first (a caller that needs one result early, e.g.
            to fix a preview exposure), as far as the executor orders anything.

        An exception raised by a task is raised here (the rest are cancelled).
        """
        tasks = list(tasks)
        if first is not None and first in tasks:
            tasks.remove(first)
            tasks.insert(0, first)
        if not tasks:
            return iter(())
        if self.client is not None:
            if chunk is None:
                n = max(1, len(self.client.nthreads()))  # workers (a worker runs one task of a job at a time)
                chunk = min(MAX_AUTO_CHUNK, len(tasks) // (8 * n))
            return _map_dask(self.client, factory, tasks, max(1, int(chunk)))
        workers = max(1, min(self.workers, len(tasks)))
        if workers == 1:
            return _map_here(factory, tasks)
        return _map_pool(factory, tasks, workers)


# ----------------------------------------------------------------------------- this process
def _map_here(factory, tasks):
    fn = factory()
    for t in tasks:
        yield t, fn(t)


# ----------------------------------------------------------------------------- local pool
_FACTORY: Callable | None = None
_LOCAL: Callable | None = None


def _watch_parent(ppid: int) -> None:
    import time
    while True:
        if os.getppid() != ppid:
            os._exit(1)  # orphaned (the caller was killed): stop at once
        time.sleep(0.5)


def _prepare_process(variant: str | None, threads: int) -> None:
    """Select ``variant`` (the caller's) in this worker process and size drjit's thread pool."""
    from . import runtime
    import mitsuba_btf  # noqa: F401  (selects a variant and registers the plugins)
    if variant and sys.modules["mitsuba"].variant() != variant:
        runtime.set_variant(variant)
    import drjit as dr
    dr.set_thread_count(max(1, int(threads)))


def _caller_variant() -> str | None:
    mi = sys.modules.get("mitsuba")
    return mi.variant() if mi is not None else None


def _pool_init(factory, ppid: int, threads: int, variant: str | None) -> None:
    global _FACTORY
    threading.Thread(target=_watch_parent, args=(ppid,), daemon=True).start()
    _prepare_process(variant, threads)
    _FACTORY = factory


def _pool_run(task):
    global _LOCAL
    if _LOCAL is None:  # built by the first task, so that its errors reach the caller as that task's
        _LOCAL = _FACTORY()
    return task, _LOCAL(task)


def _map_pool(factory, tasks, workers: int):
    import multiprocessing as mp
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
    from concurrent.futures.process import BrokenProcessPool
    threads = max(1, default_workers() // workers)
    pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"), initializer=_pool_init,
                               initargs=(factory, os.getpid(), threads, _caller_variant()))
    todo = iter(tasks)
    running: set = set()
    try:
        while True:
            # A bounded window: the caller writes the results one by one, so they are not let
            # pile up in its memory ahead of it.
            for t in todo:
                running.add(pool.submit(_pool_run, t))
                if len(running) >= IN_FLIGHT_PER_WORKER * workers:
                    break
            if not running:
                break
            done, running = wait(running, return_when=FIRST_COMPLETED)
            for f in done:
                try:
                    yield f.result()
                except BrokenProcessPool:
                    raise RuntimeError("a local worker process died while running a task (killed, or out of "
                                       "memory?); what was written is kept, resume to finish") from None
    finally:
        for f in running:
            f.cancel()
        procs = list((getattr(pool, "_processes", None) or {}).values())
        pool.shutdown(wait=False, cancel_futures=True)
        for p in procs:  # an early stop or an error: the workers' current tasks are not waited for
            if p.is_alive():
                p.terminate()
        for p in procs:
            p.join()


# ----------------------------------------------------------------------------- Dask
def _connect(address: str):
    try:
        from distributed import Client
    except ImportError:
        raise InputError(None, f"{address}: a Dask scheduler needs the distributed package "
                               "(pip install 'mitsuba-btf[dask]')", param="scheduler") from None
    timeout = _connect_timeout()
    try:
        return Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError, ValueError) as e:
        why = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise InputError(None, f"cannot reach the Dask scheduler {address} within {timeout:g} s ({why})",
                         param="scheduler") from None


#: Per worker process: built factories by token (a worker runs many tasks of one job), and the
#: lock that runs one task of a job at a time there (renderers and caches are not thread-safe).
_BUILT: dict = {}
_BUILT_LOCK = threading.Lock()


def _factory_holder(factory):
    """The cluster task holding a job's factory (its result is the factory itself)."""
    return factory


def _dask_run(factory, token: str, variant: str | None, chunk: list) -> list:
    fn, lock = _built(factory, token, variant)
    with lock:
        return [(t, fn(t)) for t in chunk]


def _built(factory, token: str, variant: str | None):
    with _BUILT_LOCK:  # a worker with several threads builds each job's factory once
        got = _BUILT.get(token)
        if got is None:
            from distributed import get_worker
            _prepare_process(variant, get_worker().state.nthreads)
            _BUILT.clear()  # the previous job's renderer and samples can go
            got = _BUILT[token] = (factory(), threading.Lock())
        return got


def _forget(token: str) -> None:
    """Drop a finished job's built factory from this worker's memory."""
    with _BUILT_LOCK:
        _BUILT.pop(token, None)


def _map_dask(client, factory, tasks, chunk: int):
    import uuid
    from distributed import as_completed
    token = uuid.uuid4().hex  # one per call: two maps of one factory never share a key or a build
    with warnings.catch_warnings():
        # "Sending large graph": the job's data (samples, height field) is sent once, on purpose.
        warnings.filterwarnings("ignore", message="Sending large graph")
        held = client.submit(_factory_holder, factory, pure=False, key=f"mitsuba-btf-factory-{token}")
    variant = _caller_variant()
    chunks = iter([tasks[k:k + chunk] for k in range(0, len(tasks), chunk)])
    window = IN_FLIGHT_PER_WORKER * max(1, len(client.nthreads()))
    live = [client.submit(_dask_run, held, token, variant, c, pure=False) for c in itertools.islice(chunks, window)]
    done = as_completed(live, with_results=True, loop=client.loop)
    try:
        for fut, results in done:
            if fut.cancelled() or isinstance(results, BaseException):
                raise RuntimeError("a task was cancelled on the cluster (its scheduler restarted, or another "
                                   "client cancelled it); what was written is kept, resume to finish")
            live.remove(fut)
            fut.release()
            nxt = next(chunks, None)
            if nxt is not None:  # a bounded window: results do not pile up ahead of the caller's writes
                f = client.submit(_dask_run, held, token, variant, nxt, pure=False)
                live.append(f)
                done.add(f)
            yield from results
    finally:
        client.cancel(live + [held])
        try:
            client.run(_forget, token)
        except Exception:  # noqa: BLE001  (a closing cluster: its workers' memory goes with them)
            pass
