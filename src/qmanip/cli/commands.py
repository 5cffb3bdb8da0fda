"""The commands: each ``cmd_*`` validates its inputs before any work starts and imports what it
uses when it runs.
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from qmanip._version import __version__
from qmanip.cli.common import (
    UsageError, _bar, _check_out, _check_weights, _load_kernels, _print_task_note, _task, _write_npz
)
from qmanip.cli.format import _bounds_summary, _format_bounds, _json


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


def _source_problem(args):
    """The ``--source-problem`` file, read (like every input) before the kernels are imported."""
    if getattr(args, "source_problem", None) is None:
        return None
    from qmanip.model.problem import Problem

    return Problem.load(args.source_problem)


def _shift_kw(args, problem, source=None) -> dict:
    """``--source-problem``/``--shift`` as keywords of :func:`qmanip.mqm_bounds` (checked against ``problem``)."""
    support = getattr(args, "support", None)
    if support is not None and (getattr(args, "shift", None) is None or getattr(args, "source_problem", None) is not None):
        raise UsageError("--support: goes with --shift alone (with --source-problem the target's own successors "
                         "are the support)")
    if getattr(args, "source_problem", None) is None and getattr(args, "shift", None) is None:
        if getattr(args, "sweep", None) is not None:
            raise UsageError("--sweep: goes with --shift or --source-problem (how M-Q-M sweeps a shifted target)")
        return {}
    if args.method != "mqm":
        raise UsageError(f"--source-problem/--shift: a change of dynamics widens M-Q-M's start; --method "
                         f"{args.method} has no sources to widen (use --method mqm)")
    from qmanip.bounds.shift import check_pair

    kw = {"shift": args.shift}
    if support is not None:
        kw["support"] = support
    if getattr(args, "sweep", None) is not None:
        kw["sweep"] = args.sweep
    if args.source_problem is not None:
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
    from qmanip.bounds.pruning import prune
    from qmanip.errors import ApproximateBoundsWarning

    _print_task_note(task)
    problem = task.problem
    interval = args.method in ("iqm", "imqm")
    if args.width is not None and not interval:
        raise UsageError("--width: only for the interval methods iqm and imqm")
    if args.width is not None and args.width >= 1.0:
        raise UsageError(f"--width: {args.width:g} widens every probability to [0, 1], which leaves only the "
                         f"support (the lite model): that is --method {'qm' if args.method == 'iqm' else 'mqm'}; "
                         f"give a width below 1")
    from qmanip._defaults import DEFAULT_WIDTH

    width = DEFAULT_WIDTH if args.width is None else args.width

    def intervals_of(p):  # the interval model the method needs (none for qm, mqm)
        if not interval:
            return {}
        from qmanip.bounds.intervals import IntervalModel

        return {"intervals": IntervalModel.widened(p, width)}
    kw = intervals_of(problem)
    shift_kw = _shift_kw(args, problem, source)
    kw.update(shift_kw)
    if args.solved is not None:
        if args.method != "mqm" or shift_kw:
            raise UsageError("--solved: solved preferences start M-Q-M on these dynamics: --method mqm, without a "
                             "shift")
        from qmanip.bounds.preferences import solve_preferences

        try:
            kw["solved"] = solve_preferences(problem, args.solved, tol=args.tol)
        except ValueError as exc:
            raise UsageError(f"--solved: {exc}") from None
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
                   **({"shift": np.float64(b.shift), "shift_margin": np.float64(b.shift_margin),
                       "shift_support": np.array(b.shift_support)} if b.shift is not None else {}))
    summary = {**_bounds_summary(problem, b, pr), "load_seconds": load}
    if args.solved is not None:
        live = ~problem.terminal
        ub_share = float((b.provenance["ub_from"][live] >= 0).mean()) if live.any() else 0.0
        lb_share = float((b.provenance["lb_from"][live] >= 0).mean()) if live.any() else 0.0
        summary.update(solved=[list(w) for w in args.solved], start_ub_from_solved=ub_share,
                       start_lb_from_solved=lb_share)
    if args.json:
        print(_json(summary))
    else:
        print(_format_bounds(problem, b, pr))
        if args.solved is not None:
            print(f"  start from {len(args.solved)} solved preferences: their decompositions gave "
                  f"{100 * ub_share:.0f}% of the upper bounds, their policies {100 * lb_share:.0f}% of the lower")
        if args.out:
            print(f"wrote ub, lb, keep, iterations, margin, sound to {args.out}")
    return 0


def cmd_demo(args) -> int:
    from qmanip.bounds.front import compute_bounds
    from qmanip.bounds.pruning import prune
    from qmanip.domains import demo_problem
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
    sizes = {k: getattr(args, k) for k in ("states", "actions", "successors", "terminals", "n_sources")
             if getattr(args, k) is not None}
    if sizes and args.domain != "random":
        raise UsageError(f"--{next(iter(sizes)).replace('_', '-')}: only for the 'random' domain")
    names = {"states": "S", "actions": "A", "successors": "K", "terminals": "terminals", "n_sources": "sources"}
    kw = {names[k]: v for k, v in sizes.items()}
    grid = {k: getattr(args, k) for k in ("side", "spacing") if getattr(args, k) is not None}
    if grid and args.domain != "grid":
        raise UsageError(f"--{next(iter(grid))}: only for the 'grid' domain")
    if "side" in grid:
        kw["n"] = grid["side"]
    if "spacing" in grid:
        from qmanip._defaults import GRID_SIDE

        if grid["spacing"] > kw.get("n", GRID_SIDE):
            raise UsageError(f"--spacing: {grid['spacing']} is larger than the grid's side {kw.get('n', GRID_SIDE)}")
        kw["spacing"] = grid["spacing"]
    if args.gamma is not None:
        kw["gamma"] = args.gamma
    sbf = f"-sbf{args.sbf}" if args.sbf is not None else "-base" if args.domain in domains.PAPER_SBF else ""
    out = _check_out(args.out or f"{args.domain}{sbf}-seed{args.seed}.npz", args.force, ".npz")
    t = domains.task(args.domain, sbf=args.sbf, seed=args.seed, sbf_mode=args.sbf_mode, fidelity=args.fidelity, **kw)
    t.problem.save(out, replace=args.force)
    print(f"wrote {t.problem!r} to {out}")
    if not t.consistent:
        print(f"note: in this fidelity the learner meets another problem ({t.describe()}); the file holds the one "
              f"the bounds read (qmanip.domains.task gives both)")
    return 0


def _fidelity_args(args):
    """The :class:`~qmanip.fidelity.Fidelity` of --fidelity and --departure."""
    label = "+".join([args.fidelity] + list(args.departure or []))
    from qmanip.fidelity.labels import fidelity

    return fidelity(label)


def _default_steps(target):
    """The step budget ``learn`` uses for ``target`` without --steps (a domain's, or the default)."""
    from qmanip.learning import hyperparameters

    return hyperparameters(target if isinstance(target, str) else target.name).steps


def cmd_learn(args) -> int:
    from qmanip import domains
    from qmanip.learning import learn
    from qmanip.learning.compare import compare
    from qmanip.learning.stats import fmt_range, fmt_steps
    from qmanip.model.problem import Problem

    from qmanip.model.mo_gymnasium import MO_ENVS

    if args.gamma is not None and args.target not in MO_ENVS:
        raise UsageError(f"--gamma: only for an MO-Gymnasium environment ({', '.join(MO_ENVS)})")
    if args.target.endswith(".npz"):
        target = Problem.load(args.target)
    elif args.target in domains.names():
        target = args.target
    elif args.target in MO_ENVS:
        from qmanip.model.mo_gymnasium import from_mo_gymnasium

        target = from_mo_gymnasium(args.target, gamma=0.99 if args.gamma is None else args.gamma)
    else:
        raise UsageError(f"DOMAIN: {args.target!r} is neither a domain ('qmanip domains'), an MO-Gymnasium "
                         f"environment ({', '.join(MO_ENVS)}) nor a .npz Problem file")
    if args.weights is not None:
        if isinstance(target, str):
            raise UsageError("--weights: for a Problem file or an MO-Gymnasium environment (a built-in domain "
                             "keeps its paper's target)")
        _check_weights(target, args.weights)
        target = target.with_weights(args.weights)
    fidelity = _fidelity_args(args)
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
        if args.solved is not None:
            raise UsageError("--solved: for one setting; give --sbf N (or --sbf base)")
        if args.source_problem is not None or args.shift is not None:
            raise UsageError("--source-problem/--shift: the target is a PROBLEM.npz file here (for a built-in "
                             "domain use --target-shift EPS)")
        return _learn_sbf_grid(args, target, seeds, fidelity, hyper)
    if args.sbf == "base":
        args.sbf = None
    kw = dict(sbf=args.sbf, fidelity=fidelity, published=args.published, **hyper)
    shift_kw = {}
    if args.source_problem is not None or args.shift is not None:
        if isinstance(target, str):
            raise UsageError("--source-problem/--shift: the target is a PROBLEM.npz file here (for a built-in "
                             "domain use --target-shift EPS)")
        shift_kw = _shift_kw(argparse.Namespace(method="mqm", source_problem=args.source_problem, shift=args.shift,
                                                support=args.support, sweep=args.sweep), target)
    if args.target_shift is not None:
        if not isinstance(target, str):
            raise UsageError("--target-shift: moves a built-in domain's dynamics; for a file give --source-problem "
                             "or --shift")
        kw["target_shift"] = args.target_shift
        if args.sweep is not None:
            kw["sweep"] = args.sweep
    elif args.sweep is not None and not shift_kw:
        raise UsageError("--sweep: goes with --target-shift, --shift or --source-problem (how M-Q-M sweeps a shifted "
                         "target)")
    solved_kw = {}
    if args.solved is not None:
        if args.method != "mqm" or shift_kw or "target_shift" in kw:
            raise UsageError("--solved: solved preferences start mqm's bounds on these dynamics: --method mqm, "
                             "without a shift")
        solved_kw["solved"] = args.solved
    res = learn(target, args.method, seeds=seeds, delta=args.delta, **kw, **shift_kw, **solved_kw)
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
          f"fidelity {res.fidelity}, protocol {res.protocol})")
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
        print("  note: the bounds were computed on another problem than the learner meets (the fidelity's rewards "
              "or gamma differ); its pruning is not proven sound for the learner")
    if res.note:
        print(f"  note: {res.note}")
    print(f"  {summary['seconds']:.2f} s")
    return 0


def _learn_sbf_grid(args, domain, seeds, fidelity, hyper) -> int:
    """``qmanip learn DOMAIN`` without --sbf: the method against the baseline at each SBF of the
    paper's evaluation (the base dynamics prune nothing there), as one table."""
    from qmanip import domains
    from qmanip.learning import learn
    from qmanip.learning.compare import compare
    from qmanip.learning.stats import fmt_range, fmt_steps

    rows = []
    for sbf in domains.PAPER_SBF[domain]:
        kw = dict(sbf=sbf, fidelity=fidelity, **hyper)
        if getattr(args, "target_shift", None) is not None:
            kw["target_shift"] = args.target_shift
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
          f"{first['budget']:,} steps; fidelity {first['fidelity']}, protocol {first['protocol']})")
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
    df.insert(1, "fidelity", results[0].fidelity)
    df.insert(2, "protocol", results[0].protocol)
    from qmanip._atomic import atomic_write

    atomic_write(Path(path), lambda tmp: df.to_parquet(tmp, index=False), replace=force)


def _plugins(args) -> list[str]:
    """The ``--plugins`` modules (loaded already by ``main``; the workers load them again)."""
    return [v for value in getattr(args, "plugins", []) for v in value.split(",") if v.strip()]


def cmd_reproduce(args) -> int:
    from qmanip._defaults import PAPER_SEEDS, QUICK_SEEDS
    from qmanip.experiments.runner import reproduce
    from qmanip.experiments.specs import FIDELITIES, spec_names

    specs = args.specs or spec_names()
    unknown = [s for s in specs if s not in spec_names()]
    if unknown:
        raise UsageError(f"SPEC: unknown spec {unknown[0]!r}; expected any of {', '.join(spec_names())}")
    seeds = args.seeds if args.seeds is not None else (QUICK_SEEDS if args.quick else PAPER_SEEDS)
    fidelities = FIDELITIES[args.fidelity]
    if args.published is not None:
        if "reference" not in fidelities:
            raise UsageError("--published: the published MDPs run under the authors' protocol; give --fidelity "
                             "reference or both")
        fidelities = fidelities + ("published",)
    res = reproduce(specs, seeds=seeds, quick=args.quick, workers=args.workers, backend=args.backend,
                    ray_address=args.ray_address, out=args.out, progress=not args.no_progress,
                    fidelities=fidelities, published=args.published, plugins=_plugins(args))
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
        path = write_report(args.dir, progress=progress, force=args.force, plugins=_plugins(args))
    except FileExistsError as exc:
        raise UsageError(str(exc)) from None
    print(f"wrote {path} and its figures in {Path(args.dir) / 'figures'}/")
    return 0
