"""The paper's artefacts as data: which units each needs and what is drawn from them.

A *unit* is one ``(kind, domain, sbf, method, options, seed, fidelity)`` computation; its
result is one small table stored on its own (see :mod:`qmanip.experiments.store`). Specs only
select units, so two specs that need the same unit (``gridworlds`` and ``summary``) share it.

Kinds: ``learn`` (a learning curve and its metrics), ``bounds`` (per-state kept actions
of Q-M and M-Q-M, for heat-maps) and ``runtime`` (wall time of the bound computation).
Units carry options: a noise half-width (``noise=0.05``), signed weights (``signed``) or a
dynamics shift (``shift=0.05``: the target's dynamics moved by at most that L1 distance from the
model the sources were solved in).
Fidelities say which text a unit follows (:mod:`qmanip.fidelity.labels`): ``paper``,
``reference`` (the authors' code), or ``paper+DEPARTURE``. A spec runs on the fidelity the
run asks for, except ``departures``, whose units carry their own.
"""

from __future__ import annotations

from dataclasses import dataclass

from qmanip import domains
from qmanip.domains import PAPER_SBF
from qmanip.model.combine import Linear, Noisy

__all__ = ["Unit", "Spec", "SPECS", "spec_names", "units_for", "QUICK_SEEDS", "QUICK_STEPS_FRACTION",
           "unit_options", "unit_shift", "SHIFTS"]

#: ``--quick``: this many seeds, at this fraction of each domain's step budget (the whole of it: a
#: cut budget compares curves that have not settled, and can turn a ratio's direction), on fewer
#: settings (each spec's ``quick_methods`` and ``quick_sbfs``). Sized so that M-Q-M's area ratio to
#: QL points the same way as the full run's wherever the full run's interval lies on one side of 1.
QUICK_SEEDS = 10
QUICK_STEPS_FRACTION = 1.0

PAPER_METHODS = ("ql", "gpi", "sqb", "qm", "mqm")
NOISE_WIDTHS = (0.0, 0.002, 0.01, 0.05)
#: L1 shifts of the dynamics-shift spec: each seed's SBF dynamics moved by at most this much (``shift=EPS``).
SHIFTS = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)


@dataclass(frozen=True, order=True)
class Unit:
    kind: str
    domain: str
    sbf: int
    method: str
    options: str
    seed: int
    quick: bool = False
    fidelity: str = "paper"

    @property
    def key(self) -> str:
        """File-safe identifier, unique per unit."""
        v = self.options.replace("=", "").replace(".", "p") or "base"
        f = self.fidelity.replace("+", "_")
        return (f"{self.kind}-{self.domain}-sbf{self.sbf}-{self.method}-{v}-{f}-s{self.seed:04d}"
                f"{'-quick' if self.quick else ''}")

    @property
    def group(self) -> tuple:
        """Units of one group differ only by seed and are computed together."""
        return (self.kind, self.domain, self.sbf, self.method, self.options, self.quick, self.fidelity)


def unit_options(options: str, domain: str) -> dict:
    """Domain overrides of a unit's options label on ``domain``: ``""``; ``"noise=W"`` (the domain's own
    combination plus a noise in ``[-W, W]``); ``"signed"`` (the domain's linear weights with
    alternating signs, ``+w1, -w2, +w3, ...``); ``"shift=EPS"`` changes the dynamics, not the domain
    (:func:`unit_shift`), so it overrides nothing here."""
    if not options or options.startswith("shift="):
        return {}
    base = domains.make(domain).combination
    if options.startswith("noise="):
        w = float(options.split("=", 1)[1])
        return {"combination": Noisy(base, -w, w)}
    if options == "signed":
        if not isinstance(base, Linear):
            raise ValueError(f"options: 'signed' needs a linear combination, {domain!r} has {base!r}")
        return {"combination": Linear([x * (-1) ** i for i, x in enumerate(base.weights)])}
    raise ValueError(f"options: unknown {options!r}")


def unit_shift(options: str) -> float | None:
    """The L1 dynamics shift of a unit's options label (``"shift=EPS"``), or None."""
    return float(options.split("=", 1)[1]) if options.startswith("shift=") else None


@dataclass(frozen=True)
class Spec:
    """One artefact: its grid of ``(kind, domain, sbfs, methods, options)`` and the parts its
    report section is made of, in order (``report``: names of
    :data:`qmanip.experiments.report.PARTS`, which read the stored tables only)."""

    name: str
    title: str
    grid: tuple = ()
    uses: tuple = ()           # other specs whose units this one reads (summary)
    report: tuple = ("curves", "paragraph")
    seeds_cap: int | None = None  # runtime: a few seeds are enough
    quick_methods: tuple | None = None  # --quick: only these of each row's methods (None: all)
    quick_sbfs: int | None = None       # --quick: only each row's first this many SBFs (None: all)

    def units(self, seeds: int, quick: bool, fidelity: str = "paper") -> list[Unit]:
        """The spec's units at ``fidelity`` (grid rows with a sixth entry carry their own fidelities)."""
        n = min(seeds, self.seeds_cap) if self.seeds_cap else seeds
        out = []
        for row in self.grid:
            kind, domain, sbfs, methods, labels = row[:5]
            if quick and self.quick_methods is not None:
                methods = tuple(m for m in methods if m in self.quick_methods)
            if quick and self.quick_sbfs is not None:
                sbfs = sbfs[:self.quick_sbfs]
            for fid in (row[5] if len(row) > 5 else (fidelity,)):
                for sbf in sbfs:
                    for method in methods:
                        for options in labels:
                            out += [Unit(kind, domain, sbf, method, options, s, quick, fid) for s in range(n)]
        for other in self.uses:
            out += SPECS[other].units(seeds, quick, fidelity)
        return sorted(set(out))

    @property
    def own_fidelity(self) -> bool:
        """Whether every unit carries its own fidelity (the run's does not matter)."""
        return bool(self.grid) and all(len(row) > 5 for row in self.grid) and not self.uses


SPECS: dict[str, Spec] = {s.name: s for s in [
    Spec("gridworlds", "Convergence on the gridworlds (paper, Fig. 'simulation')", grid=(
        ("learn", "dollar-euro", (1, 2, 3, 4), PAPER_METHODS, ("",)),
        ("learn", "race-track", (1, 3, 5, 7), PAPER_METHODS, ("",)),
        ("learn", "frozen-lake", (1, 2, 4), PAPER_METHODS, ("",)),
    ), quick_methods=("ql", "mqm")),
    Spec("heatmaps", "Kept actions on Dollar-Euro, Q-M vs M-Q-M (paper, Fig. 'heatmaps')", grid=(
        ("bounds", "dollar-euro", (1, 2, 3, 4), ("qm", "mqm"), ("",)),
    ), report=("heatmaps",)),
    Spec("autogen", "Autogenerated MDPs, linear and cubic targets (paper, section 'Autogenerated')", grid=(
        ("learn", "autogen-linear", (1, 3, 5), PAPER_METHODS, ("",)),
        ("learn", "autogen-cubic", (1, 3, 5), PAPER_METHODS, ("",)),
    ), quick_methods=("ql", "mqm")),
    Spec("noise", "Noisy linear combination on the autogenerated MDP (paper, Fig. 'approx')", grid=(
        ("learn", "autogen-linear", (1,), ("ql", "qm", "mqm"), tuple(f"noise={w}" for w in NOISE_WIDTHS)),
    ), report=("noise", "paragraph")),
    Spec("practice", "Practice mode: estimated lite model, rewards and Q-variants (paper, appendix)", grid=(
        ("learn", "dollar-euro", (1, 2), ("ql", "mqm", "mqm-practice"), ("",)),
        ("learn", "race-track", (1, 3), ("ql", "mqm", "mqm-practice"), ("",)),
        ("learn", "frozen-lake", (1, 2), ("ql", "mqm", "mqm-practice"), ("",)),
        ("learn", "autogen-linear", (1, 3), ("ql", "mqm", "mqm-practice"), ("",)),
    ), report=("curves", "paragraph", "practice"), quick_sbfs=1),
    Spec("runtime", "Running time of the bound computation (paper, Table 'running1')", grid=(
        ("runtime", "dollar-euro", (1, 2, 4), ("mqm",), ("",)),
        ("runtime", "race-track", (1, 3, 7), ("mqm",), ("",)),
        ("runtime", "frozen-lake", (1, 2, 4), ("mqm",), ("",)),
        ("runtime", "autogen-linear", (1, 3, 5), ("mqm",), ("",)),
        ("runtime", "autogen-cubic", (1, 3, 5), ("mqm",), ("",)),
        ("runtime", "autogen-linear", (1, 3, 5), ("mqm",), ("noise=0.01",)),
    ), report=("runtime",), seeds_cap=5),
    Spec("ours", "Beyond the paper: M-Q-M with clipping, tabular SFQL, signed weights", grid=(
        ("learn", "dollar-euro", (2,), ("ql", "gpi", "sfql", "mqm", "mqm-clip"), ("",)),
        ("learn", "race-track", (3,), ("ql", "gpi", "sfql", "mqm", "mqm-clip"), ("",)),
        ("learn", "frozen-lake", (2,), ("ql", "gpi", "sfql", "mqm", "mqm-clip"), ("",)),
        ("learn", "autogen-linear", (3,), ("ql", "gpi", "sfql", "mqm", "mqm-clip"), ("",)),
        # the authors' Dollar-Euro pays the learner its own reward: signed weights exist in the text only
        ("learn", "dollar-euro", (1, 2), ("ql", "qm", "mqm", "mqm-clip"), ("signed",), ("paper",)),
    ), report=("curves", "paragraph", "table")),
    Spec("intervals", "Interval lite models: pruning and steps to threshold against SBF (beyond the paper)", grid=(
        ("learn", "dollar-euro", (1, 2, 3, 4), ("ql", "mqm", "imqm", "imqm-practice"), ("",)),
        ("learn", "race-track", (1, 3, 5, 7), ("ql", "mqm", "imqm", "imqm-practice"), ("",)),
        ("learn", "frozen-lake", (1, 2, 4), ("ql", "mqm", "imqm", "imqm-practice"), ("",)),
        ("learn", "autogen-linear", (1, 3, 5), ("ql", "mqm", "imqm", "imqm-practice"), ("",)),
    ), report=("sbf_lines", "intervals"), quick_sbfs=2),
    Spec("shift", "Beyond the paper: transfer across a change of dynamics (SBF dynamics moved by an L1 shift)",
         grid=tuple((kind, d, sbfs, methods, tuple(f"shift={e}" for e in SHIFTS), ("paper",))
                    for d, sbfs in (("dollar-euro", (2, 3, 4)), ("race-track", (3,)), ("frozen-lake", (2, 4)),
                                    ("autogen-linear", (3,)))
                    for kind, methods in (("learn", ("ql", "mqm")), ("shift", ("mqm",)))),
         report=("shift_bounds", "shift_learning"), quick_sbfs=1),
    Spec("summary", "Steps to threshold, pruning and zero-shot over the paper's grid", uses=("gridworlds", "autogen"),
         report=("summary_table", "across")),
]}


def _departures_grid() -> tuple:
    """Each departure alone on every domain it touches, at each of the domain's SBF values: M-Q-M
    and QL, and the departed baseline (gpi, sqb) where the departure is a baseline's."""
    from qmanip.fidelity.labels import DEPARTURES, KEEPS_QL

    rows = []
    for name, (_, doms, extra) in DEPARTURES.items():
        for d in doms:
            methods = (() if name in KEEPS_QL else ("ql",)) + (extra or ("mqm",))
            rows.append(("learn", d, PAPER_SBF[d], methods, ("",), (f"paper+{name}",)))
            if name in KEEPS_QL:  # the baseline: QL of the paper's text
                rows.append(("learn", d, PAPER_SBF[d], ("ql",), ("",), ("paper",)))
    return tuple(rows)


SPECS["departures"] = Spec(
    "departures", "Each departure of the authors' code from the text, switched on alone", grid=_departures_grid(),
    report=(), quick_sbfs=2)

#: Fidelities of ``qmanip reproduce --fidelity``.
FIDELITIES = {"paper": ("paper",), "reference": ("reference",), "both": ("paper", "reference")}


def spec_names() -> list[str]:
    return list(SPECS)


def units_for(names, seeds: int, quick: bool, fidelities=("paper",)) -> list[Unit]:
    """The union of the units of the named specs at every fidelity (unknown names raise
    ``ValueError``); a spec whose units carry their own fidelity runs once."""
    out = set()
    for n in names:
        if n not in SPECS:
            raise ValueError(f"SPEC: unknown spec {n!r}; expected any of {', '.join(SPECS)}")
        for f in (fidelities[:1] if SPECS[n].own_fidelity else fidelities):
            out |= set(SPECS[n].units(seeds, quick, f))
    return sorted(out)
