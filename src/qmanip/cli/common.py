"""What every command shares: exit statuses, argument types, the output checks, the
progress bar of long sweeps, the loading of the kernels a command needs, and the problem
or built-in domain a command names (:func:`_task`).
"""

from __future__ import annotations

import argparse
import math
import sys
import warnings
from pathlib import Path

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


def _discount(text: str) -> float:
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (0 < x < 1):
        raise argparse.ArgumentTypeError(f"expected a discount in (0, 1), got {text!r}")
    return x


def _weights(text: str) -> tuple[float, ...]:
    """``W1,W2,...``: finite numbers, signed allowed."""
    try:
        w = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers separated by commas, got {text!r}") from None
    if not all(math.isfinite(x) for x in w):
        raise argparse.ArgumentTypeError(f"expected finite numbers, got {text!r}")
    return w


def _preference_list(text: str) -> list[tuple[float, ...]]:
    """``W;W;...``: preferences, each as :func:`_weights` reads it."""
    return [_weights(part) for part in text.split(";")]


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
    fidelity = getattr(args, "typed_options", {}).get("fidelity", "--fidelity")
    given = [("--sbf", args.sbf is not None), ("--seed", args.seed is not None), (fidelity, args.fidelity is not None),
             ("--published", args.published is not None)]
    return [flag for flag, on in given if on]


def _task(args):
    """The :class:`~qmanip.domains.Task` a solve or bounds command works on: a Problem file as it is,
    a built-in domain built from --sbf, --seed and --fidelity (or read with --published), or an
    MO-Gymnasium environment's model (--gamma); with --weights, that preference as its combination."""
    return _weighted(_read_task(args), getattr(args, "weights", None))


def _read_task(args):
    from qmanip import domains
    from qmanip.model.problem import Problem

    from qmanip.model.mo_gymnasium import MO_ENVS

    if args.gamma is not None and args.problem not in MO_ENVS:
        raise UsageError(f"--gamma: only for an MO-Gymnasium environment ({', '.join(MO_ENVS)}); {args.problem} "
                         f"keeps its own")
    if _is_domain(args.problem):
        if args.published is not None:
            if args.sbf is None:
                raise UsageError(f"--sbf: the authors' runs are stored per SBF "
                                 f"({', '.join(map(str, domains.authors.DOMAINS.get(args.problem, ('?',))[1]))}); "
                                 f"give one")
            return domains.published(args.published, args.problem, args.seed or 0, args.sbf)
        return domains.task(args.problem, sbf=args.sbf, seed=args.seed or 0, fidelity=args.fidelity or "paper")
    flags = _domain_flags(args)
    if flags:
        raise UsageError(f"{flags[0]}: only for a built-in domain ('qmanip domains'); {args.problem} is used as it is")
    if args.problem in MO_ENVS:
        from qmanip.model.mo_gymnasium import from_mo_gymnasium

        p = from_mo_gymnasium(args.problem, gamma=0.99 if args.gamma is None else args.gamma)
        return domains.Task(p, p, domains.PAPER)
    if not args.problem.endswith(".npz") and not Path(args.problem).exists():
        raise UsageError(f"PROBLEM: {args.problem!r} is neither a built-in domain ('qmanip domains'), an "
                         f"MO-Gymnasium environment ({', '.join(MO_ENVS)}) nor a file")
    p = Problem.load(args.problem)
    return domains.Task(p, p, domains.PAPER)


def _check_weights(problem, weights) -> None:
    """--weights (finite numbers, as the parser reads them) checked against ``problem``'s sources."""
    if len(weights) != problem.n_sources:
        raise UsageError(f"--weights: expected {problem.n_sources} numbers (one per source), got shape "
                         f"({len(weights)},)")


def _weighted(task, weights):
    """``task`` with the preference ``weights`` (--weights) as its combination, checked against
    its number of sources before any work."""
    if weights is None:
        return task
    _check_weights(task.problem, weights)
    from qmanip.model.combine import Linear

    try:
        return task.with_fields(combination=Linear(list(weights)))
    except ValueError as exc:
        raise UsageError(f"--weights: {exc}") from None


def _print_task_note(task) -> None:
    """Say on stderr where a built-in task's problem came from, and when the learner meets another."""
    if task.note:
        print(f"qmanip: note: {task.note}", file=sys.stderr)
    if not task.consistent:
        print(f"qmanip: note: the learner of this fidelity meets another problem ({task.describe()}); these are the "
              f"bounds' problem's numbers", file=sys.stderr)
