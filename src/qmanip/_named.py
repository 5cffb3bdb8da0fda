"""Parsing of named configurations with switches (``"paper"``, ``"reference"``,
``"paper+rewards+gamma"``), shared by domain variants and learning protocols."""

from __future__ import annotations


def from_spec(spec, cls, paper, reference, field: str):
    """``spec`` itself when it is a ``cls``; else ``paper`` or ``reference`` by the name before
    the first ``+``, with each following switch applied by ``with_switch``. ``field`` names the
    argument in errors."""
    if isinstance(spec, cls):
        return spec
    if not isinstance(spec, str) or not spec:
        raise ValueError(f"{field}: expected 'paper', 'reference' or 'paper+SWITCH...', got {spec!r}")
    head, *switches = spec.split("+")
    if head not in ("paper", "reference"):
        raise ValueError(f"{field}: expected 'paper' or 'reference' before any '+', got {head!r}")
    out = paper if head == "paper" else reference
    for s in switches:
        out = out.with_switch(s)
    return out
