"""Run the units of one or more specs into a store, resumably, on loky or Ray workers.

Units are grouped by :attr:`Unit.group` and split into chunks of at most ``chunk`` seeds;
each chunk is one task. Workers only compute; the driver writes every finished task as one
file, atomically, so the store never holds a partial unit and a rerun skips finished ones.
A task is claimed just before it is submitted (:mod:`.claims`), so two runs into one store
share the work: each computes what the other has not claimed, then waits for the rest.
"""

from __future__ import annotations

import os
import sys
import time
from collections import defaultdict
from contextlib import contextmanager
from itertools import islice
from pathlib import Path

from qmanip._defaults import PAPER_SEEDS
from qmanip.experiments import plugins as plugin_loader
from qmanip.experiments.claims import Claims
from qmanip.experiments.grid import Unit
from qmanip.experiments.specs import units_for
from qmanip.experiments.store import Store, StoreError
from qmanip.experiments.tasks import run_group
from qmanip.experiments.warmup import warm_kernels

__all__ = ["reproduce", "plan", "run_task", "BACKENDS"]

BACKENDS = ("loky", "ray", "serial")


#: How often a worker checks that its driver is still alive (seconds).
ORPHAN_POLL = 0.5


def worker_env() -> dict[str, str]:
    """The environment of qmanip's own worker processes: :data:`qmanip._defaults.PROCESS_ENV`, with
    any value the driver's own environment sets kept."""
    from qmanip._defaults import PROCESS_ENV

    return {k: os.environ.get(k, v) for k, v in PROCESS_ENV.items()}


def _init_worker(driver: int | None = None):
    import numba

    numba.set_num_threads(1)  # one core per worker process
    _exit_with_parent(driver)


def _exit_with_parent(driver: int | None = None, poll: float = ORPHAN_POLL) -> None:
    """Exit this worker as soon as the process that started it is gone (killed with SIGKILL, say):
    it is then reparented, so ``os.getppid()`` changes. A daemon thread polls for that; a worker
    in the middle of a unit exits too, since its result has nowhere to go (the store keeps every
    unit the driver had written, and a rerun resumes there). ``driver``, the pid the driver passed
    (default: this process's parent now), catches a driver that died while the worker was still
    importing, before this ran."""
    import threading

    parent = os.getppid() if driver is None else driver

    def watch():
        while os.getppid() == parent:
            time.sleep(poll)
        os._exit(1)
    threading.Thread(target=watch, name="qmanip-orphan-watch", daemon=True).start()


def plan(units: list[Unit], chunk: int) -> list[list[Unit]]:
    """Tasks: each a list of units of one group, at most ``chunk`` of them."""
    groups: dict[tuple, list[Unit]] = defaultdict(list)
    for u in units:
        groups[u.group].append(u)
    tasks = []
    for g in sorted(groups):
        it = iter(sorted(groups[g]))
        while batch := list(islice(it, chunk)):
            tasks.append(batch)
    # the longest tasks first keeps the workers busy to the end
    weight = {"learn": 3, "runtime": 2, "shift": 2, "ccs": 2, "prefs": 3, "bounds": 1}
    sampled = lambda u: 3 if ("reference" in u.fidelity or "evaluation" in u.fidelity) else 1  # noqa: E731
    return sorted(tasks, key=lambda t: (-weight[t[0].kind] * sampled(t[0]) * len(t), t[0].key))


def run_task(task: list[Unit], published=None, plugins=()):
    """A worker's task: load the driver's ``plugins`` (:mod:`.plugins`; once per process), then
    compute the group of units."""
    plugin_loader.load(plugins, with_entry_points=False)
    return run_group(task, published=published)


class _Serial:
    """Runs each task as it is submitted (one at a time), in this process."""

    window = 1

    def __init__(self, published, plugins):
        self.published, self.plugins, self.ready = published, plugins, []

    def submit(self, task):
        self.ready.append(run_task(task, self.published, self.plugins))

    def next(self):
        return self.ready.pop(0)

    def close(self, failed: bool):
        pass


class _Loky:
    """A loky pool of ``workers`` processes; at most two tasks per worker are in flight, so that
    a task is claimed only shortly before it runs (:mod:`.claims`)."""

    def __init__(self, workers, published, plugins):
        from loky import get_reusable_executor

        self.ex = get_reusable_executor(max_workers=workers, initializer=_init_worker, initargs=(os.getpid(),),
                                        timeout=60, env=worker_env())
        self.published, self.plugins, self.window, self.pending = published, plugins, 2 * workers, set()

    def submit(self, task):
        self.pending.add(self.ex.submit(run_task, task, self.published, self.plugins))

    def next(self):
        from concurrent.futures import FIRST_COMPLETED, wait

        done, _ = wait(self.pending, return_when=FIRST_COMPLETED)
        f = min(done, key=id)
        self.pending.discard(f)
        return f.result()

    def close(self, failed: bool):
        if failed:  # Ctrl-C or a failed task: stop the workers now, not after their tasks
            self.ex.shutdown(wait=False, kill_workers=True)


class _Ray:
    """Ray tasks of one CPU each, on a local Ray started here or the cluster at ``address``."""

    def __init__(self, workers, address, published, plugins):
        import ray

        self.started = not ray.is_initialized()
        if self.started:
            kw = {"address": address} if address else {"num_cpus": workers, "include_dashboard": False}
            ray.init(ignore_reinit_error=True, log_to_driver=False, configure_logging=False, **kw)
        self.remote = ray.remote(num_cpus=1, runtime_env={"env_vars": worker_env()})(_ray_task)
        self.published, self.plugins, self.window, self.pending = published, plugins, 2 * workers, []

    def submit(self, task):
        self.pending.append(self.remote.remote(task, self.published, self.plugins))

    def next(self):
        import ray

        ready, self.pending = ray.wait(self.pending, num_returns=1)
        return ray.get(ready[0])

    def close(self, failed: bool):
        import ray

        if self.started:
            ray.shutdown()


def _ray_task(task, published, plugins):
    _init_worker()
    return run_task(task, published, plugins)


def _run(tasks: list[list[Unit]], claims: Claims, pool, chunk: int, store: Store, bar) -> int:
    """Compute ``tasks`` on ``pool`` and store each as it finishes: claim a task just before it is
    submitted (its busy units wait), keep at most ``pool.window`` in flight, then take the busy
    units once their claims come free (:mod:`.claims`). Returns the units this run computed."""
    todo, busy, in_flight, computed = list(reversed(tasks)), [], 0, 0
    while True:
        while todo and in_flight < pool.window:
            task = todo.pop()
            mine, theirs = claims.take(task)
            busy += theirs
            bar.advance(len(task) - len(mine) - len(theirs))   # stored by another run meanwhile
            if mine:
                pool.submit(mine)
                in_flight += 1
        if in_flight:
            finished = pool.next()
            in_flight -= 1
            units = [u for u, _ in finished]
            store.write(units, [df for _, df in finished])
            claims.release(units)
            computed += len(finished)
            bar.advance(len(finished))
            continue
        if not busy:
            return computed
        # another run holds these: wait for each claim, then compute what it left undone
        left = claims.wait_for(busy)
        bar.advance(len(busy) - len(left))
        busy = []
        todo = list(reversed(plan(left, chunk)))


def _check_store_kind(store: Store, quick: bool) -> None:
    """Refuse to put quick units into a store of full runs, or the other way round."""
    runs = store.manifest().get("runs", [])
    other = [r for r in runs if bool(r.get("quick")) != quick]
    if other:
        raise StoreError(f"{store.root}: holds {'full' if quick else 'quick'} runs; a "
                         f"{'quick' if quick else 'full'} run goes in a store of its own (choose another --out)")


def reproduce(specs, *, seeds: int = PAPER_SEEDS, quick: bool = False, workers: int | None = None, backend: str = "loky",
              ray_address: str | None = None, out: str | os.PathLike = "runs", chunk: int = 10,
              progress: bool = True, fidelities=("paper",), published=None, plugins=()) -> dict:
    """Compute every missing unit of ``specs`` at each of ``fidelities`` into the store at ``out``;
    returns counts and time. The fidelity ``"published"`` reads the authors' stored MDPs from
    ``published``, a clone of their repository (every file is checked before any unit runs).
    ``plugins``: modules that register methods and specs (:mod:`.plugins`; installed entry points
    load by themselves), loaded here and in every worker."""
    loaded = plugin_loader.load(plugins)
    if backend not in BACKENDS:
        raise ValueError(f"--backend: expected one of {BACKENDS}, got {backend!r}")
    if seeds < 1:
        raise ValueError(f"--seeds: expected an integer >= 1, got {seeds}")
    workers = workers or os.cpu_count() or 1
    if workers < 1:
        raise ValueError(f"--workers: expected an integer >= 1, got {workers}")
    if backend == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise ValueError("--backend: 'ray' needs the ray extra (pip install 'qmanip[ray]')") from None
    if Path(out).exists() and not Path(out).is_dir():
        raise ValueError(f"--out: {out} is a file, not a result store folder")
    if ("published" in fidelities) != (published is not None):
        raise ValueError("--published: the 'published' fidelity and a clone of the authors' repository go together")
    store = Store(out)
    _check_store_kind(store, quick)
    units = units_for(specs, seeds, quick, tuple(fidelities))
    if published is not None:
        from qmanip.domains import authors

        want = sorted({(u.domain, u.seed, u.sbf) for u in units if u.fidelity == "published"})
        if any(s >= authors.RUNS for _, s, _ in want):
            raise ValueError(f"--seeds: the authors stored {authors.RUNS} runs per setting; give at most {authors.RUNS}")
        authors.check(published, want)
    store.root.mkdir(parents=True, exist_ok=True)
    store.clean_temporaries()
    done = store.done()
    todo = [u for u in units if u.key not in done]
    tasks = plan(todo, chunk)
    t0 = time.perf_counter()
    computed = 0
    bar = _progress(progress, len(units), len(units) - len(todo))
    claims = Claims(store, done)
    pool = None
    failed = True
    try:
        if tasks:
            with bar.stage("kernels: loading them (compiling them first, on a fresh install: a minute or two)"):
                warm_kernels(todo)
            if backend == "serial" or (backend == "loky" and workers == 1):
                pool = _Serial(published, loaded)
            elif backend == "loky":
                pool = _Loky(workers, published, loaded)
            else:
                pool = _Ray(workers, ray_address, published, loaded)
            computed = _run(tasks, claims, pool, chunk, store, bar)
        failed = False
    finally:
        claims.release_all()
        if pool is not None:
            pool.close(failed)
        bar.stop()
    seconds = time.perf_counter() - t0
    config = {"specs": list(specs), "seeds": seeds, "quick": quick, "workers": workers, "backend": backend,
              "fidelities": list(fidelities), "published": None if published is None else str(published),
              "plugins": [_spelling(p) for p in plugins],
              "units": len(units), "computed": computed,
              "skipped": len(units) - len(todo), "by_another_run": len(todo) - computed, "seconds": seconds}
    store.record_run(config)
    return config


def _spelling(p) -> str:
    """How a report names a ``--plugins`` entry again: a file's absolute path, else the module."""
    r = plugin_loader.resolve(p) if isinstance(p, str) else p
    return r.path if r.path is not None else r.module + (f":{r.call}" if r.call else "")


class _NoBar:
    def advance(self, n):
        pass

    def stop(self):
        pass

    @contextmanager
    def stage(self, what: str):
        yield


class _Bar:
    """A live progress bar on stderr (a terminal)."""

    def __init__(self, total, done):
        from rich.console import Console
        from rich.progress import (
            BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
        )

        self.p = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                          TextColumn("ETA"), TimeRemainingColumn(), console=Console(stderr=True))
        self.p.start()
        self.task = self.p.add_task("units", total=total, completed=done)

    def advance(self, n):
        self.p.advance(self.task, n)

    def stop(self):
        self.p.stop()

    @contextmanager
    def stage(self, what: str):
        """A stage before the units: a line of its own above the units' bar, with its time."""
        t0 = time.perf_counter()
        stage = self.p.add_task(what, total=None)
        try:
            yield
        finally:
            self.p.remove_task(stage)
            self.p.console.print(f"{what.split(':')[0]}: ready in {time.perf_counter() - t0:.1f} s")


class _Lines:
    """Progress as lines on stderr (not a terminal: logs, CI): one every 10% or 15 seconds."""

    def __init__(self, total, done):
        self.total, self.done, self.t0 = total, done, time.perf_counter()
        self.last_pct, self.last_t = -1, self.t0
        self._line(force=True)

    def _line(self, force=False):
        pct = 100 * self.done // max(self.total, 1)
        now = time.perf_counter()
        if force or pct // 10 > self.last_pct // 10 or now - self.last_t >= 15:
            print(f"units: {self.done}/{self.total} ({pct}%), {now - self.t0:.0f} s", file=sys.stderr, flush=True)
            self.last_pct, self.last_t = pct, now

    def advance(self, n):
        self.done += n
        self._line()

    @contextmanager
    def stage(self, what: str):
        t0 = time.perf_counter()
        print(f"{what} ...", file=sys.stderr, flush=True)
        yield
        print(f"{what.split(':')[0]}: ready in {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
        self.last_t = time.perf_counter()

    def stop(self):
        if self.done < self.total or self.last_pct < 100:
            self._line(force=True)


def _progress(enabled: bool, total: int, done: int):
    if not enabled:
        return _NoBar()
    return _Bar(total, done) if sys.stderr.isatty() else _Lines(total, done)
