"""The result store: one Parquet file per finished task (up to ``chunk`` units of one setting,
computed together), written atomically, plus a manifest.

Layout under the store's root (``runs/`` by default)::

    manifest.json                                   config, versions, git commit, run history
    units/<kind>/<first unit key>+<n>.parquet       the rows of n units; the column ``unit`` names each

A file appears whole (written to a temporary name, then renamed) or not at all, and its
schema metadata lists the units it holds (``qmanip_units``), so a run killed at any moment
loses only the tasks that had not finished (a task's units finish together), and a rerun
computes exactly the missing units. Few files keep reading a whole store fast.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import time
from pathlib import Path

import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from qmanip._atomic import atomic_write
from qmanip.errors import StoreError
from qmanip.experiments.specs import Unit

__all__ = ["Store", "StoreError", "META_COLUMNS", "versions", "git_commit"]

#: The largest ``manifest.json`` a store may hold (a run adds about 1 kB).
MAX_MANIFEST_BYTES = 16 << 20

META_COLUMNS = ("kind", "domain", "sbf", "method", "options", "seed", "quick", "fidelity")
#: Columns renamed since a store was first written: old name -> new (stores keep working).
RENAMED = {"variant": "options"}


def _columns(names) -> set:
    return {RENAMED.get(c, c) for c in names}


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, write)


def versions() -> dict:
    import numba
    import numpy

    from qmanip._version import __version__

    return {"qmanip": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
            "numba": numba.__version__, "pandas": pd.__version__, "pyarrow": pa.__version__,
            "platform": platform.platform()}


def git_commit() -> str | None:
    """The commit of the qmanip code in use: asked of git when the package is a tracked part of a
    checkout (an editable install), else read from ``_commit.txt``, which a build from a checkout
    writes into an installed copy; None for neither (``-dirty`` marks uncommitted changes)."""
    here = Path(__file__).resolve().parent.parent
    try:
        tracked = subprocess.run(["git", "-C", str(here), "ls-files", "--error-unmatch", "__init__.py"],
                                 capture_output=True, text=True, timeout=5)
        if tracked.returncode == 0:
            r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                               timeout=5)
            if r.returncode == 0:
                dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                                       capture_output=True, text=True, timeout=5).stdout.strip()
                return r.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        return (here / "_commit.txt").read_text().strip() or None
    except OSError:
        return None


class Store:
    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    @property
    def units_dir(self) -> Path:
        return self.root / "units"

    def path(self, units: list[Unit]) -> Path:
        """The file of a task's units (all of one kind)."""
        return self.units_dir / units[0].kind / f"{units[0].key}+{len(units)}.parquet"

    def clean_temporaries(self) -> int:
        """Remove temporary files a killed run left behind; returns how many."""
        n = 0
        if self.units_dir.exists():
            for f in self.units_dir.rglob(".*.tmp"):
                f.unlink(missing_ok=True)
                n += 1
        return n

    @staticmethod
    def _tag(f: Path) -> list[str]:
        """The unit keys a store file holds, from its schema metadata (``StoreError`` if it is
        not a qmanip store file)."""
        try:
            meta = pq.read_schema(f).metadata or {}
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise StoreError(f"{f}: not a readable Parquet result ({type(exc).__name__}); "
                             f"delete it to recompute its units") from exc
        try:
            keys = json.loads(meta.get(b"qmanip_units", b"").decode())
        except (json.JSONDecodeError, UnicodeDecodeError):
            keys = None
        if not isinstance(keys, list) or not keys or f.name != f"{keys[0]}+{len(keys)}.parquet":
            raise StoreError(f"{f}: not a qmanip result file (no matching unit list); remove it from the store")
        return keys

    def done(self) -> set[str]:
        """Keys of the stored units. Every file's footer and unit list are checked (cheap), and
        a file that fails raises :class:`StoreError` naming it."""
        if not self.units_dir.exists():
            return set()
        keys = set()
        for f in self.units_dir.glob("*/*"):
            if f.name.startswith("."):
                continue
            if f.suffix != ".parquet":
                raise StoreError(f"{f}: foreign file in the result store; remove it")
            keys.update(self._tag(f))
        return keys

    def write(self, units: list[Unit], frames: list[pd.DataFrame]) -> None:
        """Store the tables of a finished task's units as one file (atomically)."""
        df = pd.concat([f.assign(unit=u.key) for u, f in zip(units, frames)], ignore_index=True)
        table = pa.Table.from_pandas(df, preserve_index=False)
        tag = json.dumps([u.key for u in units]).encode()
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"qmanip_units": tag})
        _atomic_write(self.path(units), lambda tmp: pq.write_table(table, tmp))

    def _read_file(self, f: Path) -> pd.DataFrame:
        self._tag(f)
        try:
            table = pq.read_table(f)
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise StoreError(f"{f}: not a readable Parquet result ({type(exc).__name__}: {exc}); "
                             f"delete it to recompute its units") from exc
        if not set(META_COLUMNS) | {"unit"} <= _columns(table.column_names):
            raise StoreError(f"{f}: not a qmanip result file (wrong columns); remove it from the store")
        return table.to_pandas().rename(columns=RENAMED)

    def _files(self, kind: str, keys: set[str] | None) -> list[Path]:
        folder = self.units_dir / kind
        if not folder.exists():
            return []
        out = []
        for f in sorted(folder.iterdir()):
            if f.name.startswith("."):
                continue
            if f.suffix != ".parquet":
                raise StoreError(f"{f}: foreign file in the result store; remove it")
            if keys is None or not keys.isdisjoint(self._tag(f)):
                out.append(f)
        return out

    def read(self, kind: str, keys: set[str] | None = None) -> pd.DataFrame:
        """All stored units of ``kind`` (only ``keys`` when given), concatenated. The files are
        read together (pyarrow.dataset, threaded); a file that is not a qmanip unit raises
        :class:`StoreError` naming it."""
        import pyarrow.dataset as ds

        files = self._files(kind, keys)
        if not files:
            return pd.DataFrame()
        try:
            table = ds.dataset([str(f) for f in files], format="parquet").to_table()
        except (pa.ArrowException, OSError, ValueError):
            for f in files:  # find and name the bad file
                self._read_file(f)
            raise
        if not set(META_COLUMNS) | {"unit"} <= _columns(table.column_names):
            for f in files:
                self._read_file(f)
        df = table.to_pandas().rename(columns=RENAMED)
        return df if keys is None else df[df["unit"].isin(keys)].reset_index(drop=True)

    def manifest(self) -> dict:
        """The store's ``manifest.json`` (``{}`` when there is none); one that is not a JSON object,
        not UTF-8, or larger than :data:`MAX_MANIFEST_BYTES` raises :class:`StoreError` naming it."""
        f = self.root / "manifest.json"
        if not f.exists():
            return {}
        try:
            size = f.stat().st_size
            if size > MAX_MANIFEST_BYTES:
                raise StoreError(f"{f}: {size:,} bytes, more than a manifest holds ({MAX_MANIFEST_BYTES:,} at most)")
            m = json.loads(f.read_bytes().decode("utf-8"))
        except (OSError, ValueError) as exc:   # JSONDecodeError and UnicodeDecodeError are ValueErrors
            raise StoreError(f"{f}: unreadable manifest ({exc})") from exc
        if not isinstance(m, dict):
            raise StoreError(f"{f}: not a manifest (a JSON {type(m).__name__}, not an object)")
        return m

    def record_run(self, config: dict) -> None:
        """Add a run to the manifest. The read, change and atomic write happen under an OS lock on
        ``.manifest.lock``, so two runs that end together both stay in its history."""
        self.root.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.root / ".manifest.lock", os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                import fcntl

                fcntl.flock(fd, fcntl.LOCK_EX)
            except ImportError:  # pragma: no cover - no flock (Windows): runs that end together may race
                pass
            self._record_run(config)
        finally:
            os.close(fd)

    def _record_run(self, config: dict) -> None:
        m = self.manifest()
        m.setdefault("created", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        m["versions"] = versions()
        m["git_commit"] = git_commit()
        m.setdefault("runs", []).append({**config, "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                                         "git_commit": m["git_commit"]})
        m["config"] = config
        text = json.dumps(m, indent=2, sort_keys=True)
        _atomic_write(self.root / "manifest.json", lambda tmp: Path(tmp).write_text(text))
