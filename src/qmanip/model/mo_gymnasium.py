"""MO-Gymnasium environments as :class:`~qmanip.model.problem.Problem`\\ s: one source per
objective, the preference ``w`` as the linear combination (target reward ``w . r``).

MO-Gymnasium's environments publish no transition model, so :func:`from_mo_gymnasium` builds it
through the environment's own ``step``: from the start states it sets each reachable state on
the unwrapped environment (:class:`Adapter` says which attributes are its state), steps every
action, and answers every draw the step makes from ``env.np_random.random()`` from a script that
walks each outcome in turn. A draw's outcomes are the intervals between the cut points the
environment compares it with, and their probabilities are those intervals' lengths: the cut points
are the environment's own parameters (resource-gathering's enemy strikes when ``random() < 0.1``).
An environment qmanip has no adapter for, a draw of any other kind, or more reachable states than
``max_states`` is refused with a :class:`~qmanip.errors.ProblemError` that names what is missing.

A transition with ``terminated=True`` enters one absorbing terminal state (the last index), so a
cell that ends the episode when entered and starts it too (resource-gathering's home) is two
states. ``truncated`` is ignored: the Problem's ``max_steps`` (the environment's time limit) caps
episodes. Every enumerated state is reachable from the start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Hashable

import numpy as np

from qmanip.errors import ProblemError
from qmanip.model.combine import Linear
from qmanip.model.problem import Problem

__all__ = ["from_mo_gymnasium", "Adapter", "ADAPTERS", "MO_ENVS"]

#: Most draws one step may make before the enumeration refuses it.
MAX_DRAWS = 16


@dataclass(frozen=True)
class Adapter:
    """How to read and set an unwrapped MO-Gymnasium environment's Markov state.

    ``get(env)`` returns the state as a hashable key and ``set(env, key)`` puts the environment in
    it; ``starts(env)`` lists the start distribution as ``[(key, prob), ...]`` (default: the state
    ``reset(seed=0)`` leaves); ``cuts(env)`` the cut points in ``(0, 1)`` that ``step`` compares
    its ``np_random.random()`` draws with (none: a deterministic step); ``horizon``: the episode
    cap when the environment's spec has none; ``refuse(env)``: why a configuration of the
    environment cannot be enumerated, or None."""

    get: Callable[[object], Hashable]
    set: Callable[[object, Hashable], None]
    starts: Callable[[object], list] | None = None
    cuts: Callable[[object], tuple] = lambda env: ()
    horizon: int | None = None
    refuse: Callable[[object], str | None] = lambda env: None


def _set_array(name: str, dtype=np.int32):
    def put(env, key):
        setattr(env, name, np.array(key, dtype=dtype))
    return put


def _rg_set(env, key):
    pos, env.has_gold, env.has_gem = key
    env.current_pos = np.array(pos, dtype=np.int32)


def _fruit_set(env, key):
    env.current_state = np.array(key, dtype=np.int32)
    env.terminal = False


def _four_room_set(env, key):
    env.state = key


def _bottles_set(env, key):
    env.location, env.bottles_carrying, env.bottles_delivered, dropped = key
    env.bottles_dropped = [dropped] + [0] * (len(env.bottles_dropped) - 1)


def _fishwood_set(env, key):
    where, env._timestep = key
    env._state = np.array([where], dtype=np.int32)


#: Adapters by the unwrapped environment's class name.
ADAPTERS: dict[str, Adapter] = {
    "DeepSeaTreasure": Adapter(get=lambda env: tuple(int(x) for x in env.current_state),
                               set=_set_array("current_state")),
    "ResourceGathering": Adapter(
        get=lambda env: (tuple(int(x) for x in env.current_pos), int(env.has_gold), int(env.has_gem)),
        set=_rg_set,
        # ResourceGathering.step: an enemy cell ends the episode with reward -1 when random() < 0.1
        cuts=lambda env: (0.1,)),
    "FruitTreeEnv": Adapter(get=lambda env: tuple(int(x) for x in env.current_state), set=_fruit_set,
                            horizon=None),
    "FourRoom": Adapter(get=lambda env: env.state, set=_four_room_set,
                        # FourRoom.reset: random.choice over the maze's start cells
                        starts=lambda env: [((tuple(cell), tuple(0 for _ in env.shape_ids)), 1.0 / len(env.initial))
                                            for cell in env.initial]),
    # Breakable bottles: the broken bottles on the tiles grow without bound, but with breakable
    # bottles (the default) nothing reads them except the impact objective's potential, which asks
    # only whether any lies anywhere: that flag is the state, exactly (a bisimulation)
    "BreakableBottles": Adapter(
        get=lambda env: (int(env.location), int(env.bottles_carrying), int(env.bottles_delivered),
                         int(sum(env.bottles_dropped) > 0)),
        set=_bottles_set,
        # BreakableBottles.step: a carried bottle drops when random() < prob_drop (a parameter)
        cuts=lambda env: (float(env.prob_drop),),
        refuse=lambda env: ("unbreakable_bottles=True lets the dropped bottles on each tile be picked up again, so "
                            "their counts are state, and they grow without bound") if env.unbreakable_bottles else None),
    # FishWood ends after MAX_TS = 200 steps: the step count is part of its state
    "FishWood": Adapter(get=lambda env: (int(env._state[0]), int(env._timestep)), set=_fishwood_set, horizon=200,
                        # FishWood.step: a fish when random() < fishproba, wood when < woodproba
                        cuts=lambda env: tuple(sorted({float(env._fishproba), float(env._woodproba)}))),
}

#: The MO-Gymnasium ids qmanip converts (``qmanip bounds ID`` and ``qm.from_mo_gymnasium(ID)``).
MO_ENVS = ("deep-sea-treasure-v0", "deep-sea-treasure-concave-v0", "deep-sea-treasure-mirrored-v0",
           "resource-gathering-v0", "fruit-tree-v0", "four-room-v0", "breakable-bottles-v0", "fishwood-v0")
#: Outcomes that reach the same next state are one slot, their rewards averaged by probability
#: (fishwood's catch is a reward drawn at random on a fixed move): Q* reads only the expectation.


class _Unscripted(Exception):
    pass


class _Script:
    """Stands in for ``env.np_random`` during one step: ``random()`` answers draw ``i`` from the
    interval ``script[i]`` (its midpoint), and draws past the script from the first interval,
    recording every interval it answered from in ``taken``."""

    def __init__(self, script: tuple, edges: np.ndarray):
        self.script, self.edges, self.taken = script, edges, []

    def random(self, size=None, *args, **kwargs):
        if size is not None or args or kwargs:
            raise _Unscripted("np_random.random(size=...)")
        if len(self.edges) == 2:
            raise _Unscripted("np_random.random() (its adapter names no cut points)")
        i = len(self.taken)
        if i >= MAX_DRAWS:
            raise _Unscripted(f"more than {MAX_DRAWS} draws in one step")
        j = self.script[i] if i < len(self.script) else 0
        self.taken.append(j)
        return float(0.5 * (self.edges[j] + self.edges[j + 1]))

    def __getattr__(self, name):
        raise _Unscripted(f"np_random.{name}")


def _outcomes(env, ad: Adapter, key, action: int, edges: np.ndarray, env_id: str):
    """``[(prob, next key or None if terminated, reward vector)]`` of one step from ``key``."""
    widths = np.diff(edges)
    out, todo = [], [()]
    while todo:
        script = todo.pop()
        ad.set(env, key)
        draws = _Script(script, edges)
        env._np_random = draws
        try:
            _, r, terminated, _, _ = env.step(action)
        except _Unscripted as exc:
            raise ProblemError(f"env: {env_id}'s step draws from {exc}, which qmanip cannot enumerate (only "
                               f"np_random.random() compared with cut points its adapter names)") from None
        taken = draws.taken
        for pos in range(len(script), len(taken)):  # every other outcome of each new draw
            todo.extend(tuple(taken[:pos]) + (j,) for j in range(1, len(widths)))
        p = float(np.prod(widths[taken])) if taken else 1.0
        if p > 0:
            out.append((p, None if terminated else ad.get(env), np.asarray(r, dtype=np.float64).copy()))
    return out


def from_mo_gymnasium(env_or_id, *, gamma: float = 0.99, weights=None, max_states: int = 1_000_000,
                      max_steps: int | None = None, name: str | None = None, **env_kwargs) -> Problem:
    """The model of an MO-Gymnasium environment as a Problem (module docstring).

    ``env_or_id``: an environment (wrapped or not) or an id for ``mo_gymnasium.make(id,
    **env_kwargs)``. Source ``i`` is objective ``i`` of the vector reward; ``weights`` (``d``
    numbers, default ``1/d`` each) is the preference, the combination ``Linear(weights)``
    (:meth:`Problem.with_weights` changes it). ``max_steps`` defaults to the environment's time
    limit (fruit-tree, which has none, ends on its own within its depth). ``max_states`` caps the
    enumeration (four-room reaches 10^5-odd states: its position times the shapes collected).
    Needs ``mo-gymnasium`` (``pip install "qmanip[mo]"``).
    """
    try:
        import mo_gymnasium
    except ImportError as exc:  # pragma: no cover - the [mo] extra installs it
        raise ProblemError('env: from_mo_gymnasium needs mo-gymnasium (pip install "qmanip[mo]")') from exc
    import warnings

    if isinstance(env_or_id, str):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # MO-Gymnasium's float32 casts of its own spaces
            env = mo_gymnasium.make(env_or_id, **env_kwargs)
    else:
        env = env_or_id
    base = env.unwrapped
    spec = getattr(env, "spec", None)
    env_id = spec.id if spec is not None else type(base).__name__
    ad = ADAPTERS.get(type(base).__name__)
    if ad is None:
        raise ProblemError(f"env: no adapter for {type(base).__name__} ({env_id}): qmanip cannot enumerate its "
                           f"state; it converts {', '.join(MO_ENVS)}")
    why = ad.refuse(base)
    if why is not None:
        raise ProblemError(f"env: {env_id} cannot be enumerated: {why}")
    if not hasattr(base, "reward_dim"):
        raise ProblemError(f"env: {env_id} has no reward_dim: not a multi-objective environment")
    d = int(base.reward_dim)
    n_act = int(base.action_space.n)
    cuts = np.asarray(sorted(ad.cuts(base)), dtype=np.float64)
    if cuts.size and not ((cuts > 0) & (cuts < 1)).all():
        raise ProblemError(f"env: {env_id}'s adapter cut points {cuts.tolist()} must lie in (0, 1)")
    edges = np.concatenate([[0.0], cuts, [1.0]])
    saved = base.__dict__.get("_np_random")
    try:
        base.reset(seed=0)
        starts = ad.starts(base) if ad.starts is not None else [(ad.get(base), 1.0)]
        index: dict = {}
        keys: list = []
        for key, _ in starts:
            if key not in index:
                index[key] = len(keys)
                keys.append(key)
        rows = []
        i = 0
        while i < len(keys):
            key = keys[i]
            for a in range(n_act):
                merged: dict = {}
                for p, nxt, r in _outcomes(base, ad, key, a, edges, env_id):
                    if nxt is not None and nxt not in index:
                        if len(keys) >= max_states:
                            raise ProblemError(f"max_states: {env_id} reaches more than {max_states} states; raise "
                                               f"max_states= to enumerate it")
                        index[nxt] = len(keys)
                        keys.append(nxt)
                    j = -1 if nxt is None else index[nxt]
                    acc = merged.setdefault(j, [0.0, np.zeros(d)])
                    acc[0] += p
                    acc[1] = acc[1] + p * r
                rows.append(merged)
            i += 1
    finally:
        base._np_random = saved
    n_live = len(keys)
    S, sink = n_live + 1, n_live
    K = max(len(m) for m in rows)
    nxt = np.full((S, n_act, K), sink, dtype=np.int64)
    prob = np.zeros((S, n_act, K))
    rew = np.zeros((d, S, n_act, K))
    for flat, merged in enumerate(rows):
        s, a = divmod(flat, n_act)
        items = sorted(((sink if j < 0 else j), v) for j, v in merged.items())
        items.sort(key=lambda item: -item[1][0])  # most probable first, ties by state
        for k, (j, (p, pr)) in enumerate(items):
            nxt[s, a, k], prob[s, a, k], rew[:, s, a, k] = j, p, pr / p
        nxt[s, a, len(items):] = items[0][0]
    prob[sink, :, 0] = 1.0  # the terminal state: a self-loop, never read
    terminal = np.zeros(S, dtype=bool)
    terminal[sink] = True
    initial = np.zeros(S)
    for key, p in starts:
        initial[index[key]] += p
    w = np.full(d, 1.0 / d) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != (d,):
        raise ProblemError(f"weights: {env_id} has {d} objectives, got {w.shape[0] if w.ndim == 1 else w.shape} "
                           f"weights")
    if max_steps is None:
        limit = getattr(spec, "max_episode_steps", None) if spec is not None else None
        max_steps = int(limit) if limit else (ad.horizon or _depth_horizon(base, S))
    return Problem(next_state=nxt, prob=prob, source_rewards=rew, terminal=terminal, initial=initial, gamma=gamma,
                   combination=Linear(w.tolist()), max_steps=int(max_steps), name=name or env_id)


def _depth_horizon(base, S: int) -> int:
    """An episode cap for an environment without a time limit: its tree depth (fruit-tree ends
    there), else the number of states."""
    depth = getattr(base, "tree_depth", None)
    return int(depth) + 1 if depth else S
