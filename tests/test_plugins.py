"""A researcher's own method and spec, from a module of their own (docs/PLUGINS.md): on qm.learn,
on loky and Ray workers (which never saw the registration), in the report with its own label."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from qmanip.cli.app import plugin_names
from qmanip.experiments import plugins

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "docs" / "examples" / "optimistic_plugin.py"


def _qmanip(*args, cwd):
    return subprocess.run([sys.executable, "-m", "qmanip.cli", *args], capture_output=True, text=True, cwd=cwd,
                          timeout=600)


def _howto_commands():
    """The shell commands of docs/PLUGINS.md's first code block."""
    text = (ROOT / "docs" / "PLUGINS.md").read_text()
    block = text.split("```bash\n", 1)[1].split("```", 1)[0]
    return [line.split()[1:] for line in block.splitlines() if line.startswith("qmanip ")]


@pytest.mark.slow
def test_the_howto_runs_on_loky_workers_and_reports_the_plugins_label(tmp_path):
    # run where the docs say, from the checkout's root, into a store of our own
    cmds = _howto_commands()
    assert [c[0] for c in cmds] == ["reproduce", "report"]
    store = tmp_path / "mine"
    reproduce = [str(store) if a == "runs-mine" else a for a in cmds[0]] + ["--seeds", "2", "--workers", "2"]
    r = _qmanip(*reproduce, "--no-progress", cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "on 2 loky workers" in r.stdout
    from qmanip.experiments import Store

    df = Store(store).read("learn")
    assert set(df.method) == {"ql", "mqm", "ql-ub"} and len(df) == 12
    manifest = json.loads((store / "manifest.json").read_text())
    assert manifest["config"]["plugins"] == [str(EXAMPLE)]
    # the report without the plugin names it; with it, the spec's section is there
    r = _qmanip("report", str(store), "--no-progress", cwd=tmp_path)
    assert r.returncode == 2 and "optimistic" in r.stderr and str(EXAMPLE) in r.stderr
    report = [str(store) if a == "runs-mine" else a for a in cmds[1]]
    r = _qmanip(*report, "--no-progress", cwd=ROOT)
    assert r.returncode == 0, r.stderr
    text = (store / "REPORT.md").read_text()
    assert "## optimistic (paper)" in text and "| QL from M-Q-M's UB (`ql-ub`) |" in text


@pytest.mark.slow
def test_the_plugin_method_works_for_qm_learn_and_the_cli(tmp_path):
    code = (f"import runpy; runpy.run_path({str(EXAMPLE)!r}); import qmanip as qm; "
            "r = qm.learn('dollar-euro', 'ql-ub', seeds=[0, 1], sbf=2, steps=2000); "
            "print(r.method, r.returns.shape[0])")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["ql-ub", "2"]
    r = _qmanip("methods", "--plugins", str(EXAMPLE), cwd=tmp_path)
    assert r.returncode == 0 and any(line.startswith("ql-ub ") for line in r.stdout.splitlines())
    r = _qmanip("learn", "dollar-euro", "--sbf", "2", "--seeds", "2", "--method", "ql-ub", "--plugins",
                str(EXAMPLE), "--json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout.splitlines()[0])["method"] == "ql-ub"
    r = _qmanip("learn", "dollar-euro", "--method", "ql-ub", cwd=tmp_path)
    assert r.returncode == 2 and "ql-ub" in r.stderr


@pytest.mark.slow
def test_the_plugin_runs_on_a_local_ray_like_on_loky(tmp_path):
    pytest.importorskip("ray")
    out = {}
    for backend in ("ray", "loky"):
        r = _qmanip("reproduce", "optimistic", "--plugins", str(EXAMPLE), "--quick", "--seeds", "2", "--workers", "2",
                    "--backend", backend, "--out", str(tmp_path / backend), "--no-progress", cwd=tmp_path)
        assert r.returncode == 0, r.stderr
        out[backend] = r.stdout
    cmp = subprocess.run([sys.executable, str(ROOT / "tools" / "compare_stores.py"), str(tmp_path / "ray"),
                          str(tmp_path / "loky")], capture_output=True, text=True)
    assert cmp.returncode == 0 and "12 equal, 0 differ" in cmp.stdout, cmp.stdout + cmp.stderr


def test_plugin_names_and_resolution(tmp_path):
    assert plugin_names(["reproduce", "--plugins", "a,b", "--plugins=c", "--", "--plugins", "d"]) == ["a", "b", "c"]
    assert plugins.resolve("pkg.mod:setup") == plugins.Plugin("pkg.mod", None, "setup")
    f = tmp_path / "mine.py"
    f.write_text("LOADED = True\n")
    assert plugins.resolve(str(f)) == plugins.Plugin("mine", str(f.resolve()))
    with pytest.raises(ValueError, match="no such file"):
        plugins.resolve(str(tmp_path / "absent.py"))
    with pytest.raises(ValueError, match="--plugins: expected"):
        plugins.resolve("  ")
    with pytest.raises(ValueError, match="--plugins: no_such_module_qmanip: ModuleNotFoundError"):
        plugins.load(["no_such_module_qmanip"], with_entry_points=False)
    bad = tmp_path / "broken_plugin_qm.py"
    bad.write_text("raise RuntimeError('boom')\n")
    with pytest.raises(ValueError, match="broken_plugin_qm: RuntimeError: boom"):
        plugins.load([str(bad)], with_entry_points=False)
    assert "broken_plugin_qm" not in sys.modules


def test_a_plugin_loads_once_by_name_or_from_its_file_and_calls_its_function(tmp_path, monkeypatch):
    f = tmp_path / "counting_plugin_qm.py"
    f.write_text("CALLS = []\ndef setup():\n    CALLS.append(1)\n")
    p = plugins.Plugin("counting_plugin_qm", str(f), "setup")
    try:
        (a,) = plugins.load([p], with_entry_points=False)
        (b,) = plugins.load([p, p], with_entry_points=False)
        assert a == b == p and sys.modules["counting_plugin_qm"].CALLS == [1]
    finally:
        sys.modules.pop("counting_plugin_qm", None)


def test_entry_points_are_read_from_the_group(monkeypatch):
    import importlib.metadata as md

    class EP:
        value = "some.module:register"

    monkeypatch.setattr(md, "entry_points", lambda group: [EP()] if group == plugins.ENTRY_POINT_GROUP else [])
    assert plugins.entry_points() == [plugins.Plugin("some.module", None, "register")]


def test_specs_take_typed_rows_only_and_names_once():
    from qmanip.experiments import SPECS, Row, Spec, register_spec

    with pytest.raises(TypeError, match="Row records"):
        Spec("bad", "Bad", grid=(("learn", "dollar-euro", (1,), ("ql",), ("",)),))
    with pytest.raises(ValueError, match="registered already"):
        register_spec(Spec("gridworlds", "again", grid=(Row("learn", "dollar-euro", (1,), ("ql",)),)))
    assert SPECS["gridworlds"].title.startswith("Convergence")
