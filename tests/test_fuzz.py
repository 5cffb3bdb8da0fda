"""Malformed Problem files and arrays: always a clean ProblemError (exit status 2 on the CLI),
never another exception, never a partial result file. Every fuzzed input is classified by an
oracle written from DESIGN section 2 independently of qmanip's validation: an input the oracle
calls invalid must raise, one it calls valid must load and round-trip unchanged."""

import io
import json
import os
import warnings
import zipfile

import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

import qmanip as qm
from qmanip.cli import main
from qmanip.gym import from_gymnasium
from brute import ToyText, make_problem, toy_text_model

BASE = make_problem(np.random.default_rng(0), 5, 3, 2, 2, 0.9, 1).to_arrays()
FIELDS = list(BASE)


def _npz(arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


GOOD = _npz(BASE)

values = st.one_of(
    st.sampled_from([np.nan, np.inf, -np.inf, -1.0, 2.0, 1e300, -7, 0, 5, 10**12]),
    st.floats(allow_nan=True, allow_infinity=True),
)


@st.composite
def mutated(draw):
    arrays = {k: np.array(v) for k, v in BASE.items()}
    for _ in range(draw(st.integers(1, 3))):
        field = draw(st.sampled_from(FIELDS))
        kind = draw(st.sampled_from(["value", "shape", "dtype", "object", "delete", "scalar", "json",
                                     "transpose", "string"]))
        a = arrays.get(field)
        if a is None:
            continue
        if kind == "value" and a.size and a.dtype.kind in "fiub":
            flat = a.astype(np.float64).ravel()
            flat[draw(st.integers(0, flat.size - 1))] = draw(values)
            with np.errstate(all="ignore"):
                arrays[field] = flat.reshape(a.shape).astype(a.dtype) if a.dtype.kind == "f" else \
                    np.nan_to_num(flat, nan=-1, posinf=10**9, neginf=-10**9).reshape(a.shape).astype(np.int64)
        elif kind == "shape":
            arrays[field] = np.zeros(tuple(draw(st.lists(st.integers(0, 6), max_size=4))), dtype=a.dtype)
        elif kind == "dtype":
            dtype = draw(st.sampled_from([np.float32, np.int8, np.uint64, np.complex128, np.bool_, "U3", "S2",
                                          np.float16]))
            try:
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    arrays[field] = a.astype(dtype)
            except (ValueError, TypeError, OverflowError):
                arrays[field] = np.zeros(a.shape, dtype=dtype)
        elif kind == "object":
            arrays[field] = np.array([{"x": 1}, None], dtype=object)
        elif kind == "delete":
            del arrays[field]
        elif kind == "scalar":
            arrays[field] = np.array(draw(st.one_of(st.floats(allow_nan=True), st.integers(-5, 10**6), st.text(max_size=5))))
        elif kind == "json":
            arrays[field] = np.array(draw(st.sampled_from([
                "{", "[]", "null", '{"kind": "linear"}', '{"kind": "linear", "weights": "ab"}',
                '{"kind": "linear", "weights": [1, 2, 3]}', '{"kind": "power", "weights": [1, 1], "exponent": -1}',
                '{"kind": "noisy", "base": 3, "low": 0, "high": 1}', '{"kind": "noisy", "base": {"kind": "linear", '
                '"weights": [1, 1]}, "low": 1, "high": 0}', json.dumps({"kind": "linear", "weights": [1e400, 1]})])))
        elif kind == "transpose" and a.ndim >= 2:
            arrays[field] = np.ascontiguousarray(a.swapaxes(0, -1))
        elif kind == "string":
            arrays[field] = np.array("not an array")
    return arrays


@st.composite
def damaged_bytes(draw):
    data = bytearray(GOOD)
    how = draw(st.sampled_from(["truncate", "flip", "garbage", "header"]))
    if how == "truncate":
        return bytes(data[:draw(st.integers(0, len(data) - 1))])
    if how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(data) - 1))
            data[i] ^= draw(st.integers(1, 255))
        return bytes(data)
    if how == "header":  # a valid zip whose .npy header claims a huge shape
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w") as z:
            for k, v in BASE.items():
                b = io.BytesIO()
                np.save(b, v)
                raw = b.getvalue()
                if k == "prob":
                    raw = raw.replace(b"(5, 3, 2)", b"(99999999, 99999, 2)")
                z.writestr(k + ".npy", raw)
        return buf.getvalue()
    return draw(st.binary(max_size=400))


_FIELDS = ("next_state", "prob", "source_rewards", "terminal", "initial", "gamma", "combination", "max_steps", "name")


def _finite_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x)


def _spec_ok(spec, n: int, noisy_ok: bool = True) -> bool:
    """Whether a parsed combination spec is valid for ``n`` sources (DESIGN section 2)."""
    if not isinstance(spec, dict):
        return False
    kind = spec.get("kind")
    if kind in ("linear", "power"):
        w = spec.get("weights")
        if not isinstance(w, list) or len(w) != n or not all(_finite_number(x) for x in w):
            return False
        if kind == "power":
            e = spec.get("exponent")
            return all(x >= 0 for x in w) and _finite_number(e) and e > 0
        return True
    if kind == "noisy" and noisy_ok:
        lo, hi = spec.get("low"), spec.get("high")
        return _spec_ok(spec.get("base"), n, False) and _finite_number(lo) and _finite_number(hi) and lo <= hi
    return False


def expected_valid(a: dict) -> bool:
    """The oracle: is this set of arrays a valid Problem file?"""
    if any(k not in a or a[k].dtype.hasobject for k in _FIELDS):
        return False
    ns, pr, rw, te, ini = (a[k] for k in _FIELDS[:5])
    if ns.dtype.kind not in "iu" or ns.ndim != 3 or min(ns.shape) < 1:
        return False
    S = ns.shape[0]
    if pr.dtype.kind not in "fiu" or pr.shape != ns.shape or rw.dtype.kind not in "fiu" or rw.ndim != 4 \
            or rw.shape[0] < 1 or rw.shape[1:] != ns.shape or te.dtype.kind not in "biu" or te.shape != (S,) \
            or ini.dtype.kind not in "fiu" or ini.shape != (S,):
        return False
    if te.dtype.kind != "b" and not np.isin(te, [0, 1]).all():
        return False
    if ((ns < 0) | (ns >= S)).any():
        return False
    term = te.astype(bool)
    p, r, i = pr.astype(np.float64), rw.astype(np.float64), ini.astype(np.float64)
    if not (np.isfinite(p).all() and (p >= 0).all() and np.isfinite(r).all() and np.isfinite(i).all()):
        return False
    if ((np.abs(p.sum(axis=2) - 1.0) > 1e-9) & ~term[:, None]).any():
        return False
    if (i < 0).any() or abs(i.sum() - 1.0) > 1e-9 or (i[term] > 0).any():
        return False
    g, m, name, comb = a["gamma"], a["max_steps"], a["name"], a["combination"]
    if any(x.ndim != 0 for x in (g, m, name, comb)):
        return False
    if g.dtype.kind not in "fiu" or not 0 < float(g) < 1:
        return False
    if m.dtype.kind not in "fiu" or not np.isfinite(float(m)) or float(m) != int(float(m)) or \
            not 1 <= int(m.item() if m.dtype.kind in "iu" else float(m)) <= 2**62:
        return False
    if name.dtype.kind != "U" or comb.dtype.kind != "U":
        return False
    try:
        spec = json.loads(str(comb))
    except json.JSONDecodeError:
        return False
    if not _spec_ok(spec, rw.shape[0]):
        return False
    return _fits_float64(spec, r, (p > 0) & ~term[:, None, None], float(g))


def _fits_float64(spec: dict, r: np.ndarray, read: np.ndarray, gamma: float) -> bool:
    """The overflow rule (#21), written out in plain floats: the largest value the bounds can reach,
    ``B / (1 - gamma)^2`` for the target's per-step ``|R|`` ``B`` over the slots a backup reads (for a
    power also ``(inner / (1 - gamma))^p``), noise included, is at most 1e300."""
    import math

    mags = np.array([np.abs(x[read]).max(initial=0.0) for x in r])
    noise = 0.0
    if spec["kind"] == "noisy":
        noise, spec = max(abs(spec["low"]), abs(spec["high"])), spec["base"]
    h = 1.0 / (1.0 - gamma) ** 2
    if spec["kind"] == "linear":
        base = float(np.abs(np.array(spec["weights"], float)) @ mags)
    else:
        inner, e = float(np.array(spec["weights"], float) @ mags), float(spec["exponent"])
        if inner == 0:
            base = 0.0
        else:
            logs = max(e * (math.log(inner) + 0.5 * math.log(h)), e * math.log(inner) + math.log(h))
            if logs - math.log(h) > 700:
                return False
            base = math.exp(logs - math.log(h))
    return (base + noise) * h <= 1e300 if math.isfinite((base + noise) * h) else False


def _classified_load(data: bytes, valid: bool | None):
    """Load ``data``; a valid input must load and round-trip, an invalid one must raise
    (``valid=None``: either, but a load must round-trip)."""
    try:
        p = qm.Problem.from_npz_bytes(data, "fuzz.npz")
    except qm.ProblemError:
        assert valid is not True, "a valid Problem file was refused"
        return None
    assert valid is not False, "an invalid Problem file was accepted"
    again = qm.Problem.from_npz_bytes(_npz(p.to_arrays()), "again.npz")
    for k, v in p.to_arrays().items():
        np.testing.assert_array_equal(again.to_arrays()[k], v)
    return p


@settings(max_examples=int(os.environ.get("QMANIP_FUZZ", "300")), suppress_health_check=list(HealthCheck))
@given(mutated())
def test_malformed_arrays_in_files(arrays):
    p = _classified_load(_npz(arrays), expected_valid(arrays))
    if p is not None:  # loaded: the same numbers as the file
        np.testing.assert_array_equal(p.prob, arrays["prob"].astype(np.float64))


def test_the_oracle_accepts_the_base_and_refuses_each_kind_of_damage():
    assert expected_valid(BASE)
    _classified_load(GOOD, True)
    for field, value in (("gamma", np.array(1.0)), ("initial", np.eye(5)[np.flatnonzero(BASE["terminal"])[0]]),
                         ("next_state", BASE["next_state"] + 5), ("combination", np.array('{"kind": "power"}')),
                         ("max_steps", np.array(2.5)), ("terminal", BASE["terminal"].astype(np.float64))):
        bad = {**BASE, field: value}
        assert not expected_valid(bad), field
        _classified_load(_npz(bad), False)


@settings(max_examples=int(os.environ.get("QMANIP_FUZZ", "300")), suppress_health_check=list(HealthCheck))
@given(damaged_bytes())
def test_damaged_files(data):
    # truncated, garbage and oversized-header files are invalid; a flipped byte is caught by the
    # zip CRC or lands where it changes nothing: if it loads, it must be the original problem
    p = _classified_load(data, None if len(data) == len(GOOD) else False)
    if p is not None:
        for k, v in p.to_arrays().items():
            np.testing.assert_array_equal(v, BASE[k])


@settings(max_examples=int(os.environ.get("QMANIP_FUZZ", "300")), suppress_health_check=list(HealthCheck))
@given(mutated())
def test_malformed_arrays_given_directly(arrays):
    fields = dict(arrays)
    for k in ("gamma", "max_steps", "name", "combination"):
        if k in fields and isinstance(fields[k], np.ndarray) and fields[k].ndim == 0:
            fields[k] = fields[k].item() if fields[k].dtype.kind != "U" else str(fields[k])
    # the constructor has defaults where a file has none: combination (the sum), max_steps, name
    n = arrays["source_rewards"].shape[0] if "source_rewards" in arrays and arrays["source_rewards"].ndim else 1
    defaults = {"combination": np.array(json.dumps({"kind": "linear", "weights": [1.0] * max(n, 1)})),
                "max_steps": np.array(100), "name": np.array("problem")}
    valid = expected_valid({**defaults, **arrays})
    try:
        qm.Problem(**fields)
    except qm.ProblemError:
        assert not valid, "valid arrays were refused"
    except TypeError as exc:  # a missing field is a missing constructor argument
        assert "missing" in str(exc) or "required" in str(exc)
        assert not valid
    else:
        assert valid, "invalid arrays were accepted"


@settings(max_examples=300, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.one_of(mutated().map(_npz), damaged_bytes()), st.sampled_from(["bounds", "solve"]))
def test_cli_exits_2_and_writes_nothing(tmp_path_factory, data, command):
    d = tmp_path_factory.mktemp("fz")
    f = d / "p.npz"
    f.write_bytes(data)
    out = d / "out.npz"
    try:
        qm.Problem.load(f)
        valid = True
    except qm.ProblemError:
        valid = False
    code = main([command, str(f), "--out", str(out)])
    if valid:
        assert code == 0 and out.exists()
    else:
        assert code == 2 and not out.exists()
    assert not [p for p in d.iterdir() if p.name.startswith(".")], "a temporary file was left behind"


# --------------------------------------------------------------------------------------
# Malformed toy-text models for from_gymnasium: always a ProblemError naming the place
# --------------------------------------------------------------------------------------
def _toy_model(S=4, A=2):
    """A valid ``P`` on ``S`` states; the last state is entered with terminated=True."""
    rng = np.random.default_rng(3)

    def entries(s, a):
        succ = rng.choice(S, size=2, replace=False)
        return [(0.5, int(j), float(rng.standard_normal()), bool(j == S - 1)) for j in succ]
    return toy_text_model(S, A, entries)


BAD_PROBS = [np.nan, np.inf, -np.inf, -0.5, 1.5, "p", None, 1j]
BAD_STATES = [-1, 4, 1.0, "1", None, True, np.float64(2.0), 10**30]
BAD_REWARDS = [np.nan, np.inf, -np.inf, "r", None, 1j]


@st.composite
def broken_model(draw):
    P = _toy_model()
    s = draw(st.integers(0, 2))  # a non-terminal state
    a = draw(st.integers(0, 1))
    kind = draw(st.sampled_from(["row", "action", "entries", "arity", "prob", "state", "reward", "sum", "empty"]))
    entries = P[s][a]
    i = draw(st.integers(0, len(entries) - 1))
    p, s2, r, done = entries[i]
    if kind == "row":
        P[s] = draw(st.sampled_from([None, [], "row", 3, [entries]]))
    elif kind == "action":
        del P[s][a]
    elif kind == "entries":
        P[s][a] = draw(st.sampled_from([None, 1.0, "entries", {0: entries[0]}]))
    elif kind == "arity":
        entries[i] = draw(st.sampled_from([(p, s2), (p,), (), p, None]))
    elif kind == "prob":
        entries[i] = (draw(st.sampled_from(BAD_PROBS)), s2, r, done)
    elif kind == "state":
        entries[i] = (p, draw(st.sampled_from(BAD_STATES)), r, done)
    elif kind == "reward":
        entries[i] = (p, s2, draw(st.sampled_from(BAD_REWARDS)), done)
    elif kind == "sum":
        entries[i] = (draw(st.sampled_from([0.1, 0.9, 0.75])), s2, r, done)
    else:
        P[s][a] = []
    return P, kind


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(broken_model())
def test_from_gymnasium_malformed_models_raise_problem_error(case):
    P, kind = case
    try:
        from_gymnasium(ToyText(P, 4, 2), gamma=0.9)
    except qm.ProblemError as exc:
        assert "env.P[" in str(exc) or kind in ("reward", "sum", "empty"), (kind, str(exc))
    else:
        raise AssertionError(f"{kind}: a malformed model was accepted")


def test_from_gymnasium_the_unbroken_model_is_accepted():
    p = from_gymnasium(ToyText(_toy_model(), 4, 2), gamma=0.9)
    assert p.terminal.tolist() == [False, False, False, True]
