"""The paper's artefacts as data: which units each needs and what is drawn from them.

A *unit* (:class:`~qmanip.experiments.grid.Unit`) is one ``(kind, domain, sbf, method, options,
seed, quick, fidelity)`` computation; its result is one small table stored on its own (see
:mod:`qmanip.experiments.store`). A spec's grid is a tuple of
:class:`~qmanip.experiments.grid.Row` records; specs only select units, so two specs that need
the same unit (``gridworlds`` and ``summary``) share it.

Kinds: ``learn`` (a learning curve and its metrics), ``bounds`` (per-state kept actions
of Q-M and M-Q-M, for heat-maps), ``runtime`` (wall time of the bound computation) and
``shift`` (bounds across a change of dynamics). Units carry
:class:`~qmanip.experiments.grid.UnitOptions`: a noise half-width, signed weights or a dynamics
shift (the target's dynamics moved by at most an L1 distance from the sources' model).
Fidelities say which text a unit follows (:mod:`qmanip.fidelity.labels`): ``paper``,
``reference`` (the authors' code), or ``paper+DEPARTURE``. A spec runs on the fidelity the
run asks for, except ``departures``, whose units carry their own.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass

from qmanip._defaults import PAPER_SEEDS, QUICK_SEEDS
from qmanip.domains import PAPER_SBF
from qmanip.experiments.grid import Row, Unit, UnitOptions

__all__ = ["Unit", "Row", "UnitOptions", "Spec", "register_spec", "SPECS", "spec_names", "units_for", "QUICK_SEEDS",
           "PAPER_SEEDS", "SHIFTS"]

#: ``--quick``: :data:`QUICK_SEEDS` seeds (``qmanip._defaults``) at each domain's whole step budget
#: (a cut budget compares curves that have not settled, and can turn a ratio's direction), on fewer
#: settings (each spec's ``quick_methods`` and ``quick_sbfs``). Sized so that M-Q-M's area ratio to
#: QL points the same way as the full run's wherever the full run's interval lies on one side of 1.

PAPER_METHODS = ("ql", "gpi", "sqb", "qm", "mqm")
NOISE_WIDTHS = (0.0, 0.002, 0.01, 0.05)
#: L1 shifts of the dynamics-shift spec: each seed's SBF dynamics moved by at most this much (``shift=EPS``).
SHIFTS = (0.0, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2)


@dataclass(frozen=True)
class Spec:
    """One artefact: its grid (:class:`Row` records) and the parts its report section is made
    of, in order (``report``: names of :data:`qmanip.experiments.report.PARTS`, which read the
    stored tables only)."""

    name: str
    title: str
    grid: tuple[Row, ...] = ()
    uses: tuple = ()           # other specs whose units this one reads (summary)
    report: tuple = ("curves", "paragraph")
    seeds_cap: int | None = None  # runtime: a few seeds are enough
    quick_methods: tuple | None = None  # --quick: only these of each row's methods (None: all)
    quick_sbfs: int | None = None       # --quick: only each row's first this many SBFs (None: all)

    def __post_init__(self):
        bad = [r for r in self.grid if not isinstance(r, Row)]
        if bad:
            raise TypeError(f"spec {self.name!r}: grid rows are qmanip.experiments.Row records, got {bad[0]!r}")
        object.__setattr__(self, "grid", tuple(self.grid))

    def units(self, seeds: int, quick: bool, fidelity: str = "paper") -> list[Unit]:
        """The spec's units at ``fidelity`` (rows with their own ``fidelities`` at those)."""
        n = min(seeds, self.seeds_cap) if self.seeds_cap else seeds
        out = []
        for row in self.grid:
            methods, sbfs = row.methods, row.sbfs
            if quick and self.quick_methods is not None:
                methods = tuple(m for m in methods if m in self.quick_methods)
            if quick and self.quick_sbfs is not None:
                sbfs = sbfs[:self.quick_sbfs]
            k = min(n, row.seeds) if row.seeds else n
            for fid in row.fidelities or (fidelity,):
                for sbf in sbfs:
                    for method in methods:
                        for options in row.options:
                            out += [Unit(row.kind, row.domain, sbf, method, options, s, quick, fid) for s in range(k)]
        for other in self.uses:
            out += SPECS[other].units(seeds, quick, fidelity)
        return sorted(set(out))

    @property
    def own_fidelities(self) -> tuple[str, ...] | None:
        """The fidelities the units carry when every row names its own (the run's fidelity then does
        not matter), else None."""
        if not self.grid or self.uses or any(row.fidelities is None for row in self.grid):
            return None
        return tuple(sorted({f for row in self.grid for f in row.fidelities}))


SPECS: dict[str, Spec] = {s.name: s for s in [
    Spec("gridworlds", "Convergence on the gridworlds (paper, Fig. 'simulation')", grid=(
        Row("learn", "dollar-euro", (1, 2, 3, 4), PAPER_METHODS),
        Row("learn", "race-track", (1, 3, 5, 7), PAPER_METHODS),
        Row("learn", "frozen-lake", (1, 2, 4), PAPER_METHODS),
    ), quick_methods=("ql", "mqm")),
    Spec("heatmaps", "Kept actions on Dollar-Euro, Q-M vs M-Q-M (paper, Fig. 'heatmaps')", grid=(
        Row("bounds", "dollar-euro", (1, 2, 3, 4), ("qm", "mqm")),
    ), report=("heatmaps",)),
    Spec("autogen", "Autogenerated MDPs, linear and cubic targets (paper, section 'Autogenerated')", grid=(
        Row("learn", "autogen-linear", (1, 3, 5), PAPER_METHODS),
        Row("learn", "autogen-cubic", (1, 3, 5), PAPER_METHODS),
    ), quick_methods=("ql", "mqm")),
    Spec("noise", "Noisy linear combination on the autogenerated MDP (paper, Fig. 'approx')", grid=(
        Row("learn", "autogen-linear", (1,), ("ql", "qm", "mqm"), tuple(UnitOptions(noise=w) for w in NOISE_WIDTHS)),
    ), report=("noise", "paragraph")),
    Spec("practice", "Practice mode: estimated lite model, rewards and Q-variants (paper, appendix)", grid=(
        Row("learn", "dollar-euro", (1, 2), ("ql", "mqm", "mqm-practice")),
        Row("learn", "race-track", (1, 3), ("ql", "mqm", "mqm-practice")),
        Row("learn", "frozen-lake", (1, 2), ("ql", "mqm", "mqm-practice")),
        Row("learn", "autogen-linear", (1, 3), ("ql", "mqm", "mqm-practice")),
    ), report=("curves", "paragraph", "practice"), quick_sbfs=1),
    Spec("runtime", "Running time of the bound computation (paper, Table 'running1')", grid=(
        Row("runtime", "dollar-euro", (1, 2, 4), ("mqm",)),
        Row("runtime", "race-track", (1, 3, 7), ("mqm",)),
        Row("runtime", "frozen-lake", (1, 2, 4), ("mqm",)),
        Row("runtime", "autogen-linear", (1, 3, 5), ("mqm",)),
        Row("runtime", "autogen-cubic", (1, 3, 5), ("mqm",)),
        Row("runtime", "autogen-linear", (1, 3, 5), ("mqm",), (UnitOptions(noise=0.01),)),
    ), report=("runtime",), seeds_cap=5),
    Spec("ours", "Beyond the paper: M-Q-M with clipping, tabular SFQL, signed weights", grid=(
        Row("learn", "dollar-euro", (2,), ("ql", "gpi", "sfql", "mqm", "mqm-clip")),
        Row("learn", "race-track", (3,), ("ql", "gpi", "sfql", "mqm", "mqm-clip")),
        Row("learn", "frozen-lake", (2,), ("ql", "gpi", "sfql", "mqm", "mqm-clip")),
        Row("learn", "autogen-linear", (3,), ("ql", "gpi", "sfql", "mqm", "mqm-clip")),
        # the authors' Dollar-Euro pays the learner its own reward: signed weights exist in the text only
        Row("learn", "dollar-euro", (1, 2), ("ql", "qm", "mqm", "mqm-clip"), (UnitOptions(signed=True),), ("paper",)),
    ), report=("curves", "paragraph", "table")),
    Spec("intervals", "Interval lite models: pruning and steps to threshold against SBF (beyond the paper)", grid=(
        Row("learn", "dollar-euro", (1, 2, 3, 4), ("ql", "mqm", "imqm", "imqm-practice")),
        Row("learn", "race-track", (1, 3, 5, 7), ("ql", "mqm", "imqm", "imqm-practice")),
        Row("learn", "frozen-lake", (1, 2, 4), ("ql", "mqm", "imqm", "imqm-practice")),
        Row("learn", "autogen-linear", (1, 3, 5), ("ql", "mqm", "imqm", "imqm-practice")),
    ), report=("sbf_lines", "intervals"), quick_sbfs=2),
    Spec("shift", "Beyond the paper: transfer across a change of dynamics (SBF dynamics moved by an L1 shift)",
         grid=tuple(Row(kind, d, sbfs, methods, tuple(UnitOptions(shift=e) for e in SHIFTS), ("paper",))
                    for d, sbfs in (("dollar-euro", (2, 3, 4)), ("race-track", (3,)), ("frozen-lake", (2, 4)),
                                    ("autogen-linear", (3,)))
                    for kind, methods in (("learn", ("ql", "mqm", "imqm-practice")), ("shift", ("mqm",)))),
         report=("shift_bounds", "shift_learning"), quick_sbfs=1),
    Spec("summary", "Steps to threshold, pruning and zero-shot over the paper's grid", uses=("gridworlds", "autogen"),
         report=("summary_table", "across")),
]}


def _departures_grid() -> tuple:
    """Each departure alone on every domain it touches, at each of the domain's SBF values: M-Q-M
    and QL, and the departed baseline (gpi, sqb) where the departure is a baseline's."""
    from qmanip.fidelity.labels import DEPARTURES, KEEPS_QL

    rows = []
    for name, dep in DEPARTURES.items():
        for d in dep.domains:
            methods = (() if name in KEEPS_QL else ("ql",)) + (dep.methods or ("mqm",))
            rows.append(Row("learn", d, PAPER_SBF[d], methods, fidelities=(f"paper+{name}",)))
            if name in KEEPS_QL:  # the baseline: QL of the paper's text
                rows.append(Row("learn", d, PAPER_SBF[d], ("ql",), fidelities=("paper",)))
    return tuple(rows)


#: The discount of each MO-Gymnasium environment of the ``mo`` spec (deep-sea-treasure: that of
#: its published front's usual use), and the corners a coverage set may examine (fruit-tree's six
#: objectives give its upper surface far more than that).
MO_GAMMA = {"deep-sea-treasure-v0": 0.99, "deep-sea-treasure-concave-v0": 0.99,
            "deep-sea-treasure-mirrored-v0": 0.99, "resource-gathering-v0": 0.95, "breakable-bottles-v0": 0.95,
            "fishwood-v0": 0.95, "fruit-tree-v0": 0.95}
MO_MAX_CORNERS = 60
#: The environments of the ``mo`` spec's learning study (``prefs`` units): those whose state is
#: small enough to learn on by table (four-room has 10^5-odd states) with at most four objectives
#: (fruit-tree's six give the preference start thousands of decompositions per bound).
PREFS_ENVS = ("deep-sea-treasure-v0", "resource-gathering-v0", "breakable-bottles-v0", "fishwood-v0")
#: The ``prefs`` units' budget: Q-learning steps and the steps between evaluations (the other
#: hyperparameters are :func:`qmanip.learning.hyperparameters`' generic defaults).
PREFS_HYPER = {"steps": 30_000, "eval_every": 100}
PREFS_METHODS = ("ql", "mqm", "mqm-solved")


def _mo_grid() -> tuple:
    """The ``mo`` spec's rows: the coverage set of every MO-Gymnasium environment of
    :data:`MO_GAMMA`, by qmanip, by plain OLS and (the ``morl`` extra installed) by morl-baselines'
    OLS; and the learning study of :data:`PREFS_ENVS` (``prefs`` units), its MO Q-learning with
    GPI included where morl-baselines is installed."""
    from qmanip.experiments.morl import available

    morl = available()
    ccs_methods = ("qmanip", "ols") + (("morl-ols",) if morl else ())
    learners = PREFS_METHODS + (("moql-gpi",) if morl else ())
    # fruit-tree's six objectives: morl-baselines' OLS solves a linear program (cvxpy) for every
    # corner of the surface at every step, and ran past 8 minutes without reaching 60 corners
    return (tuple(Row("ccs", env, (1,), ccs_methods if env != "fruit-tree-v0" else ("qmanip", "ols"),
                      fidelities=("paper",), seeds=1) for env in MO_GAMMA)
            + tuple(Row("prefs", env, (1,), learners, fidelities=("paper",)) for env in PREFS_ENVS))


#: The ``mo`` spec needs MO-Gymnasium (the ``mo`` extra): registered only where it is installed,
#: so that a plain install's ``qmanip reproduce`` runs every spec it lists.
if importlib.util.find_spec("mo_gymnasium") is not None:
    SPECS["mo"] = Spec("mo", "Beyond the paper: multi-objective reward adaptation, the convex coverage set "
                             "(MO-Gymnasium)", grid=_mo_grid(), report=("ccs_work", "prefs_learning"),
                        quick_methods=("qmanip", "ols", "ql", "mqm-solved"))

SPECS["departures"] = Spec(
    "departures", "Each departure of the authors' code from the text, switched on alone", grid=_departures_grid(),
    report=(), quick_sbfs=2)

#: Fidelities of ``qmanip reproduce --fidelity``.
FIDELITIES = {"paper": ("paper",), "reference": ("reference",), "both": ("paper", "reference")}


def register_spec(spec: Spec) -> Spec:
    """Add ``spec`` to :data:`SPECS` (``ValueError`` if its name is taken), so that ``qmanip
    reproduce`` and ``qmanip report`` know it; a plugin module calls this when it is imported
    (:mod:`qmanip.experiments.plugins`). Its rows may name any registered method."""
    if not isinstance(spec, Spec):
        raise TypeError(f"register_spec: expected a Spec, got {type(spec).__name__}")
    if spec.name in SPECS:
        raise ValueError(f"spec: {spec.name!r} is registered already")
    SPECS[spec.name] = spec
    return spec


def spec_names() -> list[str]:
    return list(SPECS)


def units_for(names, seeds: int, quick: bool, fidelities=("paper",)) -> list[Unit]:
    """The union of the units of the named specs at every fidelity (unknown names raise
    ``ValueError``); a spec whose units carry their own fidelity runs once."""
    out = set()
    for n in names:
        if n not in SPECS:
            raise ValueError(f"SPEC: unknown spec {n!r}; expected any of {', '.join(SPECS)}")
        for f in (fidelities[:1] if SPECS[n].own_fidelities is not None else fidelities):
            out |= set(SPECS[n].units(seeds, quick, f))
    return sorted(out)
