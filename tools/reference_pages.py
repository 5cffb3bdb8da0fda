"""Write the reference pages that come from the code itself: docs/api/cli.md (every command's
``--help``, as ``qmanip COMMAND --help`` prints it at a fixed width) and docs/api/index.md (every
name of ``qmanip.__all__`` with the first paragraph of its docstring, linked to its module's page).

Run:  python tools/reference_pages.py [--check]

``--check`` exits 1 if a page is not current (a test runs it).
"""

from __future__ import annotations

import io
import os
import sys
from contextlib import redirect_stdout
from pathlib import Path

DOCS = Path(__file__).resolve().parents[1] / "docs" / "api"

#: The groups of ``qmanip.__all__`` on the index page, in order (every public name in one).
GROUPS = {
    "Problems and combinations": ["Problem", "ProblemError", "Combination", "Linear", "Power", "Monotone", "Noisy",
                                  "combination_from_spec", "from_mo_gymnasium"],
    "Exact solutions": ["value_iteration", "q_star", "q_mu", "source_variants", "evaluate_policy", "greedy_policy",
                        "Solution", "QVariants", "TerminalValuesWarning"],
    "Bounds and pruning": ["qm_bounds", "mqm_bounds", "compute_bounds", "initial_bounds", "Bounds", "solve_preferences",
                           "Solved", "ccs", "CCS",
                           "ApproximateBoundsWarning", "prune", "Pruning", "action_mask", "zero_shot"],
    "Learning": ["learn", "LearnResult", "LEARN_METHODS"],
}


def _help(argv) -> str:
    from qmanip.cli.parser import build_parser

    buf = io.StringIO()
    with redirect_stdout(buf):
        try:
            build_parser(argv[0] if argv else None).parse_args(argv + ["--help"])
        except SystemExit:
            pass
    return buf.getvalue().rstrip()


def _summary(obj) -> str:
    """The first paragraph of ``obj``'s docstring, as Markdown on one line."""
    import re

    doc = " ".join((getattr(obj, "__doc__", None) or "").strip().split("\n\n")[0].split())
    doc = re.sub(r":(?:func|class|data|attr|meth|mod):`~?([^`]+)`", r"`\1`", doc).replace("``", "`")
    doc = doc.replace("|", "\\|")
    return doc if len(doc) <= 200 else doc[:197].rsplit(" ", 1)[0] + " ..."


def render_index() -> str:
    import qmanip as qm

    listed = {n for names in GROUPS.values() for n in names}
    missing = sorted(set(qm.__all__) - listed - {"__version__", "domains"})
    if missing:
        raise SystemExit(f"tools/reference_pages.py: put {', '.join(missing)} in a group of GROUPS")
    out = ["# `qmanip`: the public names", "",
           "`import qmanip as qm` gives every name below; each is documented on the page of the module it",
           "lives in, which its name links to (the package loads that module the first time one of its",
           "names is used). `qm.domains` is the package of built-in domains. This page is generated",
           "(`python tools/reference_pages.py`).", ""]
    for group, names in GROUPS.items():
        out += [f"## {group}", "", "| name | what it is |", "|---|---|"]
        for n in names:
            obj = getattr(qm, n)
            if n == "LEARN_METHODS":
                out.append(f"| `qm.{n}` | the built-in method names, in registry order: {', '.join(obj)} |")
            else:
                out.append(f"| [`qm.{n}`][qmanip.{qm._WHERE[n]}.{n}] | {_summary(obj)} |")
        out.append("")
    return "\n".join(out)


def render() -> str:
    from qmanip.cli.parser import _COMMANDS

    os.environ["COLUMNS"] = "100"   # argparse wraps at the terminal's width
    parts = ["# The command line", "",
             "`qmanip COMMAND --help` prints each of these; this page is generated from the same parser",
             "(`python tools/reference_pages.py`), so every option and default here is the code's.", "",
             "```text", _help([]), "```", ""]
    for name in _COMMANDS:
        parts += [f"## `qmanip {name}`", "", "```text", _help([name]), "```", ""]
    return "\n".join(parts)


def main(argv) -> int:
    pages = {DOCS / "cli.md": render(), DOCS / "index.md": render_index()}
    if "--check" in argv:
        stale = [p for p, text in pages.items() if not p.exists() or p.read_text() != text]
        for p in stale:
            print(f"{p}: not current; run python tools/reference_pages.py", file=sys.stderr)
        return 1 if stale else 0
    for p, text in pages.items():
        p.write_text(text)
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
