"""The result store: one Parquet file per finished unit, written atomically, plus a manifest.

Layout under the store's root (``runs/`` by default)::

    manifest.json                       config, versions, git commit, run history
    units/<kind>/<unit key>.parquet     one table per unit

A unit's file appears whole (written to a temporary name, then renamed) or not at all, so
a run killed at any moment loses only units that had not finished, and a rerun computes
exactly the missing ones.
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

from .._atomic import atomic_write
from ..errors import StoreError
from .specs import Unit

__all__ = ["Store", "StoreError", "META_COLUMNS", "versions", "git_commit"]

META_COLUMNS = ("kind", "domain", "sbf", "method", "variant", "seed", "quick")


def _atomic_write(path: Path, write) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, write)


def versions() -> dict:
    import numba
    import numpy

    from .._version import __version__

    return {"qmanip": __version__, "python": platform.python_version(), "numpy": numpy.__version__,
            "numba": numba.__version__, "pandas": pd.__version__, "pyarrow": pa.__version__,
            "platform": platform.platform()}


def git_commit() -> str | None:
    """The commit of the qmanip checkout in use (None when installed from a wheel)."""
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if r.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return r.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


class Store:
    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)

    @property
    def units_dir(self) -> Path:
        return self.root / "units"

    def path(self, unit: Unit) -> Path:
        return self.units_dir / unit.kind / f"{unit.key}.parquet"

    def clean_temporaries(self) -> int:
        """Remove temporary files a killed run left behind; returns how many."""
        n = 0
        if self.units_dir.exists():
            for f in self.units_dir.rglob(".*.tmp"):
                f.unlink(missing_ok=True)
                n += 1
        return n

    def done(self, validate: bool = True) -> set[str]:
        """Keys of the stored units. With ``validate`` each file's Parquet footer and unit tag
        are checked (cheap), and a file that fails raises :class:`StoreError` naming it."""
        if not self.units_dir.exists():
            return set()
        keys = set()
        for f in self.units_dir.glob("*/*"):
            if f.name.startswith("."):
                continue
            if f.suffix != ".parquet":
                raise StoreError(f"{f}: foreign file in the result store; remove it")
            if validate:
                try:
                    meta = pq.read_schema(f).metadata or {}
                except (pa.ArrowException, OSError, ValueError) as exc:
                    raise StoreError(f"{f}: not a readable Parquet result ({type(exc).__name__}); "
                                     f"delete it to recompute that unit") from exc
                if meta.get(b"qmanip_unit", b"").decode() != f.stem:
                    raise StoreError(f"{f}: not a qmanip unit file (no matching unit tag); remove it from the store")
            keys.add(f.stem)
        return keys

    def write(self, unit: Unit, df: pd.DataFrame) -> None:
        table = pa.Table.from_pandas(df, preserve_index=False)
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), b"qmanip_unit": unit.key.encode()})
        _atomic_write(self.path(unit), lambda tmp: pq.write_table(table, tmp))

    def _read_file(self, f: Path) -> pd.DataFrame:
        try:
            table = pq.read_table(f)
        except (pa.ArrowException, OSError, ValueError) as exc:
            raise StoreError(f"{f}: not a readable Parquet result ({type(exc).__name__}: {exc}); "
                             f"delete it to recompute that unit") from exc
        meta = table.schema.metadata or {}
        if meta.get(b"qmanip_unit", b"").decode() != f.stem or not set(META_COLUMNS) <= set(table.column_names):
            raise StoreError(f"{f}: not a qmanip unit file (wrong name or columns); remove it from the store")
        return table.to_pandas()

    def read(self, kind: str, keys: set[str] | None = None) -> pd.DataFrame:
        """All stored units of ``kind`` (only ``keys`` when given), concatenated."""
        folder = self.units_dir / kind
        if not folder.exists():
            return pd.DataFrame()
        frames = []
        for f in sorted(folder.iterdir()):
            if f.name.startswith("."):
                continue
            if f.suffix != ".parquet":
                raise StoreError(f"{f}: foreign file in the result store; remove it")
            if keys is not None and f.stem not in keys:
                continue
            frames.append(self._read_file(f))
        return pd.concat(frames, ignore_index=True) if frames else pd.DataFrame()

    def manifest(self) -> dict:
        f = self.root / "manifest.json"
        if not f.exists():
            return {}
        try:
            return json.loads(f.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise StoreError(f"{f}: unreadable manifest ({exc})") from exc

    def record_run(self, config: dict) -> None:
        m = self.manifest()
        m.setdefault("created", time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()))
        m["versions"] = versions()
        m["git_commit"] = git_commit()
        m.setdefault("runs", []).append({**config, "at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())})
        m["config"] = config
        text = json.dumps(m, indent=2, sort_keys=True)
        _atomic_write(self.root / "manifest.json", lambda tmp: Path(tmp).write_text(text))
