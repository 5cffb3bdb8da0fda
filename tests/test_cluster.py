"""A real multi-process Ray cluster, as a user with several machines runs one: a head and a
worker node started with `ray start` as separate processes, `qmanip reproduce --backend ray
--ray-address ...` against it, tables identical to the loky run, a task worker killed mid-run
(its unit is retried, nothing finished is lost), and the cluster shut down."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from qmanip.experiments import Store

pytestmark = pytest.mark.slow


def _ray_cli():
    exe = Path(sys.executable).with_name("ray")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "ray.scripts.scripts"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _tables(root):
    out = {}
    for kind in ("learn", "bounds"):
        df = Store(root).read(kind)
        if df.empty:
            continue
        if "returns" in df:
            df["returns"] = df["returns"].map(lambda a: tuple(np.asarray(a).tolist()))
        out[kind] = df.sort_values("unit").reset_index(drop=True)
    return out


def _qmanip(*args, **kw):
    return subprocess.run([sys.executable, "-m", "qmanip.cli", *args, "--no-progress"], capture_output=True, text=True,
                          **kw)


@pytest.fixture
def cluster(tmp_path):
    pytest.importorskip("ray")
    ray = _ray_cli()
    env = {**os.environ, "RAY_USAGE_STATS_ENABLED": "0"}
    common = ["--num-cpus=1", "--disable-usage-stats"]
    for attempt in range(3):  # a free port can be taken before Ray binds it, or its start time out: a fresh try
        port = _free_port()
        head = subprocess.run(ray + ["start", "--head", f"--port={port}", "--include-dashboard=false", *common],
                              capture_output=True, text=True, env=env)
        if head.returncode == 0:
            break
        subprocess.run(ray + ["stop", "--force"], capture_output=True, env=env)
    assert head.returncode == 0, f"ray start --head failed 3 times: {head.stderr[-2000:]}"
    try:
        subprocess.run(ray + ["start", f"--address=127.0.0.1:{port}", *common], check=True, capture_output=True,
                       env=env)
        yield f"127.0.0.1:{port}"
    finally:
        subprocess.run(ray + ["stop", "--force"], capture_output=True, env=env)


def test_ray_cluster_equals_loky_and_retries_a_killed_worker(cluster, tmp_path):
    specs = ["heatmaps", "summary"]
    a = _qmanip("reproduce", *specs, "--quick", "--seeds", "2", "--backend", "ray", "--ray-address", cluster,
                "--out", str(tmp_path / "ray"))
    assert a.returncode == 0, a.stderr[-2000:]
    assert "on 2 ray workers" in a.stdout or "ray workers" in a.stdout
    b = _qmanip("reproduce", *specs, "--quick", "--seeds", "2", "--out", str(tmp_path / "loky"))
    assert b.returncode == 0, b.stderr[-2000:]
    ta, tb = _tables(tmp_path / "ray"), _tables(tmp_path / "loky")
    for kind in ta:
        pd.testing.assert_frame_equal(ta[kind], tb[kind])

    # a worker process dies mid-run: Ray retries its task, and the store ends whole
    run = subprocess.Popen([sys.executable, "-m", "qmanip.cli", "reproduce", "gridworlds", "--quick", "--seeds", "3",
                            "--backend", "ray", "--ray-address", cluster, "--out", str(tmp_path / "killed"),
                            "--no-progress"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    killed = None
    deadline = time.time() + 120
    while killed is None and time.time() < deadline and run.poll() is None:
        found = subprocess.run(["pgrep", "-f", "ray::_ray_task"], capture_output=True, text=True).stdout.split()
        if found:
            killed = int(found[0])
            os.kill(killed, signal.SIGKILL)
        time.sleep(0.05)
    out, err = run.communicate(timeout=600)
    assert killed is not None, "no task worker was seen running"
    assert run.returncode == 0, err[-2000:]
    done = Store(tmp_path / "killed").done()
    whole = _qmanip("reproduce", "gridworlds", "--quick", "--seeds", "3", "--out", str(tmp_path / "whole"))
    assert whole.returncode == 0
    assert done == Store(tmp_path / "whole").done()
    tk, tw = _tables(tmp_path / "killed"), _tables(tmp_path / "whole")
    pd.testing.assert_frame_equal(tk["learn"], tw["learn"])
