"""``python -m flexjoint``: the runner's commands from Python, and sweeps on a running Dask cluster.

    python -m flexjoint                                   # the main job into out/paper/
    python -m flexjoint run scenarios/wall.toml           # a scenario into out/<name>/
    python -m flexjoint sweep scenarios/sweeps/stability_map.toml --dask tcp://HOST:8786
    python -m flexjoint fmu                               # where the packaged FMUs are

The sweep writes out/sweep-<name>/summary.csv and map.png, as ``cargo run --release -- sweep``
does; with ``--dask`` every run is a task on the cluster whose scheduler is at that address
(every worker needs flexjoint installed, the same version).
"""

from __future__ import annotations

import argparse
import os
import sys

import flexjoint


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m flexjoint", description=__doc__.split("\n\n")[0])
    p.add_argument("--fmu-dir", help="FMUs other than the package's (default: the installed ones)")
    sub = p.add_subparsers(dest="command")
    r = sub.add_parser("run", help="run a scenario file (TOML)")
    r.add_argument("scenario")
    r.add_argument("--out", help="output folder; default out/<scenario name>")
    s = sub.add_parser("sweep", help="run a sweep file: locally, or on a Dask cluster with --dask")
    s.add_argument("sweep")
    s.add_argument("--out", help="output folder; default out/sweep-<name>")
    s.add_argument("--batch", type=int, default=None, help="runs per Dask task (default: 8 tasks a worker)")
    s.add_argument(
        "--dask",
        metavar="ADDRESS",
        help="the scheduler of a running Dask cluster (tcp://HOST:PORT); default: this machine's cores",
    )
    sub.add_parser("fmu", help="print the paths of the packaged FMUs and the SSP")
    return p


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    try:
        if args.command is None:
            r = flexjoint.main_job(fmu_dir=args.fmu_dir)
            print(f"  written: {r.out_dir}")
        elif args.command == "run":
            name = flexjoint._native.check_scenario(os.fspath(args.scenario))["name"]
            out = args.out or os.path.join("out", name)
            flexjoint.run(args.scenario, out=out, fmu_dir=args.fmu_dir)
        elif args.command == "sweep":
            return _sweep(args)
        elif args.command == "fmu":
            for version in (2, 3):
                folder = flexjoint.fmu_dir(version)
                for f in sorted(os.listdir(folder)):
                    if f.endswith(".fmu"):
                        print(f"FMI {version}.0  {os.path.join(folder, f)}")
            print(f"SSP      {flexjoint.ssp()}")
    except (flexjoint.ScenarioError, flexjoint.RunError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    return 0


def _sweep(args) -> int:
    name = flexjoint._plan(args.sweep)[0]
    out = args.out or os.path.join("out", f"sweep-{name}")
    client = None
    if args.dask:
        from distributed import Client

        client = Client(args.dask)
        print(f"sweep {name} on {args.dask}: {len(client.scheduler_info()['workers'])} workers", flush=True)
    try:
        result = flexjoint.sweep(args.sweep, client, out=out, fmu_dir=args.fmu_dir, batch=args.batch)
    finally:
        if client is not None:
            client.close()
    failed = result.failed
    print(f"{result.name}: {len(result)} runs, {result.stable} stable; {os.path.join(out, 'summary.csv')}")
    for row in failed[:5]:
        print(f"  run {row['run']} stopped: {row['error']}", file=sys.stderr)
    if len(failed) > 5:
        print(f"  ... and {len(failed) - 5} more runs stopped (see the error column)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
