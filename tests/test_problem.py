import json
import pickle

import numpy as np
import pytest
from hypothesis import given

import qmanip as qm
from brute import dense, make_problem, problems


def _fields(p):
    return dict(next_state=np.array(p.next_state), prob=np.array(p.prob),
                source_rewards=np.array(p.source_rewards), terminal=np.array(p.terminal),
                initial=np.array(p.initial), gamma=p.gamma, combination=p.combination.to_json(),
                max_steps=p.max_steps, name=p.name)


@pytest.fixture
def base():
    return make_problem(np.random.default_rng(0), 5, 3, 2, 2, 0.9, 1)


def _bad(base, field, value, match):
    f = _fields(base)
    f[field] = value
    with pytest.raises(qm.ProblemError, match=match):
        qm.Problem(**f)


def test_shapes_must_agree(base):
    _bad(base, "prob", np.ones((5, 3, 3)) / 3, r"prob: shape")
    _bad(base, "source_rewards", np.zeros((2, 5, 3, 3)), r"source_rewards: expected shape")
    _bad(base, "source_rewards", np.zeros((5, 3, 2)), r"source_rewards: expected 4 dimensions")
    _bad(base, "terminal", np.zeros(4, bool), r"terminal: expected shape \(5,\)")
    _bad(base, "initial", np.ones(6) / 6, r"initial: expected shape \(5,\)")
    _bad(base, "next_state", np.zeros((5, 3), int), r"next_state: expected 3 dimensions")


def test_indices_in_range(base):
    ns = np.array(base.next_state)
    ns[2, 1, 1] = 5
    _bad(base, "next_state", ns, r"next_state\[2, 1, 1\]: 5 is out of range 0..4")
    ns[2, 1, 1] = -1
    _bad(base, "next_state", ns, r"next_state\[2, 1, 1\]: -1")
    _bad(base, "next_state", ns.astype(float), r"next_state: dtype float64")


@pytest.mark.parametrize("block", [1, 7, 1 << 22])
def test_large_array_checks_scan_in_blocks_and_name_the_first_bad_entry(base, block, monkeypatch):
    """The checks scan big arrays block by block (no temporary of the array's size); the
    first bad entry named is the same whatever the block size, also when several are bad."""
    import qmanip.model.validation as validation
    monkeypatch.setattr(validation, "CHECK_BLOCK", block)
    live = [int(s) for s in np.flatnonzero(~base.terminal)]
    ns = np.array(base.next_state)
    ns[live[-1], 2, 1], ns[live[0], 1, 0] = 9, -3
    _bad(base, "next_state", ns, rf"next_state\[{live[0]}, 1, 0\]: -3 is out of range")
    rew = np.array(base.source_rewards)
    rew[1, live[0], 0, 1], rew[0, live[-1], 2, 0] = np.inf, np.nan
    _bad(base, "source_rewards", rew, rf"source_rewards\[0, {live[-1]}, 2, 0\]: nan is not finite")
    pr = np.array(base.prob)
    pr[live[-1], 0] = [1.5, -0.5]
    _bad(base, "prob", pr, rf"prob\[{live[-1]}, 0, 1\]: -0.5 is not a finite probability >= 0")
    qm.Problem(**_fields(base))  # a valid problem passes at every block size


def test_probabilities(base):
    live = int(np.flatnonzero(~base.terminal)[0])
    pr = np.array(base.prob)
    pr[live, 2, 0] = np.nan
    _bad(base, "prob", pr, rf"prob\[{live}, 2, 0\]: nan is not a finite probability >= 0")
    pr = np.array(base.prob)
    pr[live, 1] = [1.5, -0.5]
    _bad(base, "prob", pr, rf"prob\[{live}, 1, 1\]: -0.5 is not a finite probability >= 0")
    pr = np.array(base.prob)
    pr[live, 0] = [0.5, 0.4]
    _bad(base, "prob", pr, rf"prob\[{live}, 0\]: row sums to 0.9")
    pr = np.array(base.prob)
    pr[live, 0] *= 1 + 1e-12  # within tolerance
    qm.Problem(**{**_fields(base), "prob": pr})


def test_rewards_initial_gamma_steps(base):
    r = np.array(base.source_rewards)
    r[1, 3, 2, 1] = np.inf
    _bad(base, "source_rewards", r, r"source_rewards\[1, 3, 2, 1\]: inf is not finite")
    for g in (0.0, 1.0, -0.5, 1.5, np.nan, "0.9", True):
        _bad(base, "gamma", g, r"gamma")
    _bad(base, "initial", np.full(5, 0.3), r"initial: sums to")
    t = np.flatnonzero(base.terminal)[0]
    init = np.zeros(5)
    init[t] = 1.0
    _bad(base, "initial", init, rf"initial\[{t}\]: probability 1.0 on a terminal state")
    init = np.full(5, 0.2)  # some mass on a terminal state, the rest elsewhere: refused too
    _bad(base, "initial", init, rf"initial\[{t}\]: probability 0.2 on a terminal state")
    _bad(base, "max_steps", 0, r"max_steps")
    _bad(base, "max_steps", 2.5, r"max_steps")
    _bad(base, "terminal", np.array([0, 2, 0, 0, 0]), r"terminal\[1\]: expected booleans")
    _bad(base, "combination", {"kind": "linear", "weights": [1, 1, 1]}, r"combination: 3 weights for 2")
    _bad(base, "combination", "{not json", r"combination: .{not json. is not valid JSON")
    assert base.replace(combination="sum").combination == qm.Linear([1, 1])
    _bad(base, "name", 7, r"name: expected a string")
    _bad(base, "prob", np.array(base.prob, dtype=object), r"prob: dtype object")


def test_arrays_are_read_only(base):
    with pytest.raises(ValueError):
        base.prob[0, 0, 0] = 1.0
    with pytest.raises(Exception):
        base.gamma = 0.5


@given(problems())
def test_save_load_round_trip_exactly(tmp_path_factory, p):
    path = tmp_path_factory.mktemp("rt") / "p.npz"
    p.save(path)
    q = qm.Problem.load(path)
    for k in ("next_state", "prob", "source_rewards", "terminal", "initial"):
        a, b = getattr(p, k), getattr(q, k)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
    assert (q.gamma, q.max_steps, q.name) == (p.gamma, p.max_steps, p.name)
    assert q.combination == p.combination


def test_file_layout_is_the_design_table(tmp_path, base):
    path = base.save(tmp_path / "p.npz")
    with np.load(path, allow_pickle=False) as z:
        assert set(z.files) == {"next_state", "prob", "source_rewards", "terminal", "initial", "gamma",
                                "combination", "max_steps", "name"}
        assert z["combination"].dtype.kind == "U" and z["combination"].ndim == 0
        assert json.loads(str(z["combination"])) == {"kind": "linear", "weights": [1.0, 1.0]}
        assert z["name"].ndim == 0 and z["gamma"].ndim == 0


def _write(path, **arrays):
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def test_load_refuses_pickles_missing_fields_and_garbage(tmp_path, base):
    arrays = base.to_arrays()
    p = tmp_path / "obj.npz"
    _write(p, **{**arrays, "name": np.array([{"evil": 1}], dtype=object)})
    with pytest.raises(qm.ProblemError, match="name: holds a pickled object"):
        qm.Problem.load(p)
    p = tmp_path / "pickle.npz"
    p.write_bytes(pickle.dumps(arrays))
    with pytest.raises(qm.ProblemError, match="not an .npz archive"):
        qm.Problem.load(p)
    p = tmp_path / "missing.npz"
    _write(p, **{k: v for k, v in arrays.items() if k != "terminal"})
    with pytest.raises(qm.ProblemError, match="terminal: missing"):
        qm.Problem.load(p)
    good = tmp_path / "good.npz"
    base.save(good)
    data = good.read_bytes()
    for cut in (10, len(data) // 2, len(data) - 5):
        t = tmp_path / f"trunc{cut}.npz"
        t.write_bytes(data[:cut])
        with pytest.raises(qm.ProblemError):
            qm.Problem.load(t)
    with pytest.raises(qm.ProblemError, match="no such file"):
        qm.Problem.load(tmp_path / "nope.npz")
    p = tmp_path / "shape.npz"
    _write(p, **{**arrays, "gamma": np.array([0.9, 0.9])})
    with pytest.raises(qm.ProblemError, match="gamma: expected a 0-d array"):
        qm.Problem.load(p)


def test_monotone_problem_cannot_be_saved(tmp_path, base):
    p = base.replace(combination=qm.Monotone(lambda r: r.sum(0), 2))
    with pytest.raises(qm.ProblemError, match="cannot be saved"):
        p.save(tmp_path / "m.npz")
    assert not (tmp_path / "m.npz").exists()


@given(problems())
def test_from_dense_and_mdptoolbox_round_trip(p):
    T = dense(p)
    S = p.S
    live = ~p.terminal
    T[~live, :, 0] = 1.0  # any row for terminal states
    # rewards per (s, a) so the dense form is exact even with repeated successors
    R = (p.prob * p.source_rewards).sum(axis=3)
    q = qm.Problem.from_dense(T, R, gamma=p.gamma, terminal=p.terminal, initial=p.initial, max_steps=p.max_steps)
    assert q.K <= S
    np.testing.assert_allclose(dense(q), dense(p) * live[:, None, None], atol=1e-15)
    v1 = qm.value_iteration(p, (p.prob * p.target_reward).sum(2)).q
    v2 = qm.value_iteration(q).q
    assert np.abs(v1 - v2).max() < 1e-8
    m = qm.Problem.from_mdptoolbox(T.transpose(1, 0, 2), [r for r in R], gamma=p.gamma, terminal=p.terminal,
                                   initial=p.initial)
    np.testing.assert_array_equal(m.prob, q.prob)
    np.testing.assert_array_equal(m.source_rewards, q.source_rewards)


def test_mdptoolbox_reward_shapes():
    T = np.zeros((2, 3, 3))
    T[:, :, 0] = 1.0
    for R in (np.arange(3.0), np.ones((3, 2)), np.ones((2, 3, 3))):
        p = qm.Problem.from_mdptoolbox(T, [R], gamma=0.9)
        assert p.source_rewards.shape == (1, 3, 2, 1)
    with pytest.raises(qm.ProblemError, match=r"R\[0\]"):
        qm.Problem.from_mdptoolbox(T, [np.ones(4)], gamma=0.9)


def test_lite_model_and_target_reward(base):
    assert base.lite_model.dtype == bool
    np.testing.assert_array_equal(base.lite_model, base.prob > 0)
    np.testing.assert_allclose(base.target_reward, base.source_rewards.sum(0))


def test_load_reads_members_in_chunks_and_keeps_every_byte(tmp_path, base, monkeypatch):
    import zipfile

    from qmanip.model import npz

    monkeypatch.setattr(npz, "_READ_CHUNK", 7)  # many chunks, none aligned to an item
    big = base.replace(name="chunked")
    f = big.save(tmp_path / "c.npz")
    for loaded in (qm.Problem.load(f), qm.Problem.from_npz_bytes(f.read_bytes())):
        for k in ("next_state", "prob", "source_rewards", "terminal", "initial"):
            np.testing.assert_array_equal(getattr(loaded, k), getattr(big, k))
            assert getattr(loaded, k).dtype == getattr(big, k).dtype
        assert loaded.name == "chunked" and loaded.gamma == big.gamma
    # a member cut short inside the zip (sizes in the headers still agree) is a clean error
    with zipfile.ZipFile(f) as zf:
        members = {i.filename: zf.read(i) for i in zf.infolist()}
    members["prob.npy"] = members["prob.npy"][:-3]
    bad = tmp_path / "short.npz"
    with zipfile.ZipFile(bad, "w") as zf:
        for name, data in members.items():
            zf.writestr(name, data)
    with pytest.raises(qm.ProblemError, match="prob: header says"):
        qm.Problem.load(bad)


@pytest.mark.parametrize("field, change", [
    ("next_state", lambda a: a.__setitem__((1, 0, 0), 99)),
    ("prob", lambda a: a.__setitem__((1, 0, 0), -0.25)),
    ("prob", lambda a: a.__setitem__((1, 0), a[1, 0] * 0.5)),
    ("source_rewards", lambda a: a.__setitem__((0, 1, 0, 0), np.nan)),
    ("initial", lambda a: a.__setitem__(0, 0.5)),
])
def test_construction_and_a_streamed_file_refuse_with_one_rule(tmp_path, base, field, change):
    """Each validation rule is written once (qmanip.model.validation): the same bad entry gives the
    same message on construction and when a file streams in, which names the file as well."""
    arrays = base.to_arrays()
    bad = np.array(arrays[field])
    change(bad)
    arrays[field] = bad
    with pytest.raises(qm.ProblemError) as built:
        qm.Problem(**{k: (str(v) if k in ("combination", "name") else v) for k, v in arrays.items()})
    f = tmp_path / "bad.npz"
    np.savez(f, **arrays)
    with pytest.raises(qm.ProblemError) as loaded:
        qm.Problem.load(f)
    assert str(loaded.value) == f"{built.value} in {f}", (str(built.value), str(loaded.value))
