"""Claims: two runs into one store share the work instead of both computing every unit.

Before a run computes a unit it takes an exclusive OS lock (``flock``) on the unit's claim file,
``<store>/.claims/<unit key>.lock``, and holds it until the unit's results are in the store:

- a unit whose lock another live run holds is *busy*: this run leaves it and comes back to it
  once its own work is done, waiting on the lock. When the lock comes free the unit is either in
  the store (the other run finished it) or not (the other run died: the OS released its locks),
  and this run computes it then;
- a unit already in the store, written by any run since this one started, is skipped: the store
  is read again, only its new files, each time a lock is taken and once more after it;
- a killed run leaves only lock files nobody holds, which the next run takes over.

So every unit is computed once while the runs live, and each run returns only when all of its
units are in the store: the store equals an uninterrupted run's, unit for unit. A claim file is
removed once its unit is stored. Where the platform has no ``flock`` (Windows), claims do
nothing and two runs compute the same units (the store still comes out right).
"""

from __future__ import annotations

import os
from pathlib import Path

from qmanip.experiments.specs import Unit
from qmanip.experiments.store import Store

__all__ = ["Claims", "CLAIMS_DIR"]

#: The claims' folder under a store's root.
CLAIMS_DIR = ".claims"

try:
    import fcntl
except ImportError:  # pragma: no cover - not on Linux or macOS
    fcntl = None


class Claims:
    """The claims of one run on ``store``, whose units ``done`` were stored when the run began."""

    def __init__(self, store: Store, done: set[str]):
        self.store = store
        self.dir = store.root / CLAIMS_DIR
        self.done = set(done)
        self.seen: set[Path] = set()
        self.held: dict[str, int] = {}   # unit key -> the locked claim file's descriptor
        self.refresh()

    def refresh(self) -> None:
        """Add the units of store files written since the last look (their footers only)."""
        if not self.store.units_dir.exists():
            return
        for f in self.store.units_dir.glob("*/*.parquet"):
            if f not in self.seen and not f.name.startswith("."):
                self.done.update(self.store._tag(f))
                self.seen.add(f)

    def _lock(self, key: str, wait: bool) -> int | None:
        """The descriptor of ``key``'s claim file, locked by this run; None when another run holds it
        (``wait=False``)."""
        self.dir.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.dir / f"{key}.lock", os.O_RDWR | os.O_CREAT, 0o644)
        if fcntl is None:
            return fd
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
        except BlockingIOError:
            os.close(fd)
            return None
        return fd

    def take(self, units: list[Unit]) -> tuple[list[Unit], list[Unit]]:
        """``(mine, busy)``: the units of ``units`` this run now holds and must compute, and those
        another live run holds. Units already stored are in neither."""
        self.refresh()
        mine, busy = [], []
        for u in units:
            if u.key in self.done:
                continue
            fd = self._lock(u.key, wait=False)
            if fd is None:
                busy.append(u)
            else:
                self.held[u.key] = fd
                mine.append(u)
        self.refresh()   # a unit another run stored between the first look and the lock
        stored = [u for u in mine if u.key in self.done]
        self.release(stored)   # its claim file (made again by our open) goes too
        return [u for u in mine if u.key not in self.done], busy

    def wait_for(self, units: list[Unit]) -> list[Unit]:
        """Wait until another run's claim on each of ``units`` comes free, one at a time, holding
        nothing meanwhile (so two waiting runs never wait on each other); returns the units that
        are still not stored then (their run died), to be taken again."""
        left = []
        for u in units:
            self.refresh()
            if u.key in self.done:
                continue
            self.held[u.key] = self._lock(u.key, wait=True)
            self.refresh()
            if u.key in self.done:
                self.release([u])           # stored by the other run: its claim file goes
            else:
                self.release([u], stored=False)
                left.append(u)
        return left

    def release(self, units: list[Unit], stored: bool = True) -> None:
        """Give up the claims of ``units``; ``stored``: they are in the store now (their claim
        files are removed, then the locks released)."""
        for u in units:
            fd = self.held.pop(u.key, None)
            if fd is None:
                continue
            if stored:
                self.done.add(u.key)
                try:
                    os.unlink(self.dir / f"{u.key}.lock")
                except FileNotFoundError:
                    pass
            os.close(fd)

    def release_all(self) -> None:
        """Release every claim still held (a run that stops early: its units stay claimable)."""
        for fd in self.held.values():
            os.close(fd)
        self.held.clear()
