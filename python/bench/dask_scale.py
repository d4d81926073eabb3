"""Scale figures of flexjoint's sweeps: a 1,000-run sweep of a short scenario on this machine's
threads (the runner's local sweep) and on a Dask LocalCluster of 2 worker processes, and the
per-task overhead of Dask. A benchmark, not a test: it prints figures and asserts only that the
two sweeps gave the same rows.

    .venv/bin/python python/bench/dask_scale.py [--runs 1000] [--duration 0.2] [--workers 2]

What it measures:
  - runs/s on local threads: flexjoint.sweep(sweep), the runner's threads on every core;
  - runs/s on the LocalCluster: flexjoint.sweep(sweep, client), one task per run;
  - one run alone: the mean time of flexjoint.run_point on one core, in this process (loading
    the two FMUs, stepping them, the summary);
  - Dask's cost per task: 1,000 tasks that do nothing, through the same cluster, and the
    cluster's time per run beyond the run itself (wall x workers / runs - one run alone).

The machine is shared: read the figures of one run against each other, with the load printed.
"""

import argparse
import logging
import os
import statistics
import time

import flexjoint


def sweep_of(runs: int, duration: float) -> dict:
    # Seeded random samples of two gains: every run is different, and every process draws the same.
    return {
        "name": "scale",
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


def load() -> str:
    with open("/proc/loadavg") as f:
        return " ".join(f.read().split()[:3])


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--duration", type=float, default=0.2, help="simulated seconds per run")
    ap.add_argument("--workers", type=int, default=2, help="worker processes of the LocalCluster")
    args = ap.parse_args()
    from distributed import Client, LocalCluster

    sweep = sweep_of(args.runs, args.duration)
    points = flexjoint.sweep_points(sweep)
    print(f"machine: {os.cpu_count()} cores, load {load()}; {len(points)} runs of {args.duration} s at 1 ms through the FMUs")

    # One run alone, on one core, in this process: in all, and its two parts as the runner times
    # them (loading the two FMUs: unzip, load the library, instantiate; then the steps).
    sample = points[:40]
    t, setup, steps = [], [], []
    for p in sample:
        t0 = time.perf_counter()
        run = flexjoint.run(p)
        t.append(time.perf_counter() - t0)
        setup.append(run.setup_time)
        steps.append(run.wall_time)
    one = statistics.median(t)
    print(
        f"one run alone:            {1e3 * one:7.1f} ms (median of {len(sample)}): "
        f"{1e3 * statistics.median(setup):.1f} ms loading the FMUs, {1e3 * statistics.median(steps):.1f} ms stepping"
    )

    t0 = time.perf_counter()
    local = flexjoint.sweep(sweep, progress=False)
    wall_local = time.perf_counter() - t0
    print(f"local threads:            {len(points) / wall_local:7.1f} runs/s ({wall_local:.1f} s), load {load()}")

    cluster = LocalCluster(
        n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.ERROR
    )
    client = Client(cluster)
    try:
        client.wait_for_workers(args.workers)
        client.gather(client.map(flexjoint.run_point, points[:4], pure=False))  # import flexjoint on the workers
        t0 = time.perf_counter()
        remote = flexjoint.sweep(sweep, client, progress=False)
        wall_dask = time.perf_counter() - t0
        print(
            f"LocalCluster, {args.workers} procs:  {len(points) / wall_dask:7.1f} runs/s ({wall_dask:.1f} s), load {load()}"
        )
        assert [r["run"] for r in remote] == [r["run"] for r in local]
        mismatched = sum(
            any(a[k] != b[k] and a[k] == a[k] for k in a) for a, b in zip(local, remote)
        )
        assert mismatched == 0, f"{mismatched} rows differ between the local and the Dask sweep"

        n = 1000
        t0 = time.perf_counter()
        client.gather(client.map(noop, range(n), pure=False))
        wall_noop = time.perf_counter() - t0
        beyond = wall_dask * args.workers / len(points) - one
        print(f"Dask, a task doing nothing: {1e3 * wall_noop / n:5.2f} ms per task ({n / wall_noop:.0f} tasks/s)")
        print(f"Dask, per run beyond the run: {1e3 * beyond:5.1f} ms per task per worker")
        print(
            f"efficiency: local {one * len(points) / (os.cpu_count() * wall_local):.0%}, "
            f"Dask {one * len(points) / (args.workers * wall_dask):.0%} of {args.workers} cores busy with runs"
        )
    finally:
        client.close()
        cluster.close()


if __name__ == "__main__":
    main()
