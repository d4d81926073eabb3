"""The compute limit of a sweep beside what flexjoint's sweeps reach, and the plant's step beside
MuJoCo's, measured in one go so that the ratios are fair (issue 28). A benchmark, not a test: it
prints figures and asserts only that every way of sweeping gave the same rows.

    .venv/bin/python python/bench/sweep_limit.py [--runs 1000] [--duration 0.2] [--workers 2] [--no-mujoco]

What it measures, in this order, on a sweep of seeded random gains of a short scenario (0.2 s at
1 ms through the FMUs, a push):
  - the compute limit: the co-simulation alone of one run, in this process (the median over 40
    runs of the runner's own timing of its steps), times the runs, divided by the cores;
  - runs/s and efficiency (limit / wall) of, and the CPU time spent by: the local sweep (`flexjoint sweep FILE`, the
    runner's threads, the whole command as a user runs it); the same through the Python
    package (`flexjoint.sweep(sweep)`); a LocalCluster of `--workers` processes through the
    package (`flexjoint.sweep(sweep, client)`, its default batch);
  - Dask's cost per task (1,000 tasks that do nothing) and per run (the cluster's time per run
    beyond the run itself), and the FMU load time of each worker, once;
  - the plant's µs per 1 ms step and its error against the exact reference, beside MuJoCo RK4
    and Euler at the same step (python/bench/mujoco_compare.py, run here).

The machine is shared: read the figures of one run against each other, with the load printed.
"""

import argparse
import logging
import math
import os
import pathlib
import resource
import statistics
import subprocess
import sys
import tempfile
import time

import flexjoint
from flexjoint import _native

REPO = pathlib.Path(__file__).resolve().parents[2]


def sweep_of(runs: int, duration: float) -> dict:
    # Seeded random samples of two gains: every run is different, and every process draws the same.
    return {
        "name": "limit",
        "couplings": ["direct"],
        "set": {"duration": duration, "push": [{"start": 0.05, "end": 0.15, "force": [2.0, 0.0]}]},
        "random": {
            "samples": runs,
            "seed": 2020,
            "ranges": {"gains.K_theta[2]": [1.0, 4.0], "gains.K_tau[1]": [5.0, 20.0]},
        },
    }


def noop(x):
    return x


def load_time_here(fmu_dir):
    # A task, so that it runs on the worker's executor thread: the thread that ran the sweep's
    # tasks and holds their loaded FMUs.
    return _native.load_time(fmu_dir)


def cpu_self() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def cpu_children() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def binary() -> pathlib.Path:
    exe = REPO / "target" / "release" / "flexjoint"
    if not exe.exists():
        subprocess.run(["cargo", "build", "--release"], cwd=REPO, check=True)
    return exe


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=0.2, help="simulated seconds per run")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the LocalCluster")
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds; the best of each is kept")
    ap.add_argument("--no-mujoco", action="store_true", help="leave out the plant against MuJoCo")
    args = ap.parse_args()
    from distributed import Client, LocalCluster

    cores = os.cpu_count()
    sweep = sweep_of(args.runs, args.duration)
    points = flexjoint.sweep_points(sweep)
    n = len(points)
    fmus = flexjoint.fmu_dir()
    print(f"machine: {cores} cores, load {load()}; {n} runs of {args.duration} s at 1 ms through the FMUs")

    # One run alone, in this process: the runner's timing of its steps (the co-simulation), of
    # renewing and initializing the FMUs, and the whole call.
    calls, cosim, setup = [], [], []
    for p in points[:40]:
        t0 = time.perf_counter()
        run = flexjoint.run(p)
        calls.append(time.perf_counter() - t0)
        cosim.append(run.wall_time)
        setup.append(run.setup_time)
    one_cosim = statistics.median(cosim)
    one_call = statistics.median(calls)
    limit = one_cosim * n / cores
    print(
        f"one run alone: co-simulation {1e3 * one_cosim:.2f} ms, renew and initialize "
        f"{1e3 * statistics.median(setup[1:]):.2f} ms, the whole call {1e3 * one_call:.2f} ms "
        f"(median of 40); the FMUs loaded once in {1e3 * _native.load_time(fmus):.1f} ms"
    )
    print(f"compute limit: {1e3 * one_cosim:.2f} ms x {n} runs / {cores} cores = {limit:.3f} s ({n / limit:.0f} runs/s)")

    with tempfile.TemporaryDirectory() as tmp:
        file = pathlib.Path(tmp) / "limit.toml"
        file.write_text(_native.dict_to_toml(sweep))
        exe = binary()

        def command_line():
            done = subprocess.run(
                [str(exe), "--fmu-dir", fmus, "sweep", str(file), "--out", str(pathlib.Path(tmp) / "out")],
                capture_output=True, text=True,
            )
            if done.returncode != 0:
                sys.exit(done.stderr)

        cluster = LocalCluster(
            n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0",
            silence_logs=logging.CRITICAL,
        )
        client = Client(cluster)
        best = {}

        def cpu_now():
            # This process (the client, the scheduler's thread, the local sweep's threads), the
            # command line once it ended, and every worker process.
            workers = client.run(cpu_self)
            return cpu_self() + cpu_children() + sum(workers.values())

        try:
            client.wait_for_workers(args.workers)
            client.gather(client.map(noop, range(4), pure=False))
            local = None
            for r in range(1, args.rounds + 1):
                for label, call in (
                    ("local sweep (command line)", command_line),
                    ("local sweep (Python)", lambda: flexjoint.sweep(sweep, progress=False)),
                    (f"LocalCluster, {args.workers} workers", lambda: flexjoint.sweep(sweep, client, progress=False)),
                ):
                    c0 = cpu_now()
                    t0 = time.perf_counter()
                    result = call()
                    wall = time.perf_counter() - t0
                    cpu = cpu_now() - c0
                    if result is not None:
                        rows = result.to_pandas()
                        if local is None:
                            local = rows
                        assert rows.equals(local), f"{label}: rows differ from the local sweep's"
                    if wall < best.get(label, (math.inf, 0))[0]:
                        best[label] = (wall, cpu)
                    print(
                        f"round {r}: {label:28s} {n / wall:7.1f} runs/s ({wall:6.3f} s, {cpu:6.3f} CPU-s: "
                        f"{cpu / wall:.2f} cores), load {load()}"
                    )
            workers = list(client.scheduler_info()["workers"])
            loads = [client.submit(load_time_here, fmus, workers=[w], pure=False).result() for w in workers]
            walls = []
            for _ in range(3):
                t0 = time.perf_counter()
                client.gather(client.map(noop, range(1000), pure=False))
                walls.append((time.perf_counter() - t0) / 1000)
            per_task = min(walls)
        finally:
            client.close()
            cluster.close()

    batch = max(1, math.ceil(n / (flexjoint.TASKS_PER_WORKER * args.workers)))
    dask_wall = best[f"LocalCluster, {args.workers} workers"][0]
    print(f"\nbest of {args.rounds} rounds (rows equal in every one); compute limit {limit:.3f} s:")
    print(
        f"  {'':28s} {'runs/s':>8s} {'wall s':>7s} {'limit / wall':>12s} {'CPU-s':>6s} {'cores used':>10s}"
        f" {'limit x cores / CPU':>19s}"
    )
    for label, (wall, cpu) in best.items():
        print(
            f"  {label:28s} {n / wall:8.1f} {wall:7.3f} {limit / wall:12.0%} {cpu:6.3f} {cpu / wall:10.2f}"
            f" {limit * cores / cpu:19.0%}"
        )
    print(
        "  (limit x cores / CPU: the share of the CPU time the sweep spent that was its runs' "
        "co-simulation; the cores used below the machine's are what the machine's other load took)"
    )
    print(
        f"Dask: {1e3 * per_task:.2f} ms per task doing nothing (best of 3 x 1000); the sweep's "
        f"{math.ceil(n / batch)} tasks of {batch} runs cost "
        f"{1e3 * (dask_wall * args.workers / n - one_call):.2f} ms per run beyond the run itself"
    )
    print(
        "FMU load time, once per worker: "
        + ", ".join(f"{1e3 * t:.1f} ms" if t is not None else "not loaded" for t in loads)
    )
    if not args.no_mujoco:
        print(f"\nthe plant's step against MuJoCo's (python/bench/mujoco_compare.py), load {load()}:")
        sys.stdout.flush()
        subprocess.run([sys.executable, str(REPO / "python" / "bench" / "mujoco_compare.py")], check=True)


if __name__ == "__main__":
    main()
