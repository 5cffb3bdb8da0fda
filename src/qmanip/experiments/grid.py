"""The experiments' records: a unit's options, a spec's grid row and a unit, typed.

A *unit* is one ``(kind, domain, sbf, method, options, seed, quick, fidelity)`` computation.
Its options are a :class:`UnitOptions`; the store and the report see them as one string, the
:attr:`UnitOptions.label` (``""``, ``"noise=0.05"``, ``"signed"``, ``"shift=0.05"``), which
:meth:`UnitOptions.parse` reads back: that pair is the only place the string is written or read.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import total_ordering

__all__ = ["UnitOptions", "Row", "Unit", "KINDS"]

#: What a unit computes: a learning curve and its metrics, per-state kept actions, the wall time
#: of the bound computation, the bounds of a target whose dynamics moved from the sources', or the
#: convex coverage set of a multi-objective environment and the work it took (its domain an
#: MO-Gymnasium id, its method ``qmanip``, ``ols`` or ``morl-ols``), or learning a new preference
#: of one (``prefs``: its method ``ql``, ``mqm``, ``mqm-solved`` or ``moql-gpi``).
KINDS = ("learn", "bounds", "runtime", "shift", "ccs", "prefs")


@total_ordering
@dataclass(frozen=True, eq=True)
class UnitOptions:
    """How a unit departs from its domain's defaults.

    - ``noise``: the domain's own combination plus a noise in ``[-noise, noise]`` (``noise=W``);
    - ``signed``: the domain's linear weights with alternating signs, ``+w1, -w2, +w3, ...``;
    - ``shift``: the target's dynamics moved by at most this L1 distance from the model the
      sources were solved in (``shift=EPS``; :func:`qmanip.learning.train.shifted_target`).

    At most one is set. Units order by :attr:`label`."""

    noise: float | None = None
    signed: bool = False
    shift: float | None = None

    def __post_init__(self):
        if sum((self.noise is not None, bool(self.signed), self.shift is not None)) > 1:
            raise ValueError(f"options: at most one of noise, signed and shift, got {self!r}")
        for name in ("noise", "shift"):
            v = getattr(self, name)
            if v is not None:
                if isinstance(v, bool) or not isinstance(v, (int, float)) or not v >= 0:
                    raise ValueError(f"options: {name} must be a number >= 0, got {v!r}")
                object.__setattr__(self, name, float(v))

    @property
    def label(self) -> str:
        """The options as the store writes them."""
        if self.noise is not None:
            return f"noise={self.noise}"
        if self.signed:
            return "signed"
        if self.shift is not None:
            return f"shift={self.shift}"
        return ""

    @classmethod
    def parse(cls, label: str) -> UnitOptions:
        """The options of a :attr:`label` (``ValueError`` naming it when it is none)."""
        if isinstance(label, UnitOptions):
            return label
        if not isinstance(label, str):
            raise ValueError(f"options: expected a label such as 'noise=0.01', got {label!r}")
        if label == "":
            return cls()
        if label == "signed":
            return cls(signed=True)
        name, sep, value = label.partition("=")
        if sep and name in ("noise", "shift"):
            try:
                return cls(**{name: float(value)})
            except ValueError:
                pass
        raise ValueError(f"options: unknown {label!r}; expected '', 'signed', 'noise=W' or 'shift=EPS'")

    def domain_overrides(self, domain: str) -> dict:
        """What these options change in ``domains.make(domain, ...)``: a combination for ``noise``
        and ``signed``; nothing for ``shift``, which changes the dynamics (:attr:`target_shift`)."""
        if self.noise is None and not self.signed:
            return {}
        from qmanip import domains
        from qmanip.model.combine import Linear, Noisy

        base = domains.make(domain).combination
        if self.noise is not None:
            return {"combination": Noisy(base, -self.noise, self.noise)}
        if not isinstance(base, Linear):
            raise ValueError(f"options: 'signed' needs a linear combination, {domain!r} has {base!r}")
        return {"combination": Linear([x * (-1) ** i for i, x in enumerate(base.weights)])}

    @property
    def target_shift(self) -> float | None:
        """The L1 dynamics shift, or None."""
        return self.shift

    def __lt__(self, other):
        if not isinstance(other, UnitOptions):
            return NotImplemented
        return self.label < other.label

    def __str__(self) -> str:
        return self.label


def _options(values) -> tuple[UnitOptions, ...]:
    return tuple(UnitOptions.parse(v) for v in values)


@dataclass(frozen=True)
class Row:
    """One row of a spec's grid: every combination of its ``sbfs``, ``methods`` and ``options``
    (labels are parsed: ``("", "noise=0.01")`` works) on ``domain``, as units of ``kind``. Its
    units run at the fidelity the run asks for, or at each of ``fidelities`` when given (the
    departures, and the signed weights that exist in the paper's text only); ``seeds`` caps the
    run's seeds for this row (a coverage set has no seed)."""

    kind: str
    domain: str
    sbfs: tuple[int, ...]
    methods: tuple[str, ...]
    options: tuple[UnitOptions, ...] = (UnitOptions(),)
    fidelities: tuple[str, ...] | None = None
    seeds: int | None = None

    def __post_init__(self):
        if self.kind not in KINDS:
            raise ValueError(f"grid row: kind {self.kind!r} is none of {', '.join(KINDS)}")
        object.__setattr__(self, "sbfs", tuple(int(s) for s in self.sbfs))
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "options", _options(self.options))
        if self.fidelities is not None:
            object.__setattr__(self, "fidelities", tuple(self.fidelities))


@dataclass(frozen=True, order=True)
class Unit:
    """One computation (module docstring); its result is one small table stored on its own."""

    kind: str
    domain: str
    sbf: int
    method: str
    options: UnitOptions = field(default_factory=UnitOptions)
    seed: int = 0
    quick: bool = False
    fidelity: str = "paper"

    def __post_init__(self):
        object.__setattr__(self, "options", UnitOptions.parse(self.options))

    @property
    def key(self) -> str:
        """File-safe identifier, unique per unit."""
        v = self.options.label.replace("=", "").replace(".", "p") or "base"
        f = self.fidelity.replace("+", "_")
        return (f"{self.kind}-{self.domain}-sbf{self.sbf}-{self.method}-{v}-{f}-s{self.seed:04d}"
                f"{'-quick' if self.quick else ''}")

    @property
    def group(self) -> tuple:
        """Units of one group differ only by seed and are computed together."""
        return (self.kind, self.domain, self.sbf, self.method, self.options, self.quick, self.fidelity)

    def columns(self) -> dict:
        """The unit's identifying columns in its stored table (options as their label)."""
        return {"kind": self.kind, "domain": self.domain, "sbf": self.sbf, "method": self.method,
                "options": self.options.label, "seed": self.seed, "quick": self.quick, "fidelity": self.fidelity}
