import os
import re
import signal
import subprocess
import sys
import time

import numpy as np
import pandas as pd
import pytest

from qmanip.cli import main
from qmanip.experiments import SPECS, Row, Spec, Store, reproduce, write_report
from qmanip.experiments.specs import QUICK_SEEDS, units_for

TINY = Spec("tiny", "A tiny spec", grid=(
    Row("learn", "dollar-euro", (1, 2), ("ql", "mqm"), ("",)),
    Row("learn", "autogen-linear", (1,), ("mqm", "sqb"), ("noise=0.01",)),
    Row("bounds", "dollar-euro", (2,), ("qm", "mqm"), ("",)),
    Row("runtime", "frozen-lake", (1,), ("mqm",), ("",)),
))


@pytest.fixture
def tiny(monkeypatch):
    monkeypatch.setitem(SPECS, "tiny", TINY)
    return "tiny"


def _tables(root):
    s = Store(root)
    out = {}
    for kind in ("learn", "bounds"):
        df = s.read(kind)
        if "returns" in df:
            df["returns"] = df["returns"].map(lambda a: tuple(np.asarray(a).tolist()))
        out[kind] = df.sort_values(list(df.columns[:9])).reset_index(drop=True)
    return out


def _same(a, b):
    for kind in a:
        pd.testing.assert_frame_equal(a[kind], b[kind])


@pytest.mark.slow
def test_tiny_spec_end_to_end_with_workers_and_report(tiny, tmp_path):
    one = reproduce([tiny], seeds=3, quick=True, workers=1, out=tmp_path / "a", progress=False)
    two = reproduce([tiny], seeds=3, quick=True, workers=2, backend="loky", out=tmp_path / "b", progress=False)
    assert one["computed"] == two["computed"] == len(units_for([tiny], 3, True))
    _same(_tables(tmp_path / "a"), _tables(tmp_path / "b"))
    again = reproduce([tiny], seeds=3, quick=True, workers=2, out=tmp_path / "b", progress=False)
    assert again["computed"] == 0 and again["skipped"] == one["computed"]
    report = write_report(tmp_path / "b")
    text = report.read_text()
    assert "## tiny" in text
    import re
    refs = re.findall(r"\]\((figures/[^)]+)\)", text)
    assert refs
    for ref in refs:
        f = tmp_path / "b" / ref
        assert f.exists() and f.stat().st_size > 1000 and f.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    man = Store(tmp_path / "b").manifest()
    assert man["versions"]["qmanip"] and "git_commit" in man and man["config"]["seeds"] == 3


@pytest.mark.slow
def test_ray_backend_is_bit_identical(tiny, tmp_path):
    pytest.importorskip("ray")
    reproduce([tiny], seeds=2, quick=True, workers=1, out=tmp_path / "local", progress=False)
    reproduce([tiny], seeds=2, quick=True, workers=2, backend="ray", out=tmp_path / "ray", progress=False)
    _same(_tables(tmp_path / "local"), _tables(tmp_path / "ray"))


@pytest.mark.slow
def test_sigkill_then_resume_equals_an_uninterrupted_run(tmp_path):
    args = [sys.executable, "-m", "qmanip.cli", "reproduce", "gridworlds", "--quick", "--seeds", "3",
            "--workers", "1", "--no-progress"]
    proc = subprocess.Popen(args + ["--out", str(tmp_path / "killed")], start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    units = tmp_path / "killed" / "units" / "learn"
    stored = lambda: len(Store(tmp_path / "killed").done())  # noqa: E731
    deadline = time.time() + 120
    while time.time() < deadline and (not units.exists() or len(list(units.glob("*.parquet"))) < 4):
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = stored()
    total = len(units_for(["gridworlds"], 3, True))
    assert 0 < partial < total, "the kill must land mid-run"
    assert subprocess.run(args + ["--out", str(tmp_path / "killed")]).returncode == 0
    assert subprocess.run(args + ["--out", str(tmp_path / "whole")]).returncode == 0
    assert stored() == total
    assert not list((tmp_path / "killed").rglob("*.tmp"))
    _same({"learn": _tables(tmp_path / "killed")["learn"]}, {"learn": _tables(tmp_path / "whole")["learn"]})
    df = Store(tmp_path / "killed").read("learn")
    assert not df.duplicated(["domain", "sbf", "method", "options", "seed", "fidelity"]).any()


@pytest.mark.slow
def test_corrupted_or_foreign_files_are_named_and_nothing_else_is_lost(tiny, tmp_path, capsys):
    root = tmp_path / "s"
    reproduce([tiny], seeds=2, quick=True, workers=1, out=root, progress=False)
    files = sorted((root / "units" / "learn").glob("*.parquet"))
    before = {f: f.read_bytes() for f in files[1:]}
    files[0].write_bytes(b"not parquet at all")
    with pytest.raises(Exception, match=re.escape(files[0].name)):
        Store(root).read("learn")
    assert main(["report", str(root)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and files[0].name in err[0]
    assert main(["reproduce", "tiny", "--quick", "--seeds", "2", "--out", str(root), "--no-progress"]) == 2
    assert files[0].name in capsys.readouterr().err
    assert all(f.read_bytes() == b for f, b in before.items())
    files[0].unlink()
    (root / "units" / "learn" / "notes.txt").write_text("mine")
    with pytest.raises(Exception, match="notes.txt"):
        Store(root).read("learn")
    (root / "units" / "learn" / "notes.txt").unlink()
    assert main(["reproduce", "tiny", "--quick", "--seeds", "2", "--out", str(root), "--no-progress"]) == 0
    assert len(list((root / "units" / "learn").glob("*.parquet"))) == len(files)


def test_cli_reproduce_errors(tmp_path, capsys):
    assert main(["reproduce", "nonsense", "--out", str(tmp_path)]) == 2
    assert "unknown spec" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "empty")]) == 2
    assert "manifest.json" in capsys.readouterr().err


def test_specs_name_registered_methods_and_domains():
    from qmanip import domains
    from qmanip.learning.methods import REGISTRY

    from qmanip.bounds.ccs import CCS_METHODS
    from qmanip.model.mo_gymnasium import MO_ENVS

    from qmanip.experiments.tasks import PREFS_LEARNERS

    for spec in SPECS.values():
        for row in spec.grid:
            if row.kind == "ccs":   # an MO-Gymnasium environment, by qmanip, plain OLS or morl-baselines' OLS
                assert row.domain in MO_ENVS and set(row.methods) <= set(CCS_METHODS) | {"morl-ols"}, (spec.name, row)
                continue
            if row.kind == "prefs":   # learning a new preference of one
                assert row.domain in MO_ENVS and set(row.methods) <= set(PREFS_LEARNERS), (spec.name, row)
                continue
            assert row.domain in domains.names(), (spec.name, row.domain)
            if row.kind == "learn":
                assert set(row.methods) <= set(REGISTRY), (spec.name, set(row.methods) - set(REGISTRY))


def test_cli_methods_lists_the_registry(capsys):
    from qmanip.learning.methods import REGISTRY

    assert main(["methods"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == list(REGISTRY)


@pytest.mark.slow
def test_both_fidelities_report_side_by_side_and_quick_full_stores_stay_apart(tmp_path):
    spec = Spec("tinyboth", "Both variants", grid=(Row("learn", "dollar-euro", (2,), ("ql", "mqm"), ("",)),))
    SPECS["tinyboth"] = spec
    try:
        root = tmp_path / "s"
        res = reproduce(["tinyboth"], seeds=2, quick=True, workers=1, out=root, progress=False,
                        fidelities=("paper", "reference"))
        assert res["computed"] == 8
        df = Store(root).read("learn")
        assert set(df.fidelity) == {"paper", "reference"} and df.returns.map(len).nunique() == 1
        text = write_report(root).read_text()
        assert "## tinyboth (paper)" in text and "## tinyboth (reference)" in text
        assert "The paper's text against the authors' code" in text and "Quick run" in text
        from qmanip.errors import StoreError
        with pytest.raises(StoreError, match="quick runs"):
            reproduce(["tinyboth"], seeds=2, quick=False, workers=1, out=root, progress=False)
    finally:
        del SPECS["tinyboth"]


def test_departures_spec_has_each_departure_and_paper_baselines():
    from qmanip.fidelity.labels import DEPARTURES, KEEPS_QL

    units = units_for(["departures"], 2, True, ("paper", "reference"))
    fids = {u.fidelity for u in units}
    assert fids == {f"paper+{d}" for d in DEPARTURES} | {"paper"}
    assert not any(u.method == "ql" and u.fidelity == f"paper+{d}" for u in units for d in KEEPS_QL)
    assert {u.domain for u in units if u.fidelity == "paper+single-mdp"} == {"frozen-lake"}


def test_importing_the_experiments_loads_no_matplotlib():
    import subprocess
    import sys

    code = "import sys, qmanip.experiments; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert out == "False"


def test_report_follows_the_force_rule_and_a_failure_midway_keeps_the_old_report(tmp_path, monkeypatch):
    from qmanip.cli import main
    from qmanip.experiments import report

    root = tmp_path / "r"
    spec = Spec("tinyforce", "Force", grid=(Row("learn", "dollar-euro", (2,), ("ql",), ("",)),))
    SPECS["tinyforce"] = spec
    try:
        reproduce(["tinyforce"], seeds=1, quick=True, workers=1, out=root, progress=False)
        first = write_report(root)
        before = first.read_text()
        figs = sorted(p.name for p in (root / "figures").iterdir())
        assert main(["report", str(root), "--no-progress"]) == 2          # exists: refused
        with pytest.raises(FileExistsError, match="pass --force"):
            write_report(root)

        def boom(*a, **k):
            raise OSError(28, "No space left on device")
        monkeypatch.setattr(report, "_side_by_side", boom)
        with pytest.raises(OSError):
            write_report(root, force=True)
        assert first.read_text() == before and sorted(p.name for p in (root / "figures").iterdir()) == figs
        assert not [p for p in root.iterdir() if p.name.startswith(".figures")]
        monkeypatch.undo()
        assert main(["report", str(root), "--force", "--no-progress"]) == 0
        assert (root / "REPORT.md").read_text() == before
    finally:
        del SPECS["tinyforce"]


def test_the_api_the_cli_and_the_report_give_the_same_numbers(tmp_path, capsys):
    """One definition of every summary: the median steps to threshold (censored seeds not reached)
    with its interval, and the area ratio with its paired interval, from qm.learn, from
    `qmanip learn --json` and from the stored units the report reads."""
    import json

    import qmanip as qm
    from qmanip.cli import main
    from qmanip.experiments.analysis import area_ratio_ci, settings

    spec = Spec("tinyagree", "Agree", grid=(Row("learn", "dollar-euro", (2,), ("ql", "mqm"), ("",)),))
    SPECS["tinyagree"] = spec
    try:
        root = tmp_path / "s"
        reproduce(["tinyagree"], seeds=6, quick=True, workers=1, out=root, progress=False)
        df = Store(root).read("learn")
        t = settings(df).set_index("method")
        steps = qm.learning.hyperparameters("dollar-euro").steps   # --quick runs the whole budget
        api = qm.learn("dollar-euro", "mqm", seeds=6, sbf=2, steps=steps).summary()
        assert main(["learn", "dollar-euro", "--sbf", "2", "--method", "mqm", "--seeds", "6", "--steps", str(steps),
                     "--json"]) == 0
        cli = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        row = t.loc["mqm"]
        med = None if not np.isfinite(row.median_steps) else float(row.median_steps)
        assert api["steps_to_threshold"] == cli["steps_to_threshold"] == med
        ci = [None if not np.isfinite(x) else float(x) for x in (row.steps_lo, row.steps_hi)]
        assert api["steps_to_threshold_ci"] == cli["steps_to_threshold_ci"] == ci
        assert api["censored"] == cli["censored"] == row.censored
        assert cli["area_ratio"] == pytest.approx(row.area_ratio, rel=1e-12)
        lo, hi = area_ratio_ci(df, "paper", "dollar-euro", 2, "", "mqm")
        assert cli["area_ratio_ci"] == pytest.approx([lo, hi], rel=1e-12)
    finally:
        del SPECS["tinyagree"]


def _full_run_headline() -> dict:
    """M-Q-M's area ratio to QL with its interval per (fidelity, domain, SBF), from the full run's
    report in docs/ (the side-by-side table)."""
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "REPORT.md").read_text()
    sec = text[text.index("## The paper's text against the authors' code"):]
    sec = sec[:sec.index("\n## ", 5)]
    out = {}
    for line in sec.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) < 7 or not cells[1].isdigit():
            continue
        for fid, cell in (("paper", cells[3]), ("reference", cells[5])):
            m = re.match(r"([\d.]+) \(([\d.]+) to ([\d.]+)\)", cell)
            if m:
                out[(fid, cells[0], int(cells[1]))] = tuple(float(x) for x in m.groups())
    return out


@pytest.mark.slow
def test_the_quick_headline_points_the_way_the_full_run_does(tmp_path):
    """Wherever the full run's interval of M-Q-M's area ratio to QL lies on one side of 1, the quick
    run's ratio is on the same side (both fidelities, every setting of the paper's grid)."""
    from qmanip.experiments.analysis import settings

    full = _full_run_headline()
    assert len(full) == 34
    reproduce(["gridworlds", "autogen"], seeds=QUICK_SEEDS, quick=True, workers=2, out=tmp_path / "q",
              progress=False, fidelities=("paper", "reference"))
    t = settings(Store(tmp_path / "q").read("learn"))
    wrong = []
    for r in t[t.method == "mqm"].itertuples():
        ratio, lo, hi = full[(r.fidelity, r.domain, r.sbf)]
        if (hi < 1 or lo > 1) and (r.area_ratio < 1) != (hi < 1):
            wrong.append((r.fidelity, r.domain, r.sbf, r.area_ratio, (lo, hi)))
    assert not wrong, wrong


def test_the_across_domain_section_has_its_statistics_and_figure(tmp_path):
    from qmanip.experiments.analysis import across_tasks, run_scores

    spec = Spec("tinyacross", "Across", grid=(Row("learn", "dollar-euro", (1, 2), ("ql", "mqm"), ("",)),),
                report=("summary_table", "across"))
    SPECS["tinyacross"] = spec
    try:
        root = tmp_path / "a"
        reproduce(["tinyacross"], seeds=4, quick=True, workers=1, out=root, progress=False)
        df = Store(root).read("learn")
        scores = run_scores(df)
        assert len(scores) == 16 and scores.score.between(-5, 1).all()
        s = across_tasks(scores)
        assert s["tasks"] == [("dollar-euro", 1, ""), ("dollar-euro", 2, "")]
        v, lo, hi = s["iqm"]["mqm"]
        assert lo <= v <= hi and set(s["improvement"]) == {"ql"}
        assert s["improvement"]["ql"][0] > 0.5          # M-Q-M is zero-shot at SBF 1
        text = write_report(root).read_text()
        assert "### Across domains" in text and "tinyacross_across-paper.png" in text
        assert (root / "figures" / "tinyacross_across-paper.png").stat().st_size > 10_000
    finally:
        del SPECS["tinyacross"]


# ---- two runs into one store (#35) ----------------------------------------------------------------
@pytest.mark.slow
def test_two_runs_into_one_store_share_the_work(tmp_path):
    """Started together, two ``reproduce`` runs into one folder compute every unit once between them
    (each skips what the other claimed, then waits for it), both end with the whole store, and the
    store equals an uninterrupted run's unit for unit."""
    args = [sys.executable, "-m", "qmanip.cli", "reproduce", "gridworlds", "--quick", "--seeds", "10",
            "--workers", "1", "--no-progress"]
    shared = tmp_path / "shared"
    runs = [subprocess.Popen(args + ["--out", str(shared)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
            for _ in range(2)]
    errs = [r.communicate(timeout=600)[1] for r in runs]
    assert [r.returncode for r in runs] == [0, 0], errs
    assert subprocess.run(args + ["--out", str(tmp_path / "whole")]).returncode == 0
    total = len(units_for(["gridworlds"], 10, True))
    history = Store(shared).manifest()["runs"]
    assert len(history) == 2 and sum(r["computed"] for r in history) == total, history
    assert all(r["computed"] + r["by_another_run"] + r["skipped"] == total for r in history), history
    _same({"learn": _tables(shared)["learn"]}, {"learn": _tables(tmp_path / "whole")["learn"]})
    df = Store(shared).read("learn")
    assert not df.duplicated(["domain", "sbf", "method", "options", "seed", "fidelity"]).any()
    assert not list((shared / ".claims").glob("*.lock"))


def _hold_claims(store, keys, seconds):
    """A process that holds the claims of ``keys`` for ``seconds`` and exits without storing them
    (a run that dies mid-task); returns it once it holds them."""
    code = ("import fcntl, os, sys, time\nd = sys.argv[1]\nos.makedirs(d, exist_ok=True)\nfds = []\n"
            "for k in sys.argv[3:]:\n    fd = os.open(os.path.join(d, k + '.lock'), os.O_RDWR | os.O_CREAT)\n"
            "    fcntl.flock(fd, fcntl.LOCK_EX)\n    fds.append(fd)\nprint('held', flush=True)\n"
            "time.sleep(float(sys.argv[2]))\n")
    proc = subprocess.Popen([sys.executable, "-c", code, str(store / ".claims"), str(seconds), *keys],
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    return proc


def test_units_another_run_holds_are_waited_for_and_redone_when_it_dies(tiny, tmp_path):
    from qmanip.experiments.specs import units_for as _units

    out = tmp_path / "s"
    units = _units([tiny], 2, True)
    keys = [u.key for u in units[:3]]
    holder = _hold_claims(out, keys, 1.5)
    t0 = time.perf_counter()
    r = reproduce([tiny], seeds=2, quick=True, workers=1, out=out, progress=False)
    holder.wait()
    assert r["computed"] == len(units) and time.perf_counter() - t0 >= 1.0   # it waited, then redid them
    assert Store(out).done() == {u.key for u in units}
    assert not list((out / ".claims").glob("*.lock"))


def test_a_claim_a_killed_run_left_is_taken_over(tiny, tmp_path):
    from qmanip.experiments.specs import units_for as _units

    out = tmp_path / "s"
    units = _units([tiny], 2, True)
    (out / ".claims").mkdir(parents=True)
    for u in units[:4]:
        (out / ".claims" / f"{u.key}.lock").write_text("")   # no process holds these
    r = reproduce([tiny], seeds=2, quick=True, workers=1, out=out, progress=False)
    assert r["computed"] == len(units) and Store(out).done() == {u.key for u in units}
    assert not list((out / ".claims").glob("*.lock"))


def test_a_hostile_manifest_is_named_before_it_is_read(tmp_path, capsys):
    from qmanip.experiments.store import MAX_MANIFEST_BYTES

    root = tmp_path / "s"
    root.mkdir()
    f = root / "manifest.json"
    for data, says in ((b'{"runs": [\x80]}', "unreadable manifest"), (b"[1, 2]", "not a manifest (a JSON list"),
                       (None, f"more than a manifest holds ({MAX_MANIFEST_BYTES:,} at most)")):
        if data is None:
            with open(f, "wb") as fh:   # sparse: 17 MiB on paper, nothing on disk or in memory
                fh.truncate(MAX_MANIFEST_BYTES + (1 << 20))
        else:
            f.write_bytes(data)
        with pytest.raises(Exception, match=re.escape(says)):
            Store(root).manifest()
        assert main(["report", str(root)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "manifest.json" in err[0] and "Traceback" not in err[0]
