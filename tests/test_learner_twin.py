"""The compiled learning loop against its pure-Python twin (tests/learner_twin.py), bit for bit: a
few hundred steps on one random stream under each protocol switch (terminal rows, ties, GPI,
clipping, SQB, masks, the TD max, episode caps, sampled evaluation)."""

import numpy as np
import pytest

from qmanip.kernels.sampling import cumulative, rng_states
from qmanip.learning import loop

from brute import make_problem
from learner_twin import Twin

SWITCHES = {
    "plain": {},
    "terminal rows keep their start": dict(terminal_init=True),
    "random ties in training and evaluation": dict(ties_train=True, ties_eval=True),
    "GPI values beside Q": dict(use_gpi=True),
    "clipped into static bounds": dict(clip_mode=loop.CLIP_STATIC),
    "SQB": dict(clip_mode=loop.CLIP_SQB, refresh=25),
    "the authors' SQB": dict(clip_mode=loop.CLIP_SQB_REFERENCE, refresh=25, refresh_after=50, clip_gate=0.0),
    "the TD max over every action": dict(td_all=True),
    "no episode cap": dict(train_cap=False),
    "sampled evaluation": dict(mc_rollouts=5),
}


def _setup(seed: int, switch: dict, masked: bool):
    rng = np.random.default_rng(seed)
    p = make_problem(rng, S=6, A=3, K=3, n=1, gamma=0.9, n_term=1, terminal_rows="self")
    r = np.ascontiguousarray(p.target_reward)
    mdp = loop.batch([p.next_state], [np.asarray(p.prob)], [cumulative(p.prob)], [r], [p.terminal], [p.initial],
                     [cumulative(p.initial[None])[0]])
    keep = np.ones((p.S, p.A), bool)
    if masked:   # a mask that leaves every state at least one action
        keep = rng.random((p.S, p.A)) < 0.6
        keep[np.arange(p.S), rng.integers(0, p.A, p.S)] = True
    # ties are common: Q starts on a grid of few values
    q0 = np.round(rng.normal(size=(p.S, p.A)) * 2) / 2 if switch.get("terminal_init") or switch.get("ties_train") \
        else np.zeros((p.S, p.A))
    gpi = rng.normal(size=(p.S, p.A))
    lo, hi = -1.5 + rng.random((p.S, p.A)) * 0.5, 1.0 + rng.random((p.S, p.A))
    su = loop.starts([keep], [q0], [gpi], [lo], [hi])
    sc = loop.schedule(gamma=p.gamma, alpha=0.3, eps_decay=0.97, eps_min=0.05, steps=300, eval_every=20, horizon=8,
                       **switch)
    return mdp, su, sc


@pytest.mark.parametrize("masked", [False, True], ids=["every action", "masked"])
@pytest.mark.parametrize("name", list(SWITCHES))
def test_the_compiled_loop_is_its_twin_bit_for_bit(name, masked):
    for seed in (0, 1, 2):
        mdp, su, sc = _setup(seed, SWITCHES[name], masked)
        rng, ev = rng_states([seed], stream=0), rng_states([seed], stream=1)
        curves, q, episodes, computed = loop.run_batch(mdp, su, sc, rng, ev)
        one = lambda x: x[0]  # noqa: E731  (the batch's single MDP and set-up)
        twin = Twin(tuple(map(one, mdp)), su.kept[0], su.n_kept[0], su.q0[0], su.gpi[0], su.clip_lo[0], su.clip_hi[0],
                    sc)
        t_curve, t_q, t_episodes, t_computed = twin.run(rng[0], ev[0])
        assert np.array_equal(curves[0], t_curve), (name, seed)
        assert np.array_equal(q[0], t_q), (name, seed)
        assert (episodes[0], computed[0]) == (t_episodes, t_computed), (name, seed)
    assert np.isfinite(curves).all() and episodes[0] > 0
