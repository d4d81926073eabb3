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
    ap.add_argument("--rounds", type=int, default=2, help="alternating rounds; the best of each is kept")
    ap.add_argument("--batch", type=int, default=10, help="runs per task of the batched Dask sweep")
    args = ap.parse_args()
    from distributed import Client, LocalCluster

    sweep = sweep_of(args.runs, args.duration)
    points = flexjoint.sweep_points(sweep)
    n = len(points)
    print(f"machine: {os.cpu_count()} cores, load {load()}; {n} runs of {args.duration} s at 1 ms through the FMUs")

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
        f"one run alone:             {1e3 * one:6.1f} ms (median of {len(sample)}): "
        f"{1e3 * statistics.median(setup):.1f} ms loading the FMUs, {1e3 * statistics.median(steps):.1f} ms stepping"
    )

    cluster = LocalCluster(
        n_workers=args.workers, threads_per_worker=1, processes=True, dashboard_address=":0", silence_logs=logging.CRITICAL
    )
    client = Client(cluster)
    best = {}
    try:
        client.wait_for_workers(args.workers)
        client.gather(client.map(flexjoint.run_point, points[:4], pure=False))  # import flexjoint on the workers
        local = None
        for r in range(1, args.rounds + 1):
            for label, call in (
                ("local threads", lambda: flexjoint.sweep(sweep, progress=False)),
                (f"Dask, {args.workers} procs", lambda: flexjoint.sweep(sweep, client, progress=False)),
                (
                    f"Dask, {args.batch} runs/task",
                    lambda: flexjoint.sweep(sweep, client, progress=False, batch=args.batch),
                ),
            ):
                t0 = time.perf_counter()
                result = call()
                wall = time.perf_counter() - t0
                if local is None:
                    local = result.to_pandas()
                assert result.to_pandas().equals(local), f"{label}: rows differ from the local sweep's"
                best[label] = max(best.get(label, 0.0), n / wall)
                print(f"round {r}: {label:20s} {n / wall:6.1f} runs/s ({wall:5.1f} s), load {load()}")
        walls = []
        for _ in range(3):
            t0 = time.perf_counter()
            client.gather(client.map(noop, range(1000), pure=False))
            walls.append((time.perf_counter() - t0) / 1000)
        per_task = min(walls)
    finally:
        client.close()
        cluster.close()
    print(f"best of {args.rounds} rounds (rows equal in every one):")
    for label, rate in best.items():
        print(f"  {label:20s} {rate:6.1f} runs/s, {rate * one / args.workers:4.0%} of {args.workers} cores in runs")
    print(
        f"Dask, a task doing nothing (best of 3 x 1000): {1e3 * per_task:.2f} ms per task "
        f"({1 / per_task:.0f} tasks/s, scheduler, client and workers on these {os.cpu_count()} cores)"
    )


if __name__ == "__main__":
    main()
