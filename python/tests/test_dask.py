"""Sweeps on a real Dask cluster on this machine: a LocalCluster of 2 worker processes (one
thread each), each run a task. The rows equal the local sweep's (the runner's threads), run for
run; a run that fails is reported in its row and the sweep completes; a worker killed in the
middle of a sweep has its tasks run again elsewhere, and every row is there exactly once.

No timing is asserted; the timeouts are generous, for a loaded 2-core machine.
"""

import logging
import math
import os
import signal
import threading
import time

import pytest

flexjoint = pytest.importorskip("flexjoint", reason="install the package: pip install python/flexjoint")
distributed = pytest.importorskip("distributed", reason="pip install 'dask[distributed]'")

from distributed import Client, LocalCluster  # noqa: E402

# Short runs through the FMUs: a grid and seeded random samples, with and without the delay.
GRID = {
    "name": "grid",
    "couplings": ["direct", "delayed"],
    "set": {"duration": 0.5, "push": [{"start": 0.1, "end": 0.4, "force": [2.0, 0.0]}]},
    "grid": {"gains.K_theta[2]": [2.0, 4.5, 7.0], "controller.I_M[2]": [0.002, 0.003]},
}
RANDOM = {
    "name": "random",
    "couplings": ["delayed"],
    "set": {"duration": 0.5, "push": []},
    "random": {
        "samples": 6,
        "seed": 11,
        "ranges": {"gains.K_theta[2]": [1.0, 6.0], "plant.mass_scale": [0.8, 1.3]},
    },
}


def same(a, b):
    """Rows equal value for value (NaN equal to NaN: the compliance of a run without a push)."""
    assert a.keys() == b.keys()
    for k in a:
        x, y = a[k], b[k]
        if isinstance(x, float) and math.isnan(x):
            assert isinstance(y, float) and math.isnan(y), (k, x, y)
        else:
            assert x == y, (k, x, y)


@pytest.fixture(scope="module")
def client():
    cluster = LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        dashboard_address=":0",
        # The killed worker's nanny restarts it; let tasks survive a worker death or two.
        silence_logs=logging.ERROR,
    )
    c = Client(cluster, timeout="120s")
    c.wait_for_workers(2, timeout=120)
    yield c
    c.close()
    cluster.close()


@pytest.mark.parametrize("sweep", [GRID, RANDOM], ids=["grid", "random"])
def test_a_dask_sweep_gives_the_local_sweeps_rows(client, sweep):
    local = flexjoint.sweep(sweep)
    remote = flexjoint.sweep(sweep, client, progress=False)
    assert len(remote) == len(local) == len(flexjoint.sweep_points(sweep))
    assert [r["run"] for r in remote] == list(range(len(local)))
    for a, b in zip(local, remote):
        same(a, b)
    assert all(r["error"] is None for r in remote)
    assert remote.columns == local.columns
    assert remote.to_pandas().equals(local.to_pandas())
    # Several runs per task: the same rows.
    batched = flexjoint.sweep(sweep, client, progress=False, batch=5)
    assert batched.to_pandas().equals(local.to_pandas())


def test_a_task_can_return_the_signals_too(client):
    points = flexjoint.sweep_points(GRID)[:4]
    pairs = client.gather(client.map(flexjoint.run_point, points, signals=True, pure=False))
    for point, (row, run) in zip(points, pairs):
        same(row, flexjoint.run_point(point))
        assert (run.data == flexjoint.run(point).data).all()


def test_the_dask_sweep_writes_the_local_sweeps_files(client, tmp_path):
    flexjoint.sweep(GRID, out=tmp_path / "local")
    flexjoint.sweep(GRID, client, out=tmp_path / "dask", progress=False)
    for f in ("summary.csv", "map.png"):
        assert (tmp_path / "dask" / f).read_bytes() == (tmp_path / "local" / f).read_bytes(), f


def test_a_failing_run_is_its_row_and_the_sweep_completes(client):
    # A torsional spring 10^6 times stiffer in the plant, at one physics step per millisecond:
    # the plant blows up and the controller FMU refuses its measurements. The runner stops that
    # run with its message; the others run to the end, on Dask as locally.
    sweep = {
        "name": "failing",
        "couplings": ["direct", "delayed"],
        "set": {"duration": 0.3, "push": [], "plant": {"substeps": 1, "arm": {"K": [9.0, 4.0]}}},
        "grid": {"plant.arm.K[2]": [4.0, 4.0e7, 5.0]},
    }
    local = flexjoint.sweep(sweep)
    remote = flexjoint.sweep(sweep, client, progress=False)
    assert len(remote) == 6
    for a, b in zip(local, remote):
        same(a, b)
    failed = [r["run"] for r in remote.failed]
    assert failed == [2, 3], remote.rows
    for k in failed:
        assert "fmi2GetReal failed" in remote[k]["error"] and not remote[k]["completed"]
    assert all(r["completed"] for r in remote if r["run"] not in failed)


def test_runs_that_cannot_start_are_rows_and_the_sweep_completes(client, tmp_path):
    # Two points of the sweep cannot run (no FMUs where they look): their rows say why, in the
    # runner's words, and the other rows are the local sweep's.
    points = flexjoint.sweep_points(GRID)
    broken = {1, 4}
    futures = client.map(
        flexjoint.run_point,
        points,
        [str(tmp_path / "nowhere") if p.index in broken else None for p in points],
        pure=False,
    )
    rows = client.gather(futures)
    local = flexjoint.sweep(GRID)
    for row, expected in zip(rows, local):
        if row["run"] in broken:
            assert not row["completed"] and not row["stable"]
            assert "cannot load" in row["error"] and "ImpedanceController.fmu" in row["error"]
        else:
            same(row, expected)
    # The same through flexjoint.sweep, every run failing: all rows present, none raising.
    result = flexjoint.sweep(GRID, client, fmu_dir=tmp_path / "nowhere", progress=False)
    assert len(result) == len(points) and len(result.failed) == len(points)


def test_a_worker_killed_mid_sweep_and_every_row_is_there_once(client):
    sweep = {
        "name": "kill",
        "couplings": ["direct", "delayed"],
        "set": {"duration": 1.0, "push": []},
        "grid": {"gains.K_theta[2]": [1.0, 2.0, 3.0, 4.0, 4.5, 5.0], "controller.I_M[2]": [0.002, 0.003, 0.004]},
    }
    n = len(flexjoint.sweep_points(sweep))
    assert n == 36
    pids = client.run(os.getpid)  # {worker address: pid}
    assert len(pids) == 2

    outcome = {}

    def run_sweep():
        try:
            outcome["result"] = flexjoint.sweep(sweep, client, progress=False)
        except BaseException as e:  # noqa: BLE001  (reported by the test below)
            outcome["error"] = e

    thread = threading.Thread(target=run_sweep)
    thread.start()

    # Wait until the sweep is under way (some runs done, most not), then kill one worker process.
    def states(dask_scheduler):
        counts = {}
        for key, ts in dask_scheduler.tasks.items():
            if str(key).startswith("flexjoint-kill-"):
                counts[ts.state] = counts.get(ts.state, 0) + 1
        return counts

    killed = None
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline and thread.is_alive():
        counts = client.run_on_scheduler(states)
        done = counts.get("memory", 0)
        if 2 <= done <= n - 10:
            address, pid = sorted(pids.items())[0]
            os.kill(pid, signal.SIGKILL)
            killed = (address, pid, done)
            print(f"killed worker {address} (pid {pid}) with {done} of {n} runs done")
            break
        time.sleep(0.02)
    thread.join(timeout=600)
    assert not thread.is_alive(), "the sweep did not finish after the kill"
    assert killed is not None, "the sweep ended before a worker could be killed mid-way"
    assert "error" not in outcome, outcome.get("error")
    result = outcome["result"]
    # Every row once, in order, each the local sweep's.
    assert [r["run"] for r in result] == list(range(n))
    local = flexjoint.sweep(sweep)
    for a, b in zip(local, result):
        same(a, b)
    # The killed worker's process is gone; its nanny started another.
    client.wait_for_workers(2, timeout=120)
    assert killed[1] not in client.run(os.getpid).values()


def test_the_command_line_runs_a_sweep_on_a_running_cluster(client, tmp_path):
    import subprocess
    import sys

    file = tmp_path / "grid.toml"
    file.write_text(flexjoint._native.dict_to_toml(GRID))
    address = client.scheduler.address
    done = subprocess.run(
        [sys.executable, "-m", "flexjoint", "sweep", str(file), "--dask", address, "--out", str(tmp_path / "dask")],
        capture_output=True, text=True, timeout=600,
    )
    assert done.returncode == 0, done.stderr
    assert f"on {address}: 2 workers" in done.stdout and "grid: 12 runs" in done.stdout
    flexjoint.sweep(file, out=tmp_path / "local")
    assert (tmp_path / "dask" / "summary.csv").read_bytes() == (tmp_path / "local" / "summary.csv").read_bytes()


def _load_time_on_this_worker(fmu_dir):
    # Runs as a task: on the worker's executor thread, the one that ran the sweep's tasks.
    from flexjoint import _native

    return _native.load_time(fmu_dir)


def test_workers_load_the_fmus_once_and_the_warnings_come_by_kind(client, capfd):
    # GRID's K_theta[2] = 4.5 and 7 are unstable behind the delay, 7 also with feedthrough:
    # the controller FMU warns in those runs, once each.
    remote = flexjoint.sweep(GRID, client, progress=False)
    warned = [r for r in remote if r["warnings"]]
    assert warned and all(
        r["warnings"] == "controller FMU: the sampled motor loop of joint 2 is unstable ×1" for r in warned
    ), [r["warnings"] for r in warned]
    assert all(not r["warnings"] for r in remote if r["stable"]), "a stable run has no warning"
    err = capfd.readouterr().err
    lines = [l for l in err.splitlines() if "warning: controller FMU: the sampled motor loop" in l]
    assert len(lines) == 1, err
    assert f"in {len(warned)} of {len(remote)} runs" in lines[0]
    # The local sweep's rows carry the same warnings.
    local = flexjoint.sweep(GRID, progress=False)
    assert [r["warnings"] for r in local] == [r["warnings"] for r in remote]
    # Each worker's thread loaded the FMUs once and kept them for every later task.
    folder = flexjoint.fmu_dir()
    workers = list(client.scheduler_info()["workers"])
    first = [client.submit(_load_time_on_this_worker, folder, workers=[w], pure=False).result() for w in workers]
    flexjoint.sweep(GRID, client, progress=False, batch=1)
    again = [client.submit(_load_time_on_this_worker, folder, workers=[w], pure=False).result() for w in workers]
    ran = [t for t in first if t is not None]
    assert ran, "no worker ran a task of the sweep"
    assert [t for t in again if t is not None][: len(ran)] == ran, "a worker loaded the FMUs again"
