import json
import subprocess
import sys

import numpy as np
import pytest

import qmanip as qm
from qmanip.cli import main
from brute import brute_vi, make_problem


@pytest.fixture
def pfile(tmp_path):
    p = make_problem(np.random.default_rng(4), 8, 3, 3, 2, 0.9, 1)
    return p, p.save(tmp_path / "p.npz")


def test_solve_writes_the_named_keys(pfile, tmp_path, capsys):
    p, f = pfile
    out = tmp_path / "q.npz"
    assert main(["solve", str(f), "--out", str(out)]) == 0
    with np.load(out, allow_pickle=False) as z:
        assert {"q", "q_star", "q_mu", "error"} <= set(z.files)
        assert z["q_star"].shape == z["q_mu"].shape == (2, 8, 3)
        assert np.abs(z["q"] - brute_vi(p, p.target_reward)).max() <= float(z["error"])


@pytest.mark.parametrize("method", ["qm", "mqm"])
def test_bounds_json_and_file(pfile, tmp_path, capsys, method):
    p, f = pfile
    out = tmp_path / "b.npz"
    assert main(["bounds", str(f), "--method", method, "--json", "--out", str(out)]) == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    for k in ("states", "actions", "kept", "pruned_fraction", "zero_shot", "iterations", "seconds", "sound"):
        assert k in js
    assert js["states"] == 8 and js["actions"] == 3
    with np.load(out, allow_pickle=False) as z:
        assert {"ub", "lb", "keep", "iterations", "margin", "sound"} <= set(z.files)
        Q = brute_vi(p, p.target_reward)
        assert (z["ub"] >= Q - 1e-11).all() and (z["lb"] <= Q + 1e-11).all()
        assert int(z["keep"].sum()) == js["kept"] + p.terminal.sum() * p.A


def test_bad_inputs_exit_2_with_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"PK\x03\x04 not really")
    out = tmp_path / "never.npz"
    for argv in (["bounds", str(bad), "--out", str(out)], ["solve", str(tmp_path / "none.npz")]):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "Traceback" not in err[0]
    for argv in (["bounds", str(bad), "--method", "vi"], ["bounds", str(bad), "--delta", "nan"]):
        with pytest.raises(SystemExit) as exc:   # argparse's own errors exit from inside main
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err and "Traceback" not in "\n".join(err)
    assert not out.exists()


@pytest.mark.slow
def test_console_script_help_and_exit_status(tmp_path):
    r = subprocess.run([sys.executable, "-m", "qmanip.cli", "--help"], capture_output=True, text=True)
    assert r.returncode == 0 and "solve" in r.stdout and "bounds" in r.stdout and "demo" in r.stdout
    bad = tmp_path / "x.npz"
    bad.write_text("junk")
    r = subprocess.run([sys.executable, "-m", "qmanip.cli", "bounds", str(bad)], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


def test_demo_runs(capsys):
    assert main(["demo"]) == 0
    out = capsys.readouterr().out
    assert "M-Q-M" in out and "contain the exact Q*: yes" in out and "NO" not in out


@pytest.mark.parametrize("cmd", [["solve"], ["bounds", "--method", "mqm"], ["bounds", "--method", "imqm"]])
def test_progress_display_leaves_stdout_and_results_alone(pfile, tmp_path, capsys, monkeypatch, cmd):
    import qmanip.cli.common as cli

    p, f = pfile
    results = []
    for threshold, extra in ((10**12, []), (0, []), (0, ["--no-progress"])):
        monkeypatch.setattr(cli, "PROGRESS_SLOTS", threshold)
        out = tmp_path / f"r{threshold}{len(extra)}.npz"
        assert main([cmd[0], str(f), *cmd[1:], "--json", "--out", str(out), *extra]) == 0
        js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        js.pop("seconds", None), js.pop("load_seconds", None), js.pop("out", None)
        with np.load(out, allow_pickle=False) as z:
            results.append((js, {k: z[k] for k in z.files if k != "seconds"}))
    for js, arrays in results[1:]:
        assert js == results[0][0]
        for k, v in arrays.items():
            np.testing.assert_array_equal(v, results[0][1][k])


def test_limits_are_named(tmp_path, capsys):
    for argv, message in ((["learn", "dollar-euro", "--sbf", "99", "--seeds", "1"], "largest stochastic branching factor, 4"),
                          (["make", "race-track", "--sbf", "99", "--out", str(tmp_path / "r.npz")], "factor, 7"),
                          (["make", "random", "--states", "5", "--successors", "10", "--out", str(tmp_path / "x.npz")],
                           "10 successors per state-action need at least 10 states")):
        assert main(argv) == 2
        assert message in capsys.readouterr().err
    assert not list(tmp_path.iterdir())


def test_outputs_are_never_replaced_silently_and_respect_the_umask(pfile, tmp_path, capsys):
    import os

    p, f = pfile
    mine = tmp_path / "mine.npz"
    mine.write_bytes(b"my own file")
    for argv in (["solve", str(f), "--out", str(mine)], ["bounds", str(f), "--out", str(mine)],
                 ["make", "dollar-euro", "--out", str(mine)]):
        assert main(argv) == 2 and "exists; pass --force" in capsys.readouterr().err
        assert mine.read_bytes() == b"my own file"
    old = os.umask(0o022)
    try:
        assert main(["solve", str(f), "--out", str(mine), "--force"]) == 0
    finally:
        os.umask(old)
    assert (mine.stat().st_mode & 0o777) == 0o644
    assert main(["make", "dollar-euro", "--out", str(tmp_path / "missing" / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert "folder" in err and ".tmp" not in err


def test_reproduce_without_ray_says_so_and_writes_nothing(tmp_path, capsys, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_ray(name, *a, **kw):
        if name == "ray":
            raise ImportError("no ray here")
        return real(name, *a, **kw)
    monkeypatch.setattr(builtins, "__import__", no_ray)
    assert main(["reproduce", "summary", "--backend", "ray", "--out", str(tmp_path / "s"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "needs the ray extra" in err and "Traceback" not in err
    assert not (tmp_path / "s").exists()


@pytest.mark.slow
def test_ctrl_c_stops_a_run_at_once_and_keeps_what_finished(tmp_path):
    import signal
    import time

    def deliverable():  # in the child, before exec: a SIGINT mask or SIG_IGN left by this test
        # process (threads that block signals while they spawn) would be inherited across exec
        signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])
        signal.signal(signal.SIGINT, signal.SIG_DFL)

    here = (signal.pthread_sigmask(signal.SIG_BLOCK, []), signal.getsignal(signal.SIGINT))
    proc = subprocess.Popen([sys.executable, "-m", "qmanip.cli", "reproduce", "gridworlds", "--out",
                             str(tmp_path / "s"), "--no-progress"], stderr=subprocess.PIPE, text=True,
                            preexec_fn=deliverable)
    units = tmp_path / "s" / "units" / "learn"
    deadline = time.time() + 120
    while time.time() < deadline and not (units.exists() and list(units.glob("*.parquet"))):
        time.sleep(0.1)
    t = time.time()
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=30)[1]
    assert proc.returncode == 130 and time.time() - t < 5, (here, err)
    assert "finished result is kept" in err and "Traceback" not in err
    assert list(units.glob("*.parquet"))


def test_make_grid_and_bounds_stop_options(tmp_path, capsys):
    out = tmp_path / "g.npz"
    assert main(["make", "grid", "--side", "40", "--spacing", "8", "--out", str(out)]) == 0
    p = qm.Problem.load(out)
    assert p.S == 1600 and p.terminal.sum() == 25
    capsys.readouterr()
    got = {}
    for stop in ("decisions", "tolerance"):
        assert main(["bounds", str(out), "--json", "--stop", stop, "--no-progress"]) == 0
        got[stop] = json.loads(capsys.readouterr().out)
    assert got["decisions"]["kept"] == got["tolerance"]["kept"] < got["tolerance"]["total"]
    assert got["decisions"]["margin"] > got["tolerance"]["margin"]
    for argv, message in ((["make", "random", "--side", "5"], "--side: only for the 'grid' domain"),
                          (["make", "grid", "--side", "5", "--spacing", "9"], "--spacing: 9 is larger")):
        assert main(argv + ["--out", str(tmp_path / "x.npz")]) == 2
        assert message in capsys.readouterr().err


def test_a_loose_tol_gives_an_unproven_claim_with_its_epsilon(tmp_path, capsys):
    """The campaign's reproducer: ``--tol 1`` once printed "the greedy policy is optimal" for a
    policy worth 18.09 against V* = 21.21; the claim now names its epsilon and is unproven."""
    f = tmp_path / "r0.npz"
    assert main(["make", "random", "--states", "20", "--actions", "4", "--successors", "3", "--seed", "0",
                 "--out", str(f)]) == 0
    capsys.readouterr()
    assert main(["bounds", str(f), "--method", "mqm", "--tol", "1"]) == 0
    line = [x for x in capsys.readouterr().out.splitlines() if "zero-shot" in x][0]
    assert "unproven" in line and "epsilon = " in line and "optimal" not in line
    assert main(["bounds", str(f), "--method", "mqm", "--tol", "1", "--json"]) == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert js["zero_shot"] is False and js["bounds_meet"] is True
    assert js["zero_shot_epsilon"] > 1e-6 * js["value_scale"] > 0


def test_a_discount_next_to_one_is_never_claimed(tmp_path, capsys):
    """gamma = 1 - 1e-15 on a deterministic problem: the bounds meet, but their rounding allowance
    makes epsilon far larger than the value range, so the claim is unproven."""
    p = make_problem(np.random.default_rng(0), 4, 2, 1, 1, 0.5, 1, deterministic=True)
    p = p.replace(gamma=1 - 1e-15)
    b = qm.mqm_bounds(p)
    pr = qm.prune(p, b)
    assert not pr.zero_shot and pr.zero_shot_epsilon > pr.value_scale
    assert np.isfinite([b.ub, b.lb]).all() and np.isfinite(b.margin)


def test_practice_mode_runs_on_the_cubic_target(capsys):
    """The campaign's reproducer: it once failed with an internal message about Q*_|R_i|."""
    assert main(["learn", "autogen-cubic", "--method", "mqm-practice", "--sbf", "3", "--seeds", "1",
                 "--steps", "2000"]) == 0
    assert "mqm-practice on autogen-cubic" in capsys.readouterr().out


@pytest.mark.parametrize("argv, says", [
    (["learn", "dollar-euro", "--sbf", "2", "--steps", "10", "--eval-every", "100"],
     "--eval-every: 100 is more than the 10 steps of --steps"),
    (["bounds", "dollar-euro", "--sbf", "2", "--method", "imqm", "--width", "2"], "--width: 2 widens every probability"),
    (["learn", "{sbf2}", "--sbf", "3"], "--sbf: {sbf2} has at most 2 successor(s) per pair already"),
    (["bounds", "{sbf2}", "--seed", "0"], "--seed: only for a built-in domain"),
    (["bounds", "{sbf2}", "--fidelity", "paper"], "--fidelity: only for a built-in domain"),
    (["learn", "dollar-euro", "--sbf", "2", "--curves", "{curves}"], "--curves: {curves} exists"),
])
def test_the_missing_checks_name_the_flag_the_user_typed(tmp_path, capsys, argv, says):
    sbf2 = tmp_path / "de2.npz"
    assert main(["make", "dollar-euro", "--sbf", "2", "--out", str(sbf2)]) == 0
    curves = tmp_path / "c.parquet"
    curves.write_bytes(b"")
    capsys.readouterr()
    fill = {"sbf2": str(sbf2), "curves": str(curves)}
    assert main([a.format(**fill) for a in argv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and says.format(**fill) in err[0], err


def test_make_names_its_file_after_what_it_holds(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    for argv, name in ((["make", "grid", "--side", "10"], "grid-seed0.npz"),
                       (["make", "dollar-euro"], "dollar-euro-base-seed0.npz"),
                       (["make", "dollar-euro", "--sbf", "2", "--seed", "3"], "dollar-euro-sbf2-seed3.npz")):
        assert main(argv) == 0 and (tmp_path / name).is_file()


@pytest.mark.slow
def test_a_wheel_built_from_a_checkout_records_its_commit(tmp_path):
    """A non-editable install (a wheel, or pip install .) carries qmanip/_commit.txt."""
    import zipfile
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True)
    assert head.returncode == 0, "the slow tests run from a git checkout (CI's fresh clone)"
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(root), "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(tmp_path)], check=True, capture_output=True, timeout=300)
    wheel = next(tmp_path.glob("qmanip-*.whl"))
    with zipfile.ZipFile(wheel) as z:
        assert z.read("qmanip/_commit.txt").decode().strip().split("-")[0] == head.stdout.strip()


def test_learn_on_a_domain_without_sbf_runs_the_papers_sbf_grid(capsys):
    assert main(["learn", "dollar-euro", "--seeds", "3", "--steps", "1200", "--json"]) == 0
    rows = [json.loads(x) for x in capsys.readouterr().out.strip().splitlines()]
    assert [r["sbf"] for r in rows] == [1, 2, 3, 4] and all(r["method"] == "mqm" for r in rows)
    assert rows[0]["pruned_fraction"] > rows[-1]["pruned_fraction"] > 0
    assert main(["learn", "dollar-euro", "--seeds", "3", "--steps", "1200"]) == 0
    out = capsys.readouterr().out
    assert "at the paper's SBFs" in out and "--sbf base runs the base dynamics" in out
    assert main(["learn", "dollar-euro", "--sbf", "base", "--seeds", "2", "--steps", "600", "--json"]) == 0
    js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert js["sbf"] is None and js["pruned_fraction"] == 0.0


def test_an_old_spelling_says_so_and_the_error_names_what_was_typed(tmp_path, capsys):
    """The options of 0.1 (--variant, --sources, --shifted, make's --sources) work for one release,
    hidden from --help, with a note; a refusal names the spelling the user typed."""
    from qmanip.cli.parser import build_parser

    sbf2 = tmp_path / "de2.npz"
    assert main(["make", "dollar-euro", "--sbf", "2", "--out", str(sbf2)]) == 0
    capsys.readouterr()
    assert main(["bounds", str(sbf2), "--variant", "paper"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err[0] == "qmanip: note: --variant is now --fidelity (the old spelling goes in 0.3)"
    assert err[1].startswith("qmanip: error: --variant: only for a built-in domain")
    assert main(["make", "random", "--states", "12", "--sources", "3", "--out", str(tmp_path / "r.npz")]) == 0
    assert "--sources is now --n-sources" in capsys.readouterr().err
    assert qm.Problem.load(tmp_path / "r.npz").n_sources == 3
    for command, old in (("bounds", "--variant"), ("bounds", "--sources"), ("learn", "--shifted"),
                         ("learn", "--variant"), ("reproduce", "--variant"), ("make", "--sources")):
        assert old not in build_parser(command).format_help().split(command, 1)[1].replace("--sources/", ""), (command, old)
