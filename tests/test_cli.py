import json
import subprocess
import sys

import numpy as np
import pytest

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
    for argv in (["bounds", str(bad), "--out", str(out)], ["solve", str(tmp_path / "none.npz")],
                 ["bounds", str(bad), "--method", "vi"], ["bounds", str(bad), "--delta", "nan"]):
        with pytest.raises(SystemExit) if "--method" in argv or "--delta" in argv else _nothing():
            assert main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert err and "Traceback" not in "\n".join(err)
    assert not out.exists()


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *a):
        return False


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
    import qmanip.cli as cli

    p, f = pfile
    results = []
    for threshold, extra in ((10**12, []), (0, []), (0, ["--no-progress"])):
        monkeypatch.setattr(cli, "PROGRESS_SLOTS", threshold)
        out = tmp_path / f"r{threshold}{len(extra)}.npz"
        assert main([cmd[0], str(f), *cmd[1:], "--json", "--out", str(out), *extra]) == 0
        js = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        js.pop("seconds", None), js.pop("out", None)
        with np.load(out, allow_pickle=False) as z:
            results.append((js, {k: z[k] for k in z.files if k != "seconds"}))
    for js, arrays in results[1:]:
        assert js == results[0][0]
        for k, v in arrays.items():
            np.testing.assert_array_equal(v, results[0][1][k])
