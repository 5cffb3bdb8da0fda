"""``qmanip ccs``: the convex coverage set of a multi-objective problem, by qmanip's optimistic
linear support and by plain OLS in the same run (:mod:`qmanip.bounds.ccs`)."""

from __future__ import annotations

from qmanip.cli.common import UsageError, _check_out, _load_kernels, _task, _write_npz
from qmanip.cli.format import _json

#: The work counts the command prints, in order.
WORK = ("solves", "evaluations", "sweeps", "corners", "skipped_by_bound", "zero_shot", "seconds")


def cmd_ccs(args) -> int:
    import numpy as np

    if args.out:
        _check_out(args.out, args.force, ".npz")
    if args.plot:
        _check_out(args.plot, args.force, ".png", flag="--plot")
    if args.weights is not None:
        raise UsageError("--weights: the coverage set spans every preference; give none")
    task = _task(args)
    problem = task.problem
    from qmanip.bounds.ccs import ccs

    # the kernels both runs use, loaded first (numba's one-time cost, reported apart)
    load = _load_kernels(lambda p: (ccs(p, max_corners=3), ccs(p, max_corners=3, method="ols")), problem)
    try:
        ours = ccs(problem, eps=args.eps, tol=args.tol, max_corners=args.max_corners)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    plain = ccs(problem, eps=args.eps, tol=args.tol, max_corners=args.max_corners, method="ols") \
        if args.compare else None
    if args.out:
        _write_npz(args.out, args.force, vectors=ours.vectors, weights=ours.weights, policies=ours.policies,
                   eps=np.float64(ours.eps), complete=np.bool_(ours.complete))
    if args.plot:
        from qmanip.experiments.plots import ccs_figure

        try:
            ccs_figure(problem, ours, args.plot)
        except ValueError as exc:
            raise UsageError(f"--plot: {exc}") from None
    summary = {"problem": problem.name, "objectives": problem.n_sources, "eps": ours.eps, "complete": ours.complete,
               "vectors": ours.vectors.tolist(), "weights": ours.weights.tolist(),
               "work": {k: ours.work[k] for k in WORK}, "load_seconds": load, "out": args.out, "plot": args.plot}
    if plain is not None:
        summary["ols"] = {"vectors": len(plain.vectors), "complete": plain.complete,
                          "work": {k: plain.work[k] for k in WORK}}
    if args.json:
        print(_json(summary))
        return 0
    print(f"CCS of {problem.name} ({problem.n_sources} objectives, gamma={problem.gamma:g}, eps={ours.eps:g}): "
          f"{len(ours.vectors)} value vectors at the start" + ("" if ours.complete else
                                                             f" (stopped after {args.max_corners} corners)"))
    for v, w in zip(ours.vectors, ours.weights):
        print(f"  {np.array2string(v, precision=4, separator=', ')}  optimal at w = "
              f"{np.array2string(w, precision=3, separator=', ')}")
    rows = [("qmanip (bounds first)", ours.work)] + ([("plain OLS", plain.work)] if plain is not None else [])
    print(f"  {'':22s} " + " ".join(f"{k:>16s}" for k in WORK))
    for name, work in rows:
        print(f"  {name:22s} " + " ".join(f"{work[k]:16.2f}" if k == "seconds" else f"{work[k]:16d}" for k in WORK))
    if args.out:
        print(f"wrote vectors, weights, policies to {args.out}")
    if args.plot:
        print(f"wrote the figure to {args.plot}")
    return 0
