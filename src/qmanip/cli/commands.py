"""The ``qmanip`` command line.

Every command validates its inputs before any work starts; a bad file or option exits
with status 2 and one line on stderr naming the problem.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import warnings
from pathlib import Path

from qmanip._defaults import BOUND_METHODS as METHODS, DEFAULT_TOL
from qmanip._version import __version__
from qmanip.errors import ProblemError, StoreError

# Each command imports what it uses when it runs, and 'qmanip COMMAND' builds only that
# command's arguments: 'qmanip --help' loads neither NumPy nor numba.

EXIT_USAGE = 2

#: ``solve`` and ``bounds`` show a sweep progress bar from this many slots up (a few seconds of work).
PROGRESS_SLOTS = 10_000_000


class UsageError(Exception):
    """A bad command-line input (exit status 2)."""


class _SweepBar:
    """A rich progress display (on stderr) for long value iterations and bound sweeps: one
    line per stage with its sweeps, last change and elapsed time. Used as
    ``progress(stage, sweeps, change)``; does nothing unless enabled."""

    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.tasks: dict[str, int] = {}
        self.p = None

    def __enter__(self):
        if self.enabled:
            from rich.console import Console
            from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

            self.p = Progress(SpinnerColumn(), TextColumn("{task.description}"),
                              TextColumn("sweep {task.fields[sweeps]:>6}  change {task.fields[change]:.2e}"),
                              TimeElapsedColumn(), console=Console(stderr=True))
            self.p.start()
        return self

    def __call__(self, stage: str, sweeps: int, change: float) -> None:
        if self.p is None:
            return
        if stage not in self.tasks:
            if self.tasks:  # the previous stage is done: freeze its clock
                self.p.stop_task(list(self.tasks.values())[-1])
            self.tasks[stage] = self.p.add_task(stage, total=None, sweeps=0, change=float("inf"))
        self.p.update(self.tasks[stage], sweeps=sweeps, change=change)

    def __exit__(self, *exc):
        if self.p is not None:
            self.p.stop()
        return False

    @property
    def callback(self):
        return self if self.enabled else None


def _bar(args, problem) -> _SweepBar:
    return _SweepBar(not args.no_progress and problem.next_state.size >= PROGRESS_SLOTS)


def _check_out(path: str, force: bool, suffix: str, flag: str = "--out") -> Path:
    """Refuse an output path whose folder is missing, or that exists (unless ``force``)."""
    out = Path(path)
    if not out.parent.exists():
        raise UsageError(f"{flag}: folder {out.parent} does not exist")
    if out.is_dir():
        raise UsageError(f"{flag}: {out} is a folder")
    if out.exists() and not force:
        raise UsageError(f"{flag}: {out} exists; pass --force to replace it")
    if out.suffix != suffix:
        raise UsageError(f"{flag}: expected a {suffix} file name, got {out.name!r}")
    return out


def _write_npz(path: str, force: bool, **arrays) -> None:
    """Write ``arrays`` to ``path`` atomically (temporary file in the same folder, then rename), and
    exclusively unless ``force``: a file that appeared while the command ran is never replaced."""
    import numpy as np

    from qmanip._atomic import atomic_write

    out = Path(path)

    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)

    atomic_write(out, write, replace=force)


def _positive(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(x) and x > 0):
        raise argparse.ArgumentTypeError(f"expected a finite number > 0, got {text!r}")
    return x


def _nonnegative(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(x) and x >= 0):
        raise argparse.ArgumentTypeError(f"expected a finite number >= 0, got {text!r}")
    return x


def _sbf_or_base(text: str):
    """``--sbf``: an integer >= 1, or ``base`` for the base dynamics (``"base"``)."""
    if text.strip().lower() == "base":
        return "base"
    return _int_at_least(1)(text)


def _int_at_least(lo: int):
    def parse(text: str) -> int:
        try:
            x = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if x < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {text!r}")
        return x
    return parse


# ---------------------------------------------------------------------------------------
def _twin(problem):
    """A 2-state problem whose arrays have ``problem``'s types, so that running a computation on it
    loads (from numba's cache) exactly the compiled kernels the same computation on ``problem`` uses."""
    import numpy as np

    from qmanip.model.problem import Problem

    n = problem.n_sources
    return Problem(next_state=np.zeros((2, 1, 1), dtype=problem.next_state.dtype), prob=np.ones((2, 1, 1)),
                   source_rewards=np.zeros((n, 2, 1, 1)), terminal=np.array([False, True]),
                   initial=np.array([1.0, 0.0]), gamma=problem.gamma, combination=problem.combination,
                   max_steps=problem.max_steps, name="twin")


def _load_kernels(run, problem) -> float:
    """Seconds spent loading the compiled kernels ``run(problem)`` needs (numba's one-time cost
    per process, reported apart from the computation), by running it on :func:`_twin`."""
    import time

    from qmanip.errors import ApproximateBoundsWarning

    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ApproximateBoundsWarning)
        run(_twin(problem))
    return time.perf_counter() - t


def _is_domain(target: str) -> bool:
    from qmanip import domains

    return target in domains.names()


def _domain_flags(args) -> list[str]:
    """The domain options given on the command line (they need a built-in domain, not a file)."""
    given = [("--sbf", args.sbf is not None), ("--seed", args.seed is not None), ("--variant", args.variant is not None),
             ("--published", args.published is not None)]
    return [flag for flag, on in given if on]


def _task(args):
    """The :class:`~qmanip.domains.Task` a solve or bounds command works on: a Problem file as it is,
    or a built-in domain built from --sbf, --seed and --variant (or read with --published)."""
    from qmanip import domains
    from qmanip.model.problem import Problem

    if _is_domain(args.problem):
        if args.published is not None:
            if args.sbf is None:
                raise UsageError(f"--sbf: the authors' runs are stored per SBF "
                                 f"({', '.join(map(str, domains.authors.DOMAINS.get(args.problem, ('?',))[1]))}); "
                                 f"give one")
            return domains.published(args.published, args.problem, args.seed or 0, args.sbf)
        return domains.task(args.problem, sbf=args.sbf, seed=args.seed or 0, variant=args.variant or "paper")
    flags = _domain_flags(args)
    if flags:
        raise UsageError(f"{flags[0]}: only for a built-in domain ('qmanip domains'); {args.problem} is used as it is")
    if not args.problem.endswith(".npz") and not Path(args.problem).exists():
        raise UsageError(f"PROBLEM: {args.problem!r} is neither a built-in domain ('qmanip domains') nor a file")
    p = Problem.load(args.problem)
    return domains.Task(p, p, domains.PAPER)


def _print_task_note(task) -> None:
    """Say on stderr where a built-in task's problem came from, and when the learner meets another."""
    if task.note:
        print(f"qmanip: note: {task.note}", file=sys.stderr)
    if not task.consistent:
        print(f"qmanip: note: the learner of this variant meets another problem ({task.describe()}); these are the "
              f"bounds' problem's numbers", file=sys.stderr)


def cmd_solve(args) -> int:
    import time

    import numpy as np

    if args.out:
        _check_out(args.out, args.force, ".npz")
    task = _task(args)   # before the kernels are imported: a hostile file fails in a small process
    from qmanip.solve.solvers import source_variants, value_iteration

    _print_task_note(task)
    problem = task.problem
    load = _load_kernels(lambda p: (value_iteration(p, tol=args.tol), source_variants(p, tol=args.tol)), problem)
    t0 = time.perf_counter()
    with _bar(args, problem) as bar:
        target = value_iteration(problem, tol=args.tol, progress=bar.callback)
        var = source_variants(problem, tol=args.tol, progress=bar.callback)
    seconds = time.perf_counter() - t0
    error = max(target.error, float(var.error_star.max()), float(var.error_mu.max()))
    if args.out:
        _write_npz(args.out, args.force, q=target.q, q_star=var.q_star, q_mu=var.q_mu, error=np.float64(error),
                   error_target=np.float64(target.error), sweeps=np.int64(target.sweeps))
    summary = {"problem": problem.name, "states": problem.S, "actions": problem.A,
               "sources": problem.n_sources, "sweeps": target.sweeps, "error": error,
               "start_value": float(problem.initial @ target.v), "seconds": seconds, "load_seconds": load,
               "out": args.out}
    if args.json:
        print(_json(summary))
    else:
        print(f"{problem.name}: S={problem.S} A={problem.A} K={problem.K} sources={problem.n_sources}")
        print(f"target Q* in {target.sweeps} sweeps, proven error <= {error:.3g}; "
              f"value at the start {summary['start_value']:.6g}")
        if args.out:
            print(f"wrote q, q_star, q_mu, error to {args.out}")
    return 0


def _json(obj) -> str:
    """Strict JSON (RFC 8259): a non-finite float, which JSON cannot hold, is written as null."""
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(obj), allow_nan=False)


def _bounds_summary(problem, b, pr) -> dict:
    out = {"problem": problem.name, "method": b.method, "states": problem.S, "actions": problem.A,
           "kept": pr.kept, "total": pr.total, "pruned_fraction": pr.pruned_fraction,
           "zero_shot": pr.zero_shot, "zero_shot_epsilon": pr.zero_shot_epsilon, "value_scale": pr.value_scale,
           "bounds_meet": pr.bounds_meet, "iterations": b.iterations, "residual": b.residual,
           "margin": b.margin, "sound": b.sound, "seconds": b.seconds, "delta": pr.delta}
    if b.shift is not None:
        out.update(shift=b.shift, shift_margin=b.shift_margin)
    return out


def _source_problem(args):
    """The ``--sources`` Problem file, read (like every input) before the kernels are imported."""
    if getattr(args, "sources", None) is None:
        return None
    from qmanip.model.problem import Problem

    return Problem.load(args.sources)


def _shift_kw(args, problem, source=None) -> dict:
    """``--sources``/``--shift`` as keywords of :func:`qmanip.mqm_bounds` (checked against ``problem``)."""
    if getattr(args, "sources", None) is None and getattr(args, "shift", None) is None:
        return {}
    if args.method != "mqm":
        raise UsageError(f"--sources/--shift: a change of dynamics widens M-Q-M's start; --method {args.method} "
                         f"has no sources to widen (use --method mqm)")
    from qmanip.bounds.shift import check_pair

    kw = {"shift": args.shift}
    if args.sources is not None:
        src = _source_problem(args) if source is None else source
        check_pair(src, problem)
        kw["source_problem"] = src
    return kw


def cmd_bounds(args) -> int:
    import numpy as np

    if args.out:
        _check_out(args.out, args.force, ".npz")
    task = _task(args)   # before the kernels are imported: a hostile file fails in a small process
    source = _source_problem(args)
    from qmanip.bounds.front import compute_bounds
    from qmanip.errors import ApproximateBoundsWarning
    from qmanip.bounds.pruning import prune

    _print_task_note(task)
    problem = task.problem
    interval = args.method in ("iqm", "imqm")
    if args.width is not None and not interval:
        raise UsageError("--width: only for the interval methods iqm and imqm")
    if args.width is not None and args.width >= 1.0:
        raise UsageError(f"--width: {args.width:g} widens every probability to [0, 1], which leaves only the "
                         f"support (the lite model): that is --method {'qm' if args.method == 'iqm' else 'mqm'}; "
                         f"give a width below 1")
    width = 0.05 if args.width is None else args.width

    def intervals_of(p):  # the interval model the method needs (none for qm, mqm)
        if not interval:
            return {}
        from qmanip.bounds.intervals import IntervalModel

        return {"intervals": IntervalModel.widened(p, width)}
    kw = intervals_of(problem)
    shift_kw = _shift_kw(args, problem, source)
    kw.update(shift_kw)
    load = _load_kernels(lambda p: prune(p, compute_bounds(p, args.method, tol=args.tol, stop=args.stop,
                                                           delta=args.delta, **intervals_of(p),
                                                           **({"shift": 0.0} if shift_kw else {}))), problem)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ApproximateBoundsWarning)
        with _bar(args, problem) as bar:
            b = compute_bounds(problem, args.method, tol=args.tol, progress=bar.callback, stop=args.stop,
                               delta=args.delta, **kw)
    for w in caught:
        print(f"qmanip: warning: {w.message}", file=sys.stderr)
    pr = prune(problem, b, args.delta)
    if args.out:
        _write_npz(args.out, args.force, ub=b.ub, lb=b.lb, keep=pr.keep, iterations=np.int64(b.iterations),
                   margin=np.float64(b.margin), sound=np.bool_(b.sound), residual=np.float64(b.residual),
                   seconds=np.float64(b.seconds), policy=pr.policy, zero_shot=np.bool_(pr.zero_shot),
                   zero_shot_epsilon=np.float64(pr.zero_shot_epsilon),
                   bounds_meet=np.bool_(pr.bounds_meet),
                   method=np.array(b.method), delta=np.float64(pr.delta),
                   **({"shift": np.float64(b.shift), "shift_margin": np.float64(b.shift_margin)}
                      if b.shift is not None else {}))
    summary = {**_bounds_summary(problem, b, pr), "load_seconds": load}
    if args.json:
        print(_json(summary))
    else:
        print(_format_bounds(problem, b, pr))
        if args.out:
            print(f"wrote ub, lb, keep, iterations, margin, sound to {args.out}")
    return 0


def _format_bounds(problem, b, pr) -> str:
    name = {"qm": "Q-M", "mqm": "M-Q-M", "iqm": "interval Q-M", "imqm": "interval M-Q-M"}[b.method]
    lines = [
        f"{name} on {problem.name} (S={problem.S}, A={problem.A}, K={problem.K}, gamma={problem.gamma})",
        f"  {b.iterations} sweeps in {b.seconds:.3f} s, last change {b.residual:.2g}, margin {b.margin:.2g}, "
        f"{'sound' if b.sound else 'NOT proven sound'}",
        f"  kept {pr.kept} of {pr.total} actions ({100 * pr.pruned_fraction:.1f}% pruned)",
        "  zero-shot: " + _zero_shot_text(b, pr),
    ]
    if b.shift is not None:
        lines.insert(2, f"  dynamics shift: up to {b.shift:.3g} (L1); the sources' start widened by up to "
                        f"{b.shift_margin:.3g}")
    return "\n".join(lines)


def _zero_shot_text(b, pr) -> str:
    """The zero-shot line: a claim always with its epsilon; meeting bounds that prove too little are 'unproven'."""
    from qmanip.bounds.pruning import ZERO_SHOT_RELATIVE

    eps = f"epsilon = {pr.zero_shot_epsilon:.3g}, value range {pr.value_scale:.3g}"
    if pr.zero_shot:
        return f"yes, the greedy policy of the bounds is within epsilon of optimal ({eps})"
    if not pr.bounds_meet:
        return "no"
    if not b.sound:
        return f"unproven: the bounds meet, but they are not proven sound ({eps})"
    return (f"unproven: the bounds meet only within {eps}, more than {ZERO_SHOT_RELATIVE:g} of the range "
            f"(a smaller --tol may prove it; a discount close to 1 may not)")


def cmd_demo(args) -> int:
    from qmanip.bounds.front import compute_bounds
    from qmanip.domains import demo_problem
    from qmanip.bounds.pruning import prune
    from qmanip.solve.solvers import value_iteration

    problem = demo_problem(seed=args.seed)
    print(f"qmanip {__version__} demo: {problem.name}, S={problem.S} states, A={problem.A} actions, "
          f"{problem.n_sources} sources, target {problem.combination.to_dict()}")
    opt = value_iteration(problem)
    print(f"  (for reference, exact Q* of the target: start value {problem.initial @ opt.v:.4f})")
    for method in ("qm", "mqm"):
        b = compute_bounds(problem, method)
        pr = prune(problem, b)
        contains = bool((b.ub >= opt.q - opt.error).all() and (b.lb <= opt.q + opt.error).all())
        print(_format_bounds(problem, b, pr))
        print(f"  bounds contain the exact Q*: {'yes' if contains else 'NO'}")
    return 0


def cmd_domains(args) -> int:
    from qmanip import domains

    width = max(len(n) for n in domains.names())
    for name in domains.names():
        sbf = domains.PAPER_SBF.get(name)
        extra = f"  [paper SBF {', '.join(map(str, sbf))}]" if sbf else ""
        print(f"{name:<{width}}  {domains.describe(name)}{extra}")
    return 0


def cmd_methods(args) -> int:
    from qmanip.learning.methods import REGISTRY

    width = max(len(n) for n in REGISTRY)
    for m in REGISTRY.values():
        print(f"{m.name:<{width}}  [{m.section}] {m.title}")
    return 0


def cmd_make(args) -> int:
    from qmanip import domains

    if args.domain not in domains.names():
        raise UsageError(f"DOMAIN: unknown domain {args.domain!r}; run 'qmanip domains' for the list")
    sizes = {k: getattr(args, k) for k in ("states", "actions", "successors", "terminals", "sources")
             if getattr(args, k) is not None}
    if sizes and args.domain != "random":
        raise UsageError(f"--{next(iter(sizes))}: only for the 'random' domain")
    names = {"states": "S", "actions": "A", "successors": "K", "terminals": "terminals", "sources": "sources"}
    kw = {names[k]: v for k, v in sizes.items()}
    grid = {k: getattr(args, k) for k in ("side", "spacing") if getattr(args, k) is not None}
    if grid and args.domain != "grid":
        raise UsageError(f"--{next(iter(grid))}: only for the 'grid' domain")
    if "side" in grid:
        kw["n"] = grid["side"]
    if "spacing" in grid:
        if grid["spacing"] > kw.get("n", 100):
            raise UsageError(f"--spacing: {grid['spacing']} is larger than the grid's side {kw.get('n', 100)}")
        kw["spacing"] = grid["spacing"]
    if args.gamma is not None:
        kw["gamma"] = args.gamma
    sbf = f"-sbf{args.sbf}" if args.sbf is not None else "-base" if args.domain in domains.PAPER_SBF else ""
    out = _check_out(args.out or f"{args.domain}{sbf}-seed{args.seed}.npz", args.force, ".npz")
    t = domains.task(args.domain, sbf=args.sbf, seed=args.seed, sbf_mode=args.sbf_mode, variant=args.variant, **kw)
    t.problem.save(out, replace=args.force)
    print(f"wrote {t.problem!r} to {out}")
    if not t.consistent:
        print(f"note: in this variant the learner meets another problem ({t.describe()}); the file holds the one "
              f"the bounds read (qmanip.domains.task gives both)")
    return 0


def _fidelity_args(args):
    """``(variant, protocol)`` labels from --variant and --departure."""
    label = "+".join([args.variant] + list(args.departure or []))
    from qmanip.fidelity.labels import fidelity

    return fidelity(label)


def _default_steps(target):
    """The step budget ``learn`` uses for ``target`` without --steps (a domain's, or the default)."""
    from qmanip.learning import hyperparameters

    return hyperparameters(target if isinstance(target, str) else target.name).steps


def cmd_learn(args) -> int:
    from qmanip import domains
    from qmanip.learning import learn
    from qmanip.model.problem import Problem
    from qmanip.learning.compare import compare
    from qmanip.learning.stats import fmt_range, fmt_steps

    if args.target.endswith(".npz"):
        target = Problem.load(args.target)
    elif args.target in domains.names():
        target = args.target
    else:
        raise UsageError(f"DOMAIN: {args.target!r} is neither a domain ('qmanip domains') nor a .npz Problem file")
    variant, protocol = _fidelity_args(args)
    if args.published is not None:
        from qmanip.fidelity.variants import SWITCHES

        if not isinstance(target, str):
            raise UsageError("--published: reads the authors' stored runs of a built-in domain, not a Problem file")
        fixed = [d for d in args.departure or [] if d in SWITCHES]
        if fixed:
            raise UsageError(f"--departure {fixed[0]}: the published MDPs are the authors' own; only the protocol's "
                             f"departures apply to them")
    if args.curves:
        _check_out(args.curves, args.force, ".parquet", flag="--curves")
    if not isinstance(target, str) and args.sbf is not None:
        most = int((target.prob > 0).sum(axis=2).max())
        if args.sbf >= most:
            raise UsageError(f"--sbf: {args.target} has at most {most} successor(s) per pair already, so SBF "
                             f"{args.sbf} would keep them all; --sbf draws 1..SBF successors from a base model")
        print(f"qmanip: note: --sbf {args.sbf} keeps 1..{args.sbf} of the up to {most} successors of each pair of "
              f"{args.target}, drawn per seed", file=sys.stderr)
    hyper = {k: v for k, v in (("steps", args.steps), ("eval_every", args.eval_every)) if v is not None}
    if args.eval_every is not None:
        steps = args.steps if args.steps is not None else _default_steps(target)
        if steps is not None and args.eval_every > steps:
            raise UsageError(f"--eval-every: {args.eval_every} is more than the {steps} steps of "
                             f"{'--steps' if args.steps is not None else 'the default budget'}; no evaluation "
                             f"would run after the start")
    seeds = range(args.seed, args.seed + args.seeds)
    if args.sbf is None and isinstance(target, str) and target in domains.PAPER_SBF:
        if args.published is not None:
            raise UsageError(f"--sbf: the authors' runs are stored per SBF "
                             f"({', '.join(map(str, domains.authors.DOMAINS[target][1]))}); give one")
        if args.curves:
            raise UsageError("--curves: for one setting; give --sbf N (or --sbf base)")
        if args.sources is not None or args.shift is not None:
            raise UsageError("--sources/--shift: the target is a PROBLEM.npz file here (for a built-in domain use "
                             "--shifted EPS)")
        return _learn_sbf_grid(args, target, seeds, variant, protocol, hyper)
    if args.sbf == "base":
        args.sbf = None
    kw = dict(sbf=args.sbf, variant=variant, protocol=protocol, published=args.published, **hyper)
    shift_kw = {}
    if args.sources is not None or args.shift is not None:
        if isinstance(target, str):
            raise UsageError("--sources/--shift: the target is a PROBLEM.npz file here (for a built-in domain use "
                             "--shifted EPS)")
        shift_kw = _shift_kw(argparse.Namespace(method="mqm", sources=args.sources, shift=args.shift), target)
    if args.shifted is not None:
        if not isinstance(target, str):
            raise UsageError("--shifted: moves a built-in domain's dynamics; for a file give --sources or --shift")
        kw["shifted"] = args.shifted
    res = learn(target, args.method, seeds=seeds, delta=args.delta, **kw, **shift_kw)
    base = res if args.method == args.baseline else learn(target, args.baseline, seeds=seeds, **kw)
    summary = compare(res, base)
    if args.curves:
        _write_curves(args.curves, args.force, res, base)
        summary["curves"] = args.curves
    if args.json:
        print(_json(summary))
        return 0
    ours_ci, base_ci = summary["steps_to_threshold_ci"], summary["baseline_steps_to_threshold_ci"]
    nan = lambda x: float("inf") if x is None else x  # noqa: E731
    print(f"{args.method} on {res.domain} (SBF {args.sbf or 'base'}, {args.seeds} seeds, {res.hyper.steps} steps each; "
          f"variant {res.variant}, protocol {res.protocol})")
    print(f"  steps to threshold, median: {fmt_steps(nan(summary['steps_to_threshold']))} "
          f"(95% CI {fmt_range(nan(ours_ci[0]), nan(ours_ci[1]))}), "
          f"{summary['censored']} of {args.seeds} seeds never reached it")
    print(f"  {args.baseline}: {fmt_steps(nan(summary['baseline_steps_to_threshold']))} "
          f"(95% CI {fmt_range(nan(base_ci[0]), nan(base_ci[1]))}), {summary['baseline_censored']} never reached it")
    if summary["area_ratio"] is not None:
        lo, hi = summary["area_ratio_ci"]
        ci = "" if lo is None else f" (95% CI {lo:.2f} to {hi:.2f})"
        print(f"  area deficit: {summary['area_deficit']:,.0f} steps vs {summary['baseline_area_deficit']:,.0f}; "
              f"ratio to {args.baseline} {summary['area_ratio']:.2f}{ci}")
    print(f"  pruned {100 * summary['pruned_fraction']:.1f}% of actions; zero-shot (proven) in "
          f"{100 * summary['zero_shot']:.0f}% of seeds; final score {summary['final_score']:.3f}")
    if summary["zero_shot_unproven"] > 0:
        print(f"  the bounds met without a proof of optimality in {100 * summary['zero_shot_unproven']:.0f}% of seeds")
    if not summary["bounds_match_learner"]:
        print("  note: the bounds were computed on another problem than the learner meets (the variant's rewards "
              "or gamma differ); its pruning is not proven sound for the learner")
    if res.note:
        print(f"  note: {res.note}")
    print(f"  {summary['seconds']:.2f} s")
    return 0


def _learn_sbf_grid(args, domain, seeds, variant, protocol, hyper) -> int:
    """``qmanip learn DOMAIN`` without --sbf: the method against the baseline at each SBF of the
    paper's evaluation (the base dynamics prune nothing there), as one table."""
    from qmanip import domains
    from qmanip.learning import learn
    from qmanip.learning.compare import compare
    from qmanip.learning.stats import fmt_range, fmt_steps

    rows = []
    for sbf in domains.PAPER_SBF[domain]:
        kw = dict(sbf=sbf, variant=variant, protocol=protocol, **hyper)
        if getattr(args, "shifted", None) is not None:
            kw["shifted"] = args.shifted
        res = learn(domain, args.method, seeds=seeds, delta=args.delta, **kw)
        base = res if args.method == args.baseline else learn(domain, args.baseline, seeds=seeds, **kw)
        rows.append(compare(res, base))
        if args.json:
            print(_json(rows[-1]), flush=True)
    if args.json:
        return 0
    inf = lambda x: float("inf") if x is None else x  # noqa: E731
    first = rows[0]
    print(f"{args.method} against {args.baseline} on {domain} at the paper's SBFs ({len(seeds)} seeds each, "
          f"{first['budget']:,} steps; variant {first['variant']}, protocol {first['protocol']})")
    head = f"  {'SBF':>3}  {'pruned':>6}  {args.method + ' steps (95% CI)':<30}  {args.baseline + ' steps (95% CI)':<30}  " \
           f"area ratio (95% CI)"
    print(head)
    for r in rows:
        ours_ci, base_ci = r["steps_to_threshold_ci"], r["baseline_steps_to_threshold_ci"]
        mine = f"{fmt_steps(inf(r['steps_to_threshold']))} ({fmt_range(inf(ours_ci[0]), inf(ours_ci[1]))})"
        theirs = f"{fmt_steps(inf(r['baseline_steps_to_threshold']))} ({fmt_range(inf(base_ci[0]), inf(base_ci[1]))})"
        lo, hi = r["area_ratio_ci"]
        area = "n/a" if r["area_ratio"] is None else \
            f"{r['area_ratio']:.2f}" + ("" if lo is None else f" ({lo:.2f} to {hi:.2f})")
        print(f"  {r['sbf']:>3}  {100 * r['pruned_fraction']:>5.1f}%  {mine:<30}  {theirs:<30}  {area}")
    print(f"  steps: median first step from which the score stays >= 0.99 (not reached: a seed that never does); "
          f"area ratio < 1: {args.method} loses fewer steps than {args.baseline}")
    print(f"  --sbf N shows one setting in detail; --sbf base runs the base dynamics (every successor kept), where "
          f"the bounds prune nothing")
    print(f"  {sum(r['seconds'] for r in rows):.1f} s")
    return 0


def _write_curves(path: str, force: bool, *results) -> None:
    import pandas as pd

    tables = [r.curve_table() for r in dict.fromkeys(results)]
    df = pd.concat(tables, ignore_index=True)
    df.insert(0, "domain", results[0].domain)
    df.insert(1, "variant", results[0].variant)
    df.insert(2, "protocol", results[0].protocol)
    from qmanip._atomic import atomic_write

    atomic_write(Path(path), lambda tmp: df.to_parquet(tmp, index=False), replace=force)


def cmd_reproduce(args) -> int:
    from qmanip.experiments.runner import reproduce
    from qmanip.experiments.specs import FIDELITIES, QUICK_SEEDS, spec_names

    specs = args.specs or spec_names()
    unknown = [s for s in specs if s not in spec_names()]
    if unknown:
        raise UsageError(f"SPEC: unknown spec {unknown[0]!r}; expected any of {', '.join(spec_names())}")
    seeds = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else 30)
    fidelities = FIDELITIES[args.fidelity]
    if args.published is not None:
        if "reference" not in fidelities:
            raise UsageError("--published: the published MDPs run under the authors' protocol; give --fidelity "
                             "reference or both")
        fidelities = fidelities + ("published",)
    res = reproduce(specs, seeds=seeds, quick=args.quick, workers=args.workers, backend=args.backend,
                    ray_address=args.ray_address, out=args.out, progress=not args.no_progress,
                    fidelities=fidelities, published=args.published)
    other = f", {res['by_another_run']} by another run into this store" if res["by_another_run"] else ""
    print(f"{res['units']} units ({res['computed']} computed, {res['skipped']} already stored{other}) in "
          f"{res['seconds']:.1f} s on {res['workers']} {res['backend']} workers; results in {args.out}/")
    print(f"next: qmanip report {args.out}")
    return 0


def cmd_report(args) -> int:
    from qmanip.experiments.report import write_report

    def progress(done, total, what):
        if not args.no_progress:
            print(f"report: {done}/{total} {what}", file=sys.stderr, flush=True)
    try:
        path = write_report(args.dir, progress=progress, force=args.force)
    except FileExistsError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {path} and its figures in {Path(args.dir) / 'figures'}/")
    return 0


# ---------------------------------------------------------------------------------------
def _progress_flag(p) -> None:
    p.add_argument("--no-progress", action="store_true",
                   help=f"no progress display (shown on stderr from {PROGRESS_SLOTS:,} slots up)")


def _domain_args(p, seed_help: str) -> None:
    """How a built-in domain is built: --sbf, --seed, --variant, --published."""
    p.add_argument("--sbf", type=_int_at_least(1), help="a built-in domain's stochastic branching factor "
                                                        "(default: its base dynamics)")
    # None, not the defaults: an explicit --seed 0 or --variant paper on a file is still refused
    p.add_argument("--seed", type=_int_at_least(0), default=None, help=seed_help)
    p.add_argument("--variant", choices=("paper", "reference"), default=None,
                   help="a built-in domain as the paper's text gives it (default) or as the authors' code builds it")
    p.add_argument("--published", metavar="ROOT",
                   help="read the authors' stored MDP of run --seed (0..29) from ROOT, a clone of "
                        "kevin-jatin-vora/Reward-Adaptation-Via-QM (Frozen Lake: their folder 10 for every run)")


def _problem_args(p, out_help: str) -> None:
    """The arguments every command on a problem takes: a file or a built-in domain, the domain's
    options, --out, --tol, --json, --no-progress."""
    p.add_argument("problem", metavar="PROBLEM", help="a Problem file (.npz, from Problem.save or 'qmanip make') or a "
                                                      "built-in domain ('qmanip domains')")
    _domain_args(p, "a built-in domain's seed, or with --published the authors' run folder (default 0)")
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
                   help="iqm/imqm: probability intervals [p - W, p + W] around the true probabilities (default 0.05)")
    p.add_argument("--delta", type=_nonnegative, default=0.0,
                   help="prune a only if some a' has LB(s,a') - UB(s,a) > DELTA (default 0: the margins are proven)")
    p.add_argument("--stop", choices=("auto", "decisions", "tolerance"), default="auto",
                   help="decisions: stop as soon as no prune decision at DELTA can change (same kept set, "
                        "wider margin); tolerance: iterate until a sweep changes <= TOL; auto: decisions from "
                        "2^16 slots up, tolerance below (default %(default)s)")
    _shift_args(p)
    p.set_defaults(func=cmd_bounds)


def _shift_args(p) -> None:
    group = p.add_argument_group("a change of dynamics (mqm only; docs/SHIFT.md)")
    group.add_argument("--sources", metavar="SOURCE.npz",
                   help="the Problem the sources were solved in (same states, actions, source rewards and discount); "
                        "PROBLEM is the target, and the shift is measured between the two unless --shift is given")
    group.add_argument("--shift", type=_nonnegative, metavar="EPS",
                   help="an L1 distance the target's dynamics may lie from the sources' (without --sources: PROBLEM's "
                        "dynamics are the sources', and the bounds hold for every target within EPS on its support)")


def _add_domains(sub) -> None:
    p = sub.add_parser("domains", help=_SUMMARIES["domains"],
                       description="List the built-in domains with a one-line description each.")
    p.set_defaults(func=cmd_domains)


def _add_methods(sub) -> None:
    p = sub.add_parser("methods", help=_SUMMARIES["methods"],
                       description="List the learners of 'qmanip learn' and 'qmanip reproduce' (the method "
                                   "registry): name, where it comes from, what it does.")
    p.set_defaults(func=cmd_methods)


def _add_make(sub) -> None:
    p = sub.add_parser("make", help=_SUMMARIES["make"],
                       description="Build a built-in domain (optionally with the SBF procedure) and write it "
                                   "as a Problem file that 'qmanip solve' and 'qmanip bounds' read.")
    p.add_argument("domain", metavar="DOMAIN", help="a name from 'qmanip domains'")
    p.add_argument("--sbf", type=_int_at_least(1), help="stochastic branching factor (default: base dynamics)")
    p.add_argument("--sbf-mode", choices=("paper", "top", "reference"), default=None,
                   help="SBF rule: per state-action (the paper), top-k per state, or top-k per state in the "
                        "authors' tie order (default: the variant's)")
    p.add_argument("--variant", choices=("paper", "reference"), default="paper",
                   help="the paper's text (default) or the authors' code")
    p.add_argument("--force", action="store_true", help="replace an existing --out file")
    p.add_argument("--seed", type=_int_at_least(0), default=0, help="seed (default %(default)s)")
    p.add_argument("--gamma", type=_positive, help="override the domain's discount")
    p.add_argument("--out", metavar="FILE.npz", help="output file (default DOMAIN-sbfN-seedN.npz)")
    group = p.add_argument_group("random domain only")
    group.add_argument("--states", type=_int_at_least(2), help="S")
    group.add_argument("--actions", type=_int_at_least(1), help="A")
    group.add_argument("--successors", type=_int_at_least(1), help="K, successors per state-action")
    group.add_argument("--terminals", type=_int_at_least(0), help="number of terminal states")
    group.add_argument("--sources", type=_int_at_least(1), help="number of source rewards")
    group = p.add_argument_group("grid domain only")
    group.add_argument("--side", type=_int_at_least(2), help="n: an n x n grid (n * n states)")
    group.add_argument("--spacing", type=_int_at_least(2), help="reward cells every SPACING cells (default 16)")
    p.set_defaults(func=cmd_make)


def _variant_args(p) -> None:
    from qmanip.fidelity.labels import DEPARTURES

    p.add_argument("--variant", choices=("paper", "reference"), default="paper",
                   help="the paper's text (default) or the authors' code: domain, protocol and baselines")
    p.add_argument("--departure", action="append", choices=list(DEPARTURES), metavar="NAME",
                   help="switch one of the authors' departures on (repeatable): " + ", ".join(DEPARTURES))


def _add_learn(sub) -> None:
    from qmanip.learning import METHODS as LEARN

    p = sub.add_parser("learn", help=_SUMMARIES["learn"],
                       description="Run a learner over seeds (a new MDP per seed for built-in domains) and "
                                   "report steps to threshold against a baseline (default ql). "
                                   "'qmanip methods' lists the learners.")
    p.add_argument("target", metavar="DOMAIN", help="a built-in domain, or a PROBLEM.npz file")
    p.add_argument("--method", choices=LEARN, default="mqm", help="learner (default %(default)s)")
    p.add_argument("--baseline", choices=LEARN, default="ql", help="compare with (default %(default)s)")
    p.add_argument("--sbf", type=_sbf_or_base,
                   help="stochastic branching factor, or 'base' for the base dynamics (default for a built-in "
                        "domain: each SBF of the paper's evaluation, one table row each; for a file: as it is)")
    p.add_argument("--seeds", type=_int_at_least(1), default=30, help="number of seeds (default %(default)s)")
    p.add_argument("--seed", type=_int_at_least(0), default=0, help="first seed (default %(default)s)")
    p.add_argument("--steps", type=_int_at_least(1), help="training steps per seed (default: the domain's)")
    p.add_argument("--eval-every", type=_int_at_least(1), help="steps between evaluations (default: the domain's)")
    p.add_argument("--delta", type=_nonnegative, default=0.0, help="pruning threshold (default 0)")
    _variant_args(p)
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
    p.add_argument("--shifted", type=_nonnegative, metavar="EPS",
                   help="a built-in domain's dynamics-shift experiment: each seed's target is its SBF dynamics moved by "
                        "at most EPS (L1), the sources solved in the unmoved ones (mqm uses them)")
    p.set_defaults(func=cmd_learn)


def _add_reproduce(sub) -> None:
    from qmanip.experiments.runner import BACKENDS
    from qmanip.experiments.specs import spec_names

    p = sub.add_parser("reproduce", help=_SUMMARIES["reproduce"],
                       description="Compute every unit of the named specs (default: all) into a Parquet store. "
                                   "Finished units are kept, so a killed run resumes where it stopped. "
                                   f"Specs: {', '.join(spec_names())}.")
    p.add_argument("specs", nargs="*", metavar="SPEC", help="specs to run (default: all)")
    p.add_argument("--seeds", type=_int_at_least(1), help="seeds per setting (default 30, 3 with --quick)")
    p.add_argument("--quick", action="store_true", help="few seeds and a quarter of each step budget")
    p.add_argument("--workers", type=_int_at_least(1), help="parallel workers (default: one per core)")
    p.add_argument("--backend", choices=BACKENDS, default="loky", help="where units run (default %(default)s)")
    p.add_argument("--ray-address", metavar="ADDR", help="an existing Ray cluster (default: a local Ray)")
    p.add_argument("--fidelity", "--variant", dest="fidelity", choices=("paper", "reference", "both"),
                   default="paper", help="run the specs on the paper's text (default), the authors' code, or both "
                                         "(--variant is the older spelling)")
    p.add_argument("--published", metavar="ROOT",
                   help="with --fidelity reference or both: also run every spec under the authors' protocol on their "
                        "stored MDPs, read from ROOT, a clone of kevin-jatin-vora/Reward-Adaptation-Via-QM (the "
                        "report's 'published' column)")
    p.add_argument("--out", metavar="DIR", default="runs", help="result store (default %(default)s)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_reproduce)


def _add_report(sub) -> None:
    p = sub.add_parser("report", help=_SUMMARIES["report"],
                       description="Draw every figure and table from the stored results only (nothing is "
                                   "rerun) and write DIR/REPORT.md.")
    p.add_argument("dir", metavar="DIR", nargs="?", default="runs", help="result store (default %(default)s)")
    p.add_argument("--force", action="store_true", help="replace an existing REPORT.md and figures/")
    p.add_argument("--no-progress", action="store_true", help="no progress lines on stderr")
    p.set_defaults(func=cmd_report)


def _add_demo(sub) -> None:
    p = sub.add_parser("demo", help=_SUMMARIES["demo"],
                       description="Build a small built-in reward-adaptation problem (Dollar-Euro, SBF 2), "
                                   "compute Q-M and M-Q-M bounds, prune, and print a summary.")
    p.add_argument("--seed", type=_int_at_least(0), default=0, help="seed of the built-in problem (default %(default)s)")
    p.set_defaults(func=cmd_demo)


_COMMANDS = {"solve": _add_solve, "bounds": _add_bounds, "domains": _add_domains, "methods": _add_methods,
             "make": _add_make, "learn": _add_learn, "reproduce": _add_reproduce, "report": _add_report,
             "demo": _add_demo}

#: One line per command for 'qmanip --help' (the commands' own parsers add the rest).
_SUMMARIES = {
    "solve": "exact Q* of the target and Q*, Q^mu of every source",
    "bounds": "Q-M or M-Q-M bounds of the target Q* and the pruned actions",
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


def _os_error(exc: OSError) -> str:
    """An OS error as one line that names its file (:func:`~qmanip._atomic.atomic_write` fills in the
    path being written when the error has none, as a full disk's has not)."""
    name = exc.filename
    what = exc.strerror or str(exc)
    return f"{name}: {what}" if name else what


def main(argv: list[str] | None = None) -> int:
    from qmanip._defaults import own_process

    own_process()   # the command line owns its process
    argv = sys.argv[1:] if argv is None else list(argv)
    command = _command_of(argv)
    parser = build_parser(command if command in _COMMANDS else None)
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ProblemError, UsageError, StoreError) as exc:
        print(f"qmanip: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as exc:
        print(f"qmanip: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:  # `qmanip ... | head`: the reader left; stop quietly, as a filter does
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except OSError as exc:
        print(f"qmanip: error: {_os_error(exc)}", file=sys.stderr)
        return EXIT_USAGE
    except MemoryError as exc:
        print(f"qmanip: error: out of memory: {exc or 'an allocation failed'}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("qmanip: interrupted; every finished result is kept (a 'reproduce' rerun resumes where it stopped)",
              file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
