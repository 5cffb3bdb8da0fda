"""The argument parser: ``qmanip COMMAND`` builds only that command's arguments, so that
``qmanip --help`` loads neither NumPy nor numba.
"""

from __future__ import annotations

import argparse

from qmanip._defaults import (
    BOUND_METHODS as METHODS, DEFAULT_TOL, DEFAULT_WIDTH, GRID_SIDE, GRID_SPACING, PAPER_SEEDS, QUICK_SEEDS
)
from qmanip._version import __version__
from qmanip.cli.commands import (
    cmd_bounds, cmd_demo, cmd_domains, cmd_learn, cmd_make, cmd_methods, cmd_report, cmd_reproduce, cmd_solve
)
from qmanip.cli.common import (
    PROGRESS_SLOTS, _discount, _int_at_least, _nonnegative, _positive, _preference_list, _sbf_or_base, _weights
)


class _OldSpelling(argparse.Action):
    """An option's spelling of 0.1, hidden from --help: stores its value under the new option's
    name and says so once on stderr (the old spelling goes in 0.3)."""

    def __init__(self, option_strings, dest, new: str, **kw):
        self.new = new
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        import sys

        print(f"qmanip: note: {option_string} is now {self.new} (the old spelling goes in 0.3)", file=sys.stderr)
        if self.nargs == 0:
            values = self.const
        if isinstance(getattr(namespace, self.dest, None), list) and not isinstance(values, list):
            values = [values]
        setattr(namespace, self.dest, values)
        typed = getattr(namespace, "typed_options", {})   # errors name the spelling the user typed
        typed[self.dest] = option_string
        namespace.typed_options = typed


def _old(group, old: str, new: str, dest: str, **kw) -> None:
    """``old``, a hidden alias of option ``new`` (dest ``dest``)."""
    group.add_argument(old, dest=dest, action=_OldSpelling, new=new, **kw)


def _progress_flag(p) -> None:
    p.add_argument("--no-progress", action="store_true",
                   help=f"no progress display (shown on stderr from {PROGRESS_SLOTS:,} slots up)")


def _domain_args(p, seed_help: str) -> None:
    """How a built-in domain is built: --sbf, --seed, --fidelity, --published."""
    p.add_argument("--sbf", type=_int_at_least(1), help="a built-in domain's stochastic branching factor "
                                                        "(default: its base dynamics)")
    # None, not the defaults: an explicit --seed 0 or --fidelity paper on a file is still refused
    p.add_argument("--seed", type=_int_at_least(0), default=None, help=seed_help)
    p.add_argument("--fidelity", choices=("paper", "reference"), default=None,
                   help="a built-in domain as the paper's text gives it (default) or as the authors' code builds it")
    _old(p, "--variant", "--fidelity", "fidelity", choices=("paper", "reference"))
    p.add_argument("--published", metavar="ROOT",
                   help="read the authors' stored MDP of run --seed (0..29) from ROOT, a clone of "
                        "kevin-jatin-vora/Reward-Adaptation-Via-QM (Frozen Lake: their folder 10 for every run)")


def _problem_args(p, out_help: str) -> None:
    """The arguments every command on a problem takes: a file or a built-in domain, the domain's
    options, --out, --tol, --json, --no-progress."""
    p.add_argument("problem", metavar="PROBLEM", help="a Problem file (.npz, from Problem.save or 'qmanip make'), a "
                                                      "built-in domain ('qmanip domains') or an MO-Gymnasium "
                                                      "environment (deep-sea-treasure-v0, ...; needs qmanip[mo])")
    _domain_args(p, "a built-in domain's seed, or with --published the authors' run folder (default 0)")
    p.add_argument("--weights", type=_weights, metavar="W1,W2,...",
                   help="the preference: the target reward is sum_i W_i R_i over the sources (an MO-Gymnasium "
                        "environment's objectives), replacing the problem's combination")
    p.add_argument("--gamma", type=_discount, default=None,
                   help="an MO-Gymnasium environment's discount (default 0.99)")
    p.add_argument("--out", metavar="FILE.npz", help=out_help)
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--tol", type=_positive, default=DEFAULT_TOL,
                   help="stop when a sweep changes the values by <= TOL (default %(default)g)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of text")
    _progress_flag(p)


def _add_solve(sub) -> None:
    p = sub.add_parser("solve", help=_SUMMARIES["solve"],
                       description="Value iteration on the true dynamics: the target's Q* and every source's "
                                   "Q* and Q^mu, with a proven sup-norm error bound.")
    _problem_args(p, "write q (S, A), q_star and q_mu (n, S, A), error")
    p.set_defaults(func=cmd_solve)


def _add_bounds(sub) -> None:
    p = sub.add_parser("bounds", help=_SUMMARIES["bounds"],
                       description="Sound upper and lower bounds of the target Q* from the lite model "
                                   "(Q-M) or from the sources' Q-variants (M-Q-M), then action pruning.")
    _problem_args(p, "write ub, lb, keep, iterations, margin, sound, policy")
    p.add_argument("--method", choices=METHODS, default="mqm",
                   help="bound operators: Q-M, M-Q-M, or their interval versions iqm/imqm (default %(default)s)")
    p.add_argument("--width", type=_nonnegative, default=None,
                   help=f"iqm/imqm: probability intervals [p - W, p + W] around the true probabilities (default {DEFAULT_WIDTH:g})")
    p.add_argument("--delta", type=_nonnegative, default=0.0,
                   help="prune a only if some a' has LB(s,a') - UB(s,a) > DELTA (default %(default)g: the margins are proven)")
    p.add_argument("--stop", choices=("auto", "decisions", "tolerance"), default="auto",
                   help="decisions: stop as soon as no prune decision at DELTA can change (same kept set, "
                        "wider margin); tolerance: iterate until a sweep changes <= TOL; auto: decisions from "
                        "2^16 slots up, tolerance below (default %(default)s)")
    p.add_argument("--solved", type=_preference_list, metavar="W;W;...",
                   help="preferences to solve first (each W1,W2,... like --weights, separated by ';'): M-Q-M's "
                        "start is then also bounded by their values (convexity in the weights) and their policies' "
                        "(generalised policy improvement)")
    _shift_args(p)
    p.set_defaults(func=cmd_bounds)


def _shift_args(p) -> None:
    group = p.add_argument_group("a change of dynamics (mqm only; docs/SHIFT.md)")
    group.add_argument("--source-problem", metavar="SOURCE.npz",
                       help="the Problem the sources were solved in (same states, actions, source rewards and "
                            "discount); PROBLEM is the target, and the shift is measured between the two unless "
                            "--shift is given")
    _old(group, "--sources", "--source-problem", "source_problem", metavar="SOURCE.npz")
    group.add_argument("--shift", type=_nonnegative, metavar="EPS",
                       help="an L1 distance the target's dynamics may lie from the sources' (without --source-problem: "
                            "PROBLEM's dynamics are the sources', and the bounds hold for every target within EPS of "
                            "them whose successors are in --support)")
    group.add_argument("--sweep", choices=("support", "ball"), default=None,
                       help="how M-Q-M sweeps the shifted target: 'support' (the default: its successors only) or "
                            "'ball' (every row within the shift of the sources' rows, reading the sources' "
                            "probabilities, never the target's: far more pruning on stochastic maps)")
    group.add_argument("--support", choices=("listed", "any"), default=None,
                       help="with --shift alone, where the target may move probability: 'listed' (the default: only "
                            "among the successors PROBLEM lists) or 'any' (to any state, a transition PROBLEM does not "
                            "list paying within the range of those it lists)")


def _add_domains(sub) -> None:
    p = sub.add_parser("domains", help=_SUMMARIES["domains"],
                       description="List the built-in domains with a one-line description each.")
    p.set_defaults(func=cmd_domains)


def _add_methods(sub) -> None:
    p = sub.add_parser("methods", help=_SUMMARIES["methods"],
                       description="List the learners of 'qmanip learn' and 'qmanip reproduce' (the method "
                                   "registry): name, where it comes from, what it does.")
    _plugins_arg(p)
    p.set_defaults(func=cmd_methods)


def _add_make(sub) -> None:
    p = sub.add_parser("make", help=_SUMMARIES["make"],
                       description="Build a built-in domain (optionally with the SBF procedure) and write it "
                                   "as a Problem file that 'qmanip solve' and 'qmanip bounds' read.")
    p.add_argument("domain", metavar="DOMAIN", help="a name from 'qmanip domains'")
    p.add_argument("--sbf", type=_int_at_least(1), help="stochastic branching factor (default: base dynamics)")
    p.add_argument("--sbf-mode", choices=("paper", "top", "reference"), default=None,
                   help="SBF rule: per state-action (the paper), top-k per state, or top-k per state in the "
                        "authors' tie order (default: the fidelity's)")
    p.add_argument("--fidelity", choices=("paper", "reference"), default="paper",
                   help="the paper's text (default) or the authors' code")
    _old(p, "--variant", "--fidelity", "fidelity", choices=("paper", "reference"))
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--seed", type=_int_at_least(0), default=0, help="seed (default %(default)s)")
    p.add_argument("--gamma", type=_positive, help="override the domain's discount")
    p.add_argument("--out", metavar="FILE.npz", help="output file (default DOMAIN-sbfN-seedN.npz)")
    group = p.add_argument_group("random domain only")
    group.add_argument("--states", type=_int_at_least(2), help="S")
    group.add_argument("--actions", type=_int_at_least(1), help="A")
    group.add_argument("--successors", type=_int_at_least(1), help="K, successors per state-action")
    group.add_argument("--terminals", type=_int_at_least(0), help="number of terminal states")
    group.add_argument("--n-sources", type=_int_at_least(1), help="number of source rewards")
    _old(group, "--sources", "--n-sources", "n_sources", type=_int_at_least(1))
    group = p.add_argument_group("grid domain only")
    group.add_argument("--side", type=_int_at_least(2), help=f"n: an n x n grid (n * n states; default {GRID_SIDE})")
    group.add_argument("--spacing", type=_int_at_least(2), help=f"reward cells every SPACING cells (default {GRID_SPACING}, or the side when smaller)")
    p.set_defaults(func=cmd_make)


def _fidelity_args(p) -> None:
    from qmanip.fidelity.labels import DEPARTURES

    p.add_argument("--fidelity", choices=("paper", "reference"), default="paper",
                   help="the paper's text (default) or the authors' code: domain, protocol and baselines")
    _old(p, "--variant", "--fidelity", "fidelity", choices=("paper", "reference"))
    p.add_argument("--departure", action="append", choices=list(DEPARTURES), metavar="NAME",
                   help="switch one of the authors' departures on (repeatable): " + ", ".join(DEPARTURES))


def _plugins_arg(p) -> None:
    p.add_argument("--plugins", metavar="MODULE[,MODULE]", action="append", default=[],
                   help="modules (names or .py files) that register your own methods and specs "
                        "(docs/PLUGINS.md); installed 'qmanip.plugins' entry points load by themselves")


def _harness_args(p, progress_help: str, func) -> None:
    """The experiment commands' last options (progress, plugins) and their function."""
    p.add_argument("--no-progress", action="store_true", help=progress_help)
    _plugins_arg(p)
    p.set_defaults(func=func)


def _add_learn(sub) -> None:
    from qmanip.learning.methods import names

    LEARN = names()

    p = sub.add_parser("learn", help=_SUMMARIES["learn"],
                       description="Run a learner over seeds (a new MDP per seed for built-in domains) and "
                                   "report steps to threshold against a baseline (default ql). "
                                   "'qmanip methods' lists the learners.")
    p.add_argument("target", metavar="DOMAIN", help="a built-in domain, a PROBLEM.npz file or an MO-Gymnasium "
                                                   "environment (deep-sea-treasure-v0, ...; needs qmanip[mo])")
    p.add_argument("--weights", type=_weights, metavar="W1,W2,...",
                   help="a Problem file's or an MO-Gymnasium environment's preference: the target reward is "
                        "sum_i W_i R_i over its sources (objectives)")
    p.add_argument("--gamma", type=_discount, default=None,
                   help="an MO-Gymnasium environment's discount (default 0.99)")
    p.add_argument("--solved", type=_preference_list, metavar="W;W;...",
                   help="mqm: preferences solved first on each seed's problem (as 'qmanip bounds --solved'); "
                        "their values and policies tighten the bounds the learner prunes with")
    p.add_argument("--method", choices=LEARN, default="mqm", help="learner (default %(default)s)")
    p.add_argument("--baseline", choices=LEARN, default="ql", help="compare with (default %(default)s)")
    p.add_argument("--sbf", type=_sbf_or_base,
                   help="stochastic branching factor, or 'base' for the base dynamics (default for a built-in "
                        "domain: each SBF of the paper's evaluation, one table row each; for a file: as it is)")
    p.add_argument("--seeds", type=_int_at_least(1), default=PAPER_SEEDS, help="number of seeds (default %(default)s)")
    p.add_argument("--seed", type=_int_at_least(0), default=0, help="first seed (default %(default)s)")
    p.add_argument("--steps", type=_int_at_least(1), help="training steps per seed (default: the domain's)")
    p.add_argument("--eval-every", type=_int_at_least(1), help="steps between evaluations (default: the domain's)")
    p.add_argument("--delta", type=_nonnegative, default=0.0, help="pruning threshold (default %(default)g)")
    _fidelity_args(p)
    p.add_argument("--published", metavar="ROOT",
                   help="learn on the authors' stored MDPs read from ROOT, a clone of "
                        "kevin-jatin-vora/Reward-Adaptation-Via-QM: seed s is their run folder s (0..29; Frozen Lake: "
                        "folder 10 for every seed, as their code does)")
    p.add_argument("--curves", metavar="FILE.parquet",
                   help="write every evaluation of both methods (method, seed, step, return, score) as Parquet")
    p.add_argument("--force", action="store_true", help="replace an existing --curves file")
    p.add_argument("--json", action="store_true",
                   help="print one JSON object instead of text (one line per SBF for the paper's SBF grid)")
    _shift_args(p)
    p.add_argument("--target-shift", type=_nonnegative, metavar="EPS",
                   help="a built-in domain's dynamics-shift experiment: each seed's target is its SBF dynamics moved by "
                        "at most EPS (L1), the sources solved in the unmoved ones (mqm uses them)")
    _old(p, "--shifted", "--target-shift", "target_shift", type=_nonnegative, metavar="EPS")
    _plugins_arg(p)
    p.set_defaults(func=cmd_learn)


def _add_reproduce(sub) -> None:
    from qmanip.experiments.runner import BACKENDS
    from qmanip.experiments.specs import spec_names

    p = sub.add_parser("reproduce", help=_SUMMARIES["reproduce"],
                       description="Compute every unit of the named specs (default: all) into a Parquet store. "
                                   "Finished units are kept, so a killed run resumes where it stopped. "
                                   f"Specs: {', '.join(spec_names())}.")
    p.add_argument("specs", nargs="*", metavar="SPEC", help="specs to run (default: all)")
    p.add_argument("--seeds", type=_int_at_least(1), help=f"seeds per setting (default {PAPER_SEEDS}, {QUICK_SEEDS} with --quick)")
    p.add_argument("--quick", action="store_true", help=f"{QUICK_SEEDS} seeds at the paper's step budgets, on fewer settings (M-Q-M and QL on the paper's "
                        "grid; the first SBFs of the larger grids)")
    p.add_argument("--workers", type=_int_at_least(1), help="parallel workers (default: one per core)")
    p.add_argument("--backend", choices=BACKENDS, default="loky", help="where units run (default %(default)s)")
    p.add_argument("--ray-address", metavar="ADDR", help="an existing Ray cluster (default: a local Ray)")
    p.add_argument("--fidelity", choices=("paper", "reference", "both"), default="paper",
                   help="run the specs on the paper's text (default), the authors' code, or both")
    _old(p, "--variant", "--fidelity", "fidelity", choices=("paper", "reference", "both"))
    p.add_argument("--published", metavar="ROOT",
                   help="with --fidelity reference or both: also run every spec under the authors' protocol on their "
                        "stored MDPs, read from ROOT, a clone of kevin-jatin-vora/Reward-Adaptation-Via-QM (the "
                        "report's 'published' column)")
    p.add_argument("--out", metavar="DIR", default="runs", help="result store (default %(default)s)")
    _harness_args(p, "no progress bar", cmd_reproduce)


def _add_report(sub) -> None:
    p = sub.add_parser("report", help=_SUMMARIES["report"],
                       description="Draw every figure and table from the stored results only (nothing is "
                                   "rerun) and write DIR/REPORT.md.")
    p.add_argument("dir", metavar="DIR", nargs="?", default="runs", help="result store (default %(default)s)")
    p.add_argument("--force", action="store_true", help="replace an existing REPORT.md and figures/")
    _harness_args(p, "no progress lines on stderr", cmd_report)


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help=_SUMMARIES["demo"],
                       description="Build a small built-in reward-adaptation problem (Dollar-Euro, SBF 2), "
                                   "compute Q-M and M-Q-M bounds, prune, and print a summary.")
    p.add_argument("--seed", type=_int_at_least(0), default=0, help="seed of the built-in problem (default %(default)s)")
    p.set_defaults(func=cmd_demo)


def _add_ccs(sub) -> None:
    from qmanip.cli.ccs import cmd_ccs

    p = sub.add_parser("ccs", help=_SUMMARIES["ccs"],
                       description="The convex coverage set of a multi-objective problem (its sources are the "
                                   "objectives): optimistic linear support whose corners are first tried with "
                                   "M-Q-M's bounds from the objectives and every preference solved so far (a corner "
                                   "they prove cannot improve is skipped, one they prove solved is only evaluated), "
                                   "and plain OLS with the same solver and EPS for comparison.")
    _problem_args(p, "write vectors (k, d), weights (k, d), policies (k, S)")
    p.add_argument("--eps", type=_nonnegative, default=1e-6,
                   help="stop when no corner can improve the set by more than EPS (default %(default)g)")
    p.add_argument("--max-corners", type=_int_at_least(1), default=10_000,
                   help="examine at most this many corner preferences (default %(default)s)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="two objectives: draw the set in objective space and, against the preference, its value "
                        "beside the bounds' proven envelope")
    p.add_argument("--no-compare", dest="compare", action="store_false",
                   help="skip plain OLS (run by default, for its work counts)")
    p.set_defaults(func=cmd_ccs)


_COMMANDS = {"solve": _add_solve, "bounds": _add_bounds, "ccs": _add_ccs, "domains": _add_domains,
             "methods": _add_methods, "make": _add_make, "learn": _add_learn, "reproduce": _add_reproduce,
             "report": _add_report, "demo": _add_demo}

#: One line per command for 'qmanip --help' (the commands' own parsers add the rest).
_SUMMARIES = {
    "solve": "exact Q* of the target and Q*, Q^mu of every source",
    "bounds": "Q-M or M-Q-M bounds of the target Q* and the pruned actions",
    "ccs": "the convex coverage set of a multi-objective problem, with fewer solves than OLS",
    "domains": "list the built-in domains",
    "methods": "list the learners",
    "make": "write a built-in domain as a Problem file",
    "learn": "learn the target with a method and compare with a baseline",
    "reproduce": "run the paper's evaluation (resumable) into a result store",
    "report": "write DIR/REPORT.md with figures and tables from a result store",
    "demo": "bounds and pruning on a small built-in problem",
}


def build_parser(command: str | None = "*") -> argparse.ArgumentParser:
    """The parser. ``command``: the one command whose arguments are built ("*": all of them;
    None: none, which is what 'qmanip --help' needs)."""
    parser = argparse.ArgumentParser(
        prog="qmanip",
        description="Reward adaptation by Q-Manipulation: sound bounds of a target Q* from source "
                    "behaviours and a lite model, action pruning, and learning on what is left.",
        epilog="Run 'qmanip COMMAND --help' for the options of a command.",
    )
    parser.add_argument("--version", action="version", version=f"qmanip {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, add in _COMMANDS.items():
        if command == "*" or name == command:
            add(sub)
        else:
            sub.add_parser(name, help=_SUMMARIES[name])
    return parser


def _command_of(argv) -> str | None:
    """The command named in ``argv`` (its first word not starting with '-'), if any."""
    return next((a for a in argv if not a.startswith("-")), None)
