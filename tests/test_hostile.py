"""Inputs that must not mislead: values too large for float64, hostile files, odd paths (#21)."""

import json

import numpy as np
import pytest
from hypothesis import given, strategies as st

import qmanip as qm
from qmanip.cli import main
from qmanip.errors import ProblemError
from qmanip.bounds.intervals import IntervalModel
from qmanip.model.problem import VALUE_LIMIT
from brute import make_problem


def _chain(S=3, reward=1.0, gamma=0.9, combination=None, K=1):
    nxt = np.tile(np.arange(S)[:, None, None], (1, 1, K))
    prob = np.zeros((S, 1, K))
    prob[:, :, 0] = 1.0
    rew = np.full((1, S, 1, K), reward, dtype=np.float64)
    return dict(next_state=nxt, prob=prob, source_rewards=rew, terminal=np.zeros(S, bool), initial=np.eye(S)[0],
                gamma=gamma, combination=combination)


@pytest.mark.parametrize("case, field", [
    (dict(reward=1e306, gamma=0.999), "source_rewards"),
    (dict(reward=1e150, gamma=1 - 1e-15), None),   # 1e150 * 1e30 is fine
    (dict(reward=1e290, gamma=1 - 1e-15), "source_rewards"),
    (dict(reward=1.0, combination={"kind": "noisy", "base": {"kind": "linear", "weights": [1]}, "low": -1e308, "high": 1e308}),
     "combination.low/high"),
    (dict(reward=1e10, combination={"kind": "power", "weights": [1], "exponent": 31}), "combination.exponent"),
])
def test_values_beyond_float64_are_refused_naming_the_field(case, field):
    if field is None:
        p = qm.Problem(**_chain(**case))
        assert all(np.isfinite(qm.compute_bounds(p, m).ub).all() for m in ("qm", "mqm"))
        return
    with pytest.raises(ProblemError, match=field.replace(".", r"\.")):
        qm.Problem(**_chain(**case))


def test_huge_rewards_on_unread_slots_do_not_refuse_a_problem():
    kw = _chain(K=2)
    kw["source_rewards"][..., 1] = 1e306    # probability-0 slots
    p = qm.Problem(**kw)
    assert np.isfinite(qm.mqm_bounds(p).ub).all()


@st.composite
def near_the_limit(draw):
    """Awkward problems rescaled so that |R| / (1 - gamma)^2 sits just below the limit or just above it."""
    p = make_problem(np.random.default_rng(draw(st.integers(0, 2**32 - 1))), draw(st.integers(2, 5)),
                     draw(st.integers(1, 3)), draw(st.integers(1, 3)), 1, draw(st.sampled_from([0.5, 0.9, 0.999])),
                     draw(st.integers(0, 1)))
    m = float(np.abs(p.source_rewards).max()) or 1.0
    factor = draw(st.sampled_from([0.5, 0.99, 1.01, 10.0]))
    target = factor * VALUE_LIMIT * (1 - p.gamma) ** 2
    return p, target / m, draw(st.sampled_from([1, 2, 5, 1_000_000])), draw(st.sampled_from(["qm", "mqm", "iqm"]))


@given(case=near_the_limit())
def test_near_the_float64_limit_bounds_are_finite_or_the_problem_is_refused(case):
    p, scale, sweeps, method = case
    try:
        q = p.replace(source_rewards=p.source_rewards * scale)
    except ProblemError as exc:
        assert "source_rewards" in str(exc)
        return
    kw = {"intervals": IntervalModel.widened(q, 0.05)} if method == "iqm" else {}
    b = qm.compute_bounds(q, method, max_sweeps=sweeps, stop="tolerance", **kw)
    pr = qm.prune(q, b)
    assert np.isfinite(b.ub).all() and np.isfinite(b.lb).all() and np.isfinite(b.margin)
    assert np.isfinite(pr.zero_shot_tol) and np.isfinite(pr.value_scale)
    assert not pr.zero_shot or pr.zero_shot_epsilon <= 1e-6 * pr.value_scale


def test_a_user_start_too_large_is_an_error_not_sound_bounds():
    p = qm.Problem(**_chain())
    with pytest.raises(ValueError, match="start.ub0: values up to 1e.308 leave no room"):
        qm.qm_bounds(p, start=(np.full((3, 1), 1e308), np.full((3, 1), -1e308)), max_sweeps=1, stop="tolerance")


def test_json_output_is_strict_json(tmp_path, capsys):
    f = qm.Problem(**_chain()).save(tmp_path / "p.npz")
    for cmd in (["bounds", str(f), "--json"], ["solve", str(f), "--json"]):
        assert main(cmd) == 0
        json.loads(capsys.readouterr().out.strip().splitlines()[-1],
                   parse_constant=lambda c: pytest.fail(f"{c} is not JSON"))


def test_a_user_combination_whose_bounds_overflow_is_an_error_not_sound_bounds():
    """User code cannot be bounded ahead: the bounds it leads to are checked instead."""
    import warnings

    f = qm.Monotone(lambda r: np.exp(700.0 * r[0]) - 1.0, n_sources=1)
    p = qm.Problem(**_chain(reward=1.0, combination=f))
    with warnings.catch_warnings(), np.errstate(over="ignore"):
        warnings.simplefilter("ignore")
        with pytest.raises(ProblemError, match="mqm bounds: ub is not finite"):
            qm.mqm_bounds(p, stop="tolerance")


# ---- hostile files --------------------------------------------------------------------------------
def _member(zf, name, shape, dtype, head=b"", fill=None, chunk=1 << 22):
    """A ``.npy`` member claiming ``shape``/``dtype``, holding ``head`` then ``fill`` (one element's
    value, default 0) repeated: compressed, a few hundred megabytes of it take a few hundred kilobytes."""
    import io
    import zipfile

    dtype = np.dtype(dtype)
    buf = io.BytesIO()
    np.lib.format.write_array_header_2_0(buf, {"descr": np.lib.format.dtype_to_descr(dtype), "fortran_order": False,
                                               "shape": shape})
    total = int(np.prod(shape)) * dtype.itemsize
    with zf.open(name + ".npy", "w", force_zip64=True) as fh:
        fh.write(buf.getvalue())
        fh.write(head)
        left = total - len(head)
        zeros = bytes(chunk) if fill is None else np.full(chunk // dtype.itemsize, fill, dtype).tobytes()
        while left > 0:
            fh.write(zeros[:min(chunk, left)])
            left -= chunk


def _hostile(path, big: dict, small_shapes: dict | None = None):
    """A Problem file with the members of a small valid problem, except ``big``: ``{name: (shape,
    dtype, head)}`` written as zero-filled compressed members."""
    import zipfile

    base = qm.Problem(**_chain(S=4)).to_arrays()
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        for name, arr in base.items():
            if name in big:
                _member(zf, name, *big[name])
            else:
                with zf.open(name + ".npy", "w") as fh:
                    np.lib.format.write_array(fh, np.asarray(arr), allow_pickle=False)
    return path


def _peak_load(path):
    """``(peak RSS in MB, stderr)`` of a fresh process that loads ``path`` through the CLI."""
    import subprocess
    import sys

    # VmHWM is this process's own peak; ru_maxrss would carry the forking parent's across exec
    code = ("import sys\nfrom qmanip.cli import main\nrc = main(['bounds', sys.argv[1]])\n"
            "hwm = [l for l in open('/proc/self/status') if l.startswith('VmHWM')][0]\n"
            "print(int(hwm.split()[1]) / 1024)\nsys.exit(rc)")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, timeout=120)
    return float(out.stdout.strip().splitlines()[-1]), out.stderr.strip(), out.returncode


@pytest.mark.parametrize("big, says", [
    # next_state claims 400 MB while prob keeps the small problem's shape: refused on the headers
    ({"next_state": ((25_000_000, 1, 1), "<i8", b"")}, "prob: shape (4, 1, 1) differs"),
    # a combination of 200,000 characters (a JSON nest 100,000 deep would be one): refused on its header
    ({"combination": ((), "<U200000", b"")}, "combination: a string of 200,000 characters; at most 65,536"),
    # every shape agrees, and the zero start distribution is refused while it is streamed
    pytest.param({"next_state": ((25_000_000, 1, 1), "<i8", b""), "prob": ((25_000_000, 1, 1), "<f8", b""),
      "source_rewards": ((1, 25_000_000, 1, 1), "<f8", b""), "terminal": ((25_000_000,), "|b1", b""),
      "initial": ((25_000_000,), "<f8", b"")}, "initial: sums to 0.0, expected 1", marks=pytest.mark.slow),
    # a valid start, zero probability rows: refused at the first row
    pytest.param({"next_state": ((25_000_000, 1, 1), "<i8", b""), "prob": ((25_000_000, 1, 1), "<f8", b""),
      "source_rewards": ((1, 25_000_000, 1, 1), "<f8", b""), "terminal": ((25_000_000,), "|b1", b""),
      "initial": ((25_000_000,), "<f8", np.float64(1).tobytes())}, "prob[0, 0]: row sums to 0.0",
                 marks=pytest.mark.slow),
    # valid start and rows (400 MB each), the first successor out of range: refused at the first chunk
    pytest.param({"next_state": ((25_000_000, 1, 1), "<i8", np.int64(7 * 10**9).tobytes()),
      "prob": ((25_000_000, 1, 1), "<f8", b"", 1.0), "source_rewards": ((1, 25_000_000, 1, 1), "<f8", b""),
      "terminal": ((25_000_000,), "|b1", b""), "initial": ((25_000_000,), "<f8", np.float64(1).tobytes())},
     "next_state[0, 0, 0]: 7000000000 is out of range", marks=pytest.mark.slow),
])
def test_a_hostile_file_is_refused_before_it_takes_memory(tmp_path, big, says):
    f = _hostile(tmp_path / "bomb.npz", big)
    assert f.stat().st_size < 5_000_000
    peak, err, rc = _peak_load(f)
    assert rc == 2 and says in err and "Traceback" not in err
    assert peak < 200, f"peak RSS {peak:.0f} MB before the error"


def test_a_file_larger_than_the_memory_available_is_refused_naming_the_size(tmp_path, monkeypatch, capsys):
    """The arrays' total (from the headers) is compared with the memory left before any is read."""
    from qmanip import _memory

    f = make_problem(np.random.default_rng(0), 20_000, 4, 3, 2, 0.9, 1).save(tmp_path / "p.npz")
    monkeypatch.setattr(_memory, "available_bytes", lambda: 1 << 20)
    with pytest.raises(MemoryError, match=r"p.npz: its arrays needs [\d.]+ MiB, more than the 1 MiB"):
        qm.Problem.load(f)
    assert main(["bounds", str(f)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "out of memory" in err[0] and "MiB" in err[0]


def test_paths_that_are_not_regular_files_say_what_they_are(tmp_path):
    import os

    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    for path, says in ((tmp_path, "is a directory"), (fifo, "is a FIFO"), ("/dev/zero", "is a character device"),
                       (tmp_path / "none.npz", "no such file")):
        with pytest.raises(ProblemError, match=says):
            qm.Problem.load(path)


# ---- combination specs ----------------------------------------------------------------------------
@pytest.mark.parametrize("spec, says", [
    ('{"kind": "noisy", "base": ' * 100_000 + "{}" + "}" * 100_000, "at most 65,536"),
    ('{"kind": "noisy", "base": ' * 2000 + "{}" + "}" * 2000, "nested more than 8 deep"),
    ("[" * 50 + "]" * 50, "nested more than 8 deep"),
    ('{"kind": "linear", "weights": ["1", "2"]}', r"weights\[0\]: expected a number, got '1' \(str\)"),
    ('{"kind": "linear", "weights": [true, false]}', r"weights\[0\]: expected a number, got True \(bool\)"),
    ('{"kind": "linear", "weights": "12"}', "weights must be a list of numbers"),
    ('{"kind": "power", "weights": [1], "exponent": "3"}', r"exponent: expected a number, got '3' \(str\)"),
    ('{"kind": "noisy", "base": {"kind": "linear", "weights": [1]}, "low": "0", "high": 1}', "combination.low"),
    ({"kind": "noisy", "base": {"kind": "noisy", "base": {"kind": "noisy"}}, "low": 0, "high": 1},
     "cannot wrap another noisy one"),
])
def test_combination_specs_are_limited_and_typed(spec, says):
    with pytest.raises(ProblemError, match=says):
        qm.model.combine.combination_from_spec(spec)


def test_a_deep_dict_spec_does_not_recurse():
    spec: dict = {"kind": "linear", "weights": [1]}
    for _ in range(100_000):
        spec = {"kind": "noisy", "base": spec, "low": 0, "high": 0}
    with pytest.raises(ProblemError, match="cannot wrap another noisy one"):
        qm.model.combine.combination_from_spec(spec)


@pytest.mark.parametrize("argv, says", [
    (["make", "random", "--states", "100000000"], r"random: S=100,000,000, A=9, K=9, 2 sources needs [\d.]+ (GiB|TiB)"),
    (["make", "grid", "--side", "100000"], r"grid: side 100,000 \(10,000,000,000 cells\) needs [\d.]+ TiB"),
])
def test_make_checks_the_size_of_a_request_before_it_allocates(tmp_path, capsys, argv, says):
    import re

    assert main(argv + ["--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.search(says, err[0]), err
    assert not (tmp_path / "x.npz").exists()


def test_a_full_disk_names_the_file(tmp_path, capsys, monkeypatch):
    import errno

    def full(*args, **kwargs):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(np, "savez", full)
    out = tmp_path / "r.npz"
    assert main(["make", "random", "--states", "10", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"qmanip: error: {out}: No space left on device"
    assert not out.exists() and not list(tmp_path.iterdir())


def test_out_is_created_exclusively_unless_forced(tmp_path, capsys, monkeypatch):
    """A file that appears at --out while the command runs is left alone (and said so); --force replaces."""
    from qmanip.solve import solvers as solve

    f = qm.Problem(**_chain()).save(tmp_path / "p.npz")
    out = tmp_path / "b.npz"
    real = solve.source_variants

    def meanwhile(*a, **k):  # someone else writes --out while the bounds are computed
        out.write_bytes(b"theirs")
        return real(*a, **k)
    monkeypatch.setattr(qm.bounds.start, "source_variants", meanwhile)
    assert main(["bounds", str(f), "--method", "mqm", "--stop", "tolerance", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"{out}: exists (created while this command ran); pass --force" in err
    assert out.read_bytes() == b"theirs" and [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    assert main(["bounds", str(f), "--method", "mqm", "--stop", "tolerance", "--out", str(out), "--force"]) == 0
    assert out.read_bytes()[:2] == b"PK"


# ---- processes ------------------------------------------------------------------------------------
def _children(pid: int) -> list[int]:
    """Live (not zombie) processes whose parent is ``pid``, from /proc."""
    import os

    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                stat = open(f"/proc/{d}/stat").read()
            except OSError:
                continue
            state, ppid = stat.rsplit(")", 1)[1].split()[:2]
            if int(ppid) == pid and state != "Z":
                out.append(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        state = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.slow
def test_a_killed_driver_leaves_no_worker_behind(tmp_path):
    """SIGKILL the driver of ``reproduce`` while its loky workers run: they (and loky's resource
    tracker) are gone within a few seconds, not after loky's idle timeout."""
    import os
    import signal
    import subprocess
    import sys
    import time

    drv = subprocess.Popen([sys.executable, "-c", "from qmanip.cli import main; main()", "reproduce", "gridworlds", "--workers", "2",
                            "--no-progress", "--out", str(tmp_path / "runs")],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.time() + 60
        kids: list[int] = []
        while time.time() < deadline and len(kids) < 2:
            time.sleep(0.5)
            kids = _children(drv.pid)
        assert len(kids) >= 2, f"the workers never started ({kids})"
        time.sleep(2.0)  # the workers are busy with units now
        kids = _children(drv.pid)
        os.kill(drv.pid, signal.SIGKILL)
        drv.wait()
        # a few seconds idle; more on a busy machine, where a worker may still be importing
        deadline = time.time() + 30
        while time.time() < deadline and any(_alive(k) for k in kids):
            time.sleep(0.2)
        assert not [k for k in kids if _alive(k)], "workers outlived their driver"
    finally:
        for k in set(_children(drv.pid)) | set(kids):
            if _alive(k):
                os.kill(k, signal.SIGKILL)
        if drv.poll() is None:
            drv.kill()


def test_a_worker_whose_driver_died_before_it_started_exits():
    """The driver passes its pid: a worker whose initializer runs only after the driver is gone
    (still importing when it was killed) exits at once instead of waiting for work forever."""
    import subprocess
    import sys

    code = ("import os, time\nfrom qmanip.experiments.runner import _exit_with_parent\n"
            "_exit_with_parent(driver=os.getppid() + 10**7)\ntime.sleep(30)\n")
    done = subprocess.run([sys.executable, "-c", code], timeout=20, capture_output=True, text=True)
    assert (done.returncode, done.stderr) == (1, "")  # os._exit(1) from the watch, not an error


# ---- quiet refusals -------------------------------------------------------------------------------
def _raw_problem_files(root):
    """Problem files that validation refuses, written member by member (Problem.save would refuse
    them first): ``{name: path}``."""
    import json as _json

    base = qm.domains.make("dollar-euro", sbf=2).to_arrays()

    def write(name, **change):
        arrays = {**base, **change}
        np.savez(root / f"{name}.npz", **arrays)
        return root / f"{name}.npz"
    rows = base["prob"].copy()
    rows[1, 0] *= 0.5
    lin = lambda w: np.array(_json.dumps({"kind": "linear", "weights": w}))  # noqa: E731
    return {
        "weights": write("weights", combination=lin([1e308, 1e308])),
        "one weight": write("one-weight", combination=lin([1e308, 1.0])),
        "noise": write("noise", combination=np.array(_json.dumps({"kind": "noisy", "base": {"kind": "linear",
                       "weights": [1, 1]}, "low": -1e308, "high": 1e308}))),
        "power": write("power", combination=np.array(_json.dumps({"kind": "power", "weights": [1e200, 1e200],
                       "exponent": 3}))),
        "rewards": write("rewards", source_rewards=base["source_rewards"] * 1e306),
        "gamma": write("gamma", gamma=np.array(1.5)),
        "gamma next to 1": write("gamma-near", gamma=np.array(1 - 1e-16)),
        "rows": write("rows", prob=rows),
    }


@pytest.mark.slow
def test_every_refusal_of_bounds_solve_and_learn_is_quiet_under_W_error(tmp_path):
    """No NumPy or Python warning before a clean refusal (#35): each refusal runs in a process started
    with ``-W error``, where a warning would end it with a traceback instead of the one-line error."""
    import subprocess
    import sys

    files = _raw_problem_files(tmp_path)
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"PK\x03\x04 not really")
    cases = []
    for what, f in files.items():
        for cmd in (["bounds", str(f)], ["solve", str(f)], ["learn", str(f), "--seeds", "1", "--steps", "20"]):
            cases.append((what, cmd))
    cases += [("junk", ["bounds", str(junk)]), ("junk", ["solve", str(junk)]),
              ("junk", ["learn", str(junk), "--seeds", "1"]), ("missing", ["solve", str(tmp_path / "none.npz")]),
              ("width", ["bounds", "dollar-euro", "--sbf", "2", "--method", "imqm", "--width", "2"]),
              ("sbf", ["learn", "dollar-euro", "--sbf", "99", "--seeds", "1"]),
              ("eval-every", ["learn", "dollar-euro", "--sbf", "2", "--steps", "10", "--eval-every", "100"]),
              ("seed on a file", ["bounds", str(files["rows"]).replace("rows", "junk"), "--seed", "0"])]
    code = ("import io, json, sys, contextlib\nfrom qmanip.cli import main\nout = []\n"
            "for argv in json.loads(sys.argv[1]):\n    err = io.StringIO()\n"
            "    with contextlib.redirect_stderr(err):\n        try:\n            rc = main(argv)\n"
            "        except SystemExit as exc:\n            rc = exc.code\n"
            "    out.append((rc, err.getvalue()))\nprint(json.dumps(out))")
    done = subprocess.run([sys.executable, "-W", "error", "-c", code, json.dumps([c for _, c in cases])],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    results = json.loads(done.stdout.strip().splitlines()[-1])
    for (what, argv), (rc, err) in zip(cases, results):
        lines = err.strip().splitlines()
        assert rc == 2, (what, argv, rc, err)
        assert len(lines) == 1 and lines[0].startswith("qmanip: error: "), (what, argv, err)
        assert "Warning" not in err and "Traceback" not in err, (what, argv, err)
    assert done.stderr == ""
