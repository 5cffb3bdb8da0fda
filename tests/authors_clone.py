"""Fixture folders in the layout of the authors' repository (``qmanip.domains.authors``), written
by the tests themselves from qmanip's own regenerated MDPs: the same file names, shapes, dtypes and
text formats their code reads, none of their data."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from qmanip import domains
from qmanip.domains import authors
from brute import dense

#: A value the Dollar-Euro fixture writes where the authors' code overwrites with 0.6.
OVERWRITTEN = 0.65


def _rows(block: np.ndarray) -> list[str]:
    """``(S, A, S)`` as ``S * A`` text rows of ``S`` numbers (the MDP text files' layout)."""
    S, A, _ = block.shape
    return [" ".join(repr(float(x)) for x in block[s, a]) for s in range(S) for a in range(A)]


def _dense_rewards(p, i: int) -> np.ndarray:
    """Source ``i`` of ``p`` as a dense ``(S, A, S)`` array (every unreachable entry the slot's
    first reward, so the text file holds a value everywhere)."""
    S, A, K = p.next_state.shape
    out = np.full((S, A, S), -1e-4)
    idx = (np.arange(S)[:, None, None], np.arange(A)[None, :, None], p.next_state)
    out[idx] = np.where(p.prob > 0, p.source_rewards[i], out[idx])
    return out


def _mdp_text(path: Path, R1, R2, T, gamma: str, terminal: str | None = None) -> None:
    S, A, _ = T.shape
    lines = [str(S), str(A)] + _rows(R1) + _rows(R2) + _rows(T) + [gamma] + ([terminal] if terminal else [])
    path.write_text("\n".join(lines) + "\n")


def _dense_T(p) -> np.ndarray:
    return dense(p)   # terminal rows hold no probability, as in the stored arrays


def write(root: Path, runs=(0, 1), which=tuple(authors.DOMAINS)) -> Path:
    """Write a fixture clone at ``root`` holding ``runs`` of every domain in ``which`` at every
    stored SBF (Frozen Lake: folder 10 and, to tell them apart, folder 0 with SBF 1 dynamics
    in every file)."""
    root = Path(root)
    for name in which:
        folder, sbfs = authors.DOMAINS[name]
        base = root / folder
        runs_here = (authors.FROZEN_LAKE_RUN, 0) if name == "frozen-lake" else runs
        for run in runs_here:
            (base / str(run)).mkdir(parents=True, exist_ok=True)
            for sbf in sbfs:
                # Frozen Lake's folder 0 holds deterministic dynamics at every SBF: the loader must not read it
                k = 1 if name == "frozen-lake" and run != authors.FROZEN_LAKE_RUN else sbf
                t = domains.task(name, sbf=k, seed=run, fidelity="reference")
                np.save(base / str(run) / f"T_{sbf}.npy", _dense_T(t.problem))
                if name == "frozen-lake":
                    lake = np.zeros((6, 6), np.int8)
                    for (r, c) in ((0, 5), (3, 5), (4, 4), (4, 5)):
                        lake[r, c] = -1
                    np.save(base / str(run) / f"env_{sbf}.npy", lake)
            if name.startswith("autogen"):
                p = domains.make(name, seed=run, fidelity="reference")
                R1, R2 = _dense_rewards(p, 0), _dense_rewards(p, 1)
                _mdp_text(base / str(run) / "mdp_exp_01.txt", R1, R2, _dense_T(p), "0.99",
                          str([int(s) for s in np.flatnonzero(p.terminal)]))
        if name == "dollar-euro":
            p = domains.make(name, fidelity="reference")
            R1, R2 = _dense_rewards(p, 0), _dense_rewards(p, 1)
            for (s, a, s2) in authors.DOLLAR_EURO_OVERRIDES:
                R1[s, a, s2] = R2[s, a, s2] = OVERWRITTEN
            _mdp_text(base / authors.DOLLAR_EURO_SOURCES, R1, R2, dense(domains.make(name)), "0.99")
    return root
