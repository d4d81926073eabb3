"""flexjoint: the backstepping impedance controller of Jiang & Irie (2020) for a 2-link
flexible-joint arm, as FMI Co-Simulation FMUs, with the project's Rust runner and sweeps on Dask.

    import flexjoint, fmpy
    fmpy.simulate_fmu(flexjoint.fmu("ImpedanceController"), output_interval=1e-3)  # the FMUs ship in the wheel

    run = flexjoint.run("scenarios/wall.toml")                 # or a dict with the same fields
    run["p[1]"], run.summary["free_error"], run.to_pandas()
    run.figures("out/wall")                                    # the paper's figures 2 to 7, V
    flexjoint.animate(run, "wall.gif")                         # the arm moving; inline in Jupyter

    result = flexjoint.sweep("scenarios/sweeps/stability_map.toml", client=dask_client)
    result.to_pandas()                                          # one row per run

Runs go through the Rust runner (the same code as ``cargo run --release -- run``): the scenario
fields, defaults and error messages are the runner's (docs/scenarios.md).
"""

from __future__ import annotations

import base64
import html
import math
import os
import pathlib
import sys
import uuid
from dataclasses import dataclass
from typing import Any, Iterator, Mapping, Optional, Sequence, Union

import numpy as np

from . import _native
from ._native import RunError, ScenarioError

__all__ = [
    "fmu",
    "fmu_dir",
    "ssp",
    "run",
    "main_job",
    "Run",
    "animate",
    "Animation",
    "sweep",
    "sweep_points",
    "run_point",
    "run_points",
    "Point",
    "SweepResult",
    "ScenarioError",
    "RunError",
    "COLUMNS",
]

#: The signals of a run, named as in the FMUs (the columns of the runner's results.csv).
COLUMNS: tuple = tuple(_native.COLUMNS)

Source = Union[str, os.PathLike, Mapping[str, Any]]

_PACKAGE_FMUS = pathlib.Path(__file__).resolve().parent / "fmu"


# --- the FMUs -----------------------------------------------------------------------------------


def fmu_dir(fmi_version: int = 2) -> str:
    """The folder of the packaged FMUs: FMI 2.0 (``fmi_version=2``) or 3.0 (``3``).

    It is the wheel's own copy, unless the environment variable FLEXJOINT_FMU_DIR names another
    folder laid out as ``cargo run --release -- fmu`` writes ``fmu/`` (e.g. a repository's).
    """
    if fmi_version not in (2, 3):
        raise ValueError(f"fmi_version must be 2 or 3, not {fmi_version!r}")
    base = pathlib.Path(os.environ.get("FLEXJOINT_FMU_DIR") or _PACKAGE_FMUS)
    folder = base if fmi_version == 2 else base / "fmi3"
    if not folder.is_dir():
        raise FileNotFoundError(
            f"no FMUs in {folder}: this install of flexjoint has none (an install by `maturin develop` "
            "does not package them). Install with `pip install python/flexjoint` from the repository, "
            "or set FLEXJOINT_FMU_DIR to a folder written by `cargo run --release -- fmu`."
        )
    return str(folder)


def fmu(name: str, fmi_version: int = 2) -> str:
    """The path of a packaged FMU: ``"ImpedanceController"``, ``"FlexibleJointArm"`` or
    ``"FlexibleJointArmHIL"``; FMI 2.0 by default, ``fmi_version=3`` for FMI 3.0."""
    folder = pathlib.Path(fmu_dir(fmi_version))
    path = folder / f"{name.removesuffix('.fmu')}.fmu"
    if not path.is_file():
        known = sorted(p.stem for p in folder.glob("*.fmu"))
        raise FileNotFoundError(f"no FMU {name!r} in {folder}; the FMUs are {', '.join(known) or 'missing'}")
    return str(path)


def ssp() -> str:
    """The path of the packaged SSP system (FlexibleJointImpedance.ssp): the controller FMU wired
    to the plant FMU with the paper's parameters, for fmpy's ``simulate_ssp`` or libcosim."""
    path = pathlib.Path(fmu_dir(2)) / _native.SSP_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no {path}: reinstall flexjoint (pip install python/flexjoint)")
    return str(path)


def _fmus_for(backend: str, given: Optional[Union[str, os.PathLike]]) -> str:
    """The FMU folder a run uses: the one given, or the package's; a reference run needs none."""
    if given is not None:
        return os.fspath(given)
    if backend == "reference":
        return str(_PACKAGE_FMUS)
    return fmu_dir(2)


# --- one run ------------------------------------------------------------------------------------


class Run:
    """A finished run: its signals under the FMU names, its summary, and why it stopped early
    (``error``, None when it ran to the end).

    ``run["theta[1]"]`` is a NumPy array; ``run.signals`` holds them all; ``run.data`` is the
    whole (steps x len(COLUMNS)) float64 array; ``run.to_pandas()`` a DataFrame indexed by time.
    """

    def __init__(self, raw: Mapping[str, Any], out_dir: Optional[str] = None):
        columns = tuple(raw["columns"])
        self.name: str = raw["name"]
        self.columns: tuple = columns
        self.data: np.ndarray = np.frombuffer(raw["data"], dtype=np.float64).reshape(-1, len(columns))
        self.data.flags.writeable = False
        self.summary: dict = dict(raw["summary"])
        self.error: Optional[str] = raw["error"]
        self.wall_time: float = raw["wall_time"]
        self.setup_time: float = raw["setup_time"]
        self.step: float = raw["step"]
        self.duration: float = raw["duration"]
        self.out_dir: Optional[str] = out_dir
        # What the animation needs of the scenario (link lengths, the wall, the sensor's bias).
        self.scene: dict = dict(raw["scene"])

    @property
    def signals(self) -> dict:
        """Every signal as a NumPy array (views of ``data``); ``saturated`` as booleans."""
        out = {name: self.data[:, k] for k, name in enumerate(self.columns)}
        out["saturated"] = out["saturated"] != 0.0
        return out

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            k = self.columns.index(name)
        except ValueError:
            raise KeyError(f"no signal {name!r}; the signals are {', '.join(self.columns)}") from None
        column = self.data[:, k]
        return column != 0.0 if name == "saturated" else column

    def __len__(self) -> int:
        return self.data.shape[0]

    @property
    def completed(self) -> bool:
        return self.error is None and not self.summary["diverged"]

    @property
    def summary_text(self) -> Optional[str]:
        """The summary.txt of a run given ``out=``, as the runner printed it."""
        if self.out_dir is None:
            return None
        return (pathlib.Path(self.out_dir) / "summary.txt").read_text()

    def to_pandas(self):
        """The signals as a pandas DataFrame indexed by ``time`` (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as e:
            raise ImportError("Run.to_pandas needs pandas: pip install pandas (or flexjoint[pandas])") from e
        frame = pd.DataFrame(self.data, columns=list(self.columns))
        frame["saturated"] = frame["saturated"] != 0.0
        return frame.set_index("time")

    def figures(self, out_dir: Union[str, os.PathLike]) -> list:
        """Draws the main job's figures (the paper's figures 2 to 7 and V) into ``out_dir``;
        returns their paths."""
        return [str(p) for p in _native.figures(self.data.tobytes(), os.fspath(out_dir))]

    def animate(self, path: Union[str, os.PathLike], *, fps: float = 25.0, speed: float = 1.0) -> "Animation":
        """Writes the run's animation to ``path`` (a GIF, as ``flexjoint run`` writes arm.gif); see
        :func:`animate`."""
        return animate(self, path, fps=fps, speed=speed)

    def to_csv(self, path: Union[str, os.PathLike]) -> None:
        """Writes the signals as the runner's results.csv (exact shortest round-trip text)."""
        _native.write_csv(self.data.tobytes(), os.fspath(path))

    def __repr__(self) -> str:
        state = "completed" if self.completed else f"stopped: {self.error or 'diverged'}"
        return f"<flexjoint.Run {self.name!r}: {len(self)} steps of {self.step} s, {state}>"


class Animation:
    """An animation :func:`animate` wrote: its ``path``, ``frames``, ``bytes``, the ``seconds`` it
    took, its ``fps`` and ``speed``. In a Jupyter notebook (or anything that renders
    ``_repr_html_``) it shows inline, the GIF embedded; it needs no IPython."""

    def __init__(self, raw: Mapping[str, Any]):
        self.path: str = os.fspath(raw["path"])
        self.frames: int = raw["frames"]
        self.bytes: int = raw["bytes"]
        self.seconds: float = raw["seconds"]
        self.fps: float = raw["fps"]
        self.speed: float = raw["speed"]

    def data(self) -> bytes:
        """The GIF file's bytes."""
        return pathlib.Path(self.path).read_bytes()

    def _repr_html_(self) -> str:
        encoded = base64.b64encode(self.data()).decode("ascii")
        alt = html.escape(f"flexjoint animation, {self.frames} frames: {self.path}", quote=True)
        return f'<img src="data:image/gif;base64,{encoded}" alt="{alt}"/>'

    def __repr__(self) -> str:
        return f"<flexjoint.Animation {self.path!r}: {self.frames} frames at {self.fps:g} fps, {self.bytes} bytes>"


def animate(
    result: Run, path: Union[str, os.PathLike], *, fps: float = 25.0, speed: float = 1.0
) -> Animation:
    """Writes the animation of a run to ``path`` (a GIF) and returns it; in a notebook the returned
    :class:`Animation` shows inline.

    It is the runner's arm.gif (``flexjoint run`` writes one beside its results), drawn from the
    run's recorded signals: the links at θ, the motors at θ_M as ghost links coloured by the
    spring deflection, the planned path and P_d, the tip's trace, the push as an arrow on a newton
    scale, the wall where the scenario has one, and the time. ``speed`` is simulated seconds per
    second (1 real time, 0.25 four times slower); ``fps`` frames per second (at most 50).
    """
    if not isinstance(result, Run):
        raise TypeError(f"animate needs a flexjoint.Run (from flexjoint.run), not a {type(result).__name__}")
    raw = _native.animate(result.data.tobytes(), result.scene, os.fspath(path), float(fps), float(speed))
    return Animation(raw)


def _scenario_arg(scenario: Optional[Source]):
    if scenario is None or isinstance(scenario, Mapping):
        return scenario
    return os.fspath(scenario)


def _run_point_signals(point, fmu_dir) -> tuple:
    raw = _native.run_point(point.scenario, _fmus_for(point.backend, fmu_dir), True)
    return _row(point, raw), Run(raw["run"])


def run(
    scenario: Optional[Source] = None,
    *,
    out: Optional[Union[str, os.PathLike]] = None,
    fmu_dir: Optional[Union[str, os.PathLike]] = None,
    check: bool = True,
) -> Run:
    """Runs a scenario through the Rust runner and returns its signals and summary.

    ``scenario``: a TOML file's path, a dict with the same fields (unknown ones are refused, as in
    a file), a sweep's :class:`Point`, or None for the paper's experiment (the main job). Every
    field is optional and defaults to the paper's experiment (docs/scenarios.md).

    ``out``: also write results.csv, the figures and summary.txt into this folder, and print the
    summary, as ``cargo run --release -- run`` does.

    ``check``: raise :class:`RunError` (with the partial run as ``err.run``) if the run stops
    early, as the command line fails; with ``check=False`` the partial run is returned with its
    ``error``. A scenario the runner refuses raises :class:`ScenarioError`; a missing file
    ``FileNotFoundError``.
    """
    if isinstance(scenario, Point):
        if out is not None:
            raise ValueError("run(point, out=...): a sweep point runs without files; use result.figures(out)")
        result = _run_point_signals(scenario, fmu_dir)[1]
        if check and result.error is not None:
            err = RunError(f"the run stopped early: {result.error}")
            err.run = result
            raise err
        return result
    arg = _scenario_arg(scenario)
    backend = _native.check_scenario(arg)["backend"]
    out_dir = None if out is None else os.fspath(out)
    raw = _native.run(arg, _fmus_for(backend, fmu_dir), out_dir)
    result = Run(raw, out_dir)
    if check and result.error is not None:
        err = RunError(f"the run stopped early: {result.error}")
        err.run = result
        raise err
    return result


def main_job(out: Union[str, os.PathLike] = "out/paper", fmu_dir=None) -> Run:
    """The main job: the paper's experiment through the FMUs, writing results.csv, the figures and
    summary.txt into ``out`` (as ``cargo run --release`` writes out/paper/)."""
    return run(None, out=out, fmu_dir=fmu_dir)


# --- sweeps -------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Point:
    """One run of a sweep, as the runner expanded it: everything a worker needs, picklable.

    ``scenario`` is the run's scenario as TOML text; the runner resolves it to the same run in
    any process, so a point runs the same on a Dask worker as in the local sweep.
    """

    sweep: str
    index: int
    fields: tuple
    values: tuple
    coupling: str
    scenario: str
    backend: str


def _sweep_arg(sweep: Source):
    return sweep if isinstance(sweep, Mapping) else os.fspath(sweep)


def _plan(sweep: Source) -> tuple:
    raw = _native.sweep_plan(_sweep_arg(sweep))
    fields = tuple(raw["fields"])
    points = [
        Point(raw["name"], k, fields, tuple(values), coupling, text, backend)
        for k, (values, coupling, text, backend) in enumerate(raw["points"])
    ]
    return raw["name"], fields, points


def sweep_points(sweep: Source) -> list:
    """The points of a sweep (a TOML file or a dict with the same fields), in run order, as the
    runner expands them (grid order, or the seeded random samples)."""
    return _plan(sweep)[2]


#: The result columns of a sweep row, after ``run``, ``coupling`` and the swept fields; the
#: columns of the runner's summary.csv, plus ``error``.
RESULT_COLUMNS = (*_native.RESULT_COLUMNS, "error")


def _row(point: Point, results: Mapping[str, Any]) -> dict:
    row = {"run": point.index, "coupling": point.coupling}
    row.update(zip(point.fields, point.values))
    row.update((k, results[k]) for k in RESULT_COLUMNS)
    return row


def _failed_row(point: Point, why: str) -> dict:
    nan = math.nan
    results = dict.fromkeys(RESULT_COLUMNS, nan)
    results.update(completed=False, stable=False, warnings="", error=why)
    return _row(point, results)


def run_point(point: Point, fmu_dir: Optional[Union[str, os.PathLike]] = None, signals: bool = False):
    """Runs one sweep point and returns its summary row: the task of a Dask sweep.

    A run that fails is a row like any other, with ``completed`` False and the runner's message in
    ``error``; so is a failure around it (no FMUs on this worker, a panic), so that one bad run
    never ends a sweep. With ``signals=True`` it returns ``(row, run)``, the :class:`Run` of the
    same simulation (None if it could not start), e.g.
    ``client.map(flexjoint.run_point, points, signals=True)``.
    """
    try:
        if signals:
            return _run_point_signals(point, fmu_dir)
        folder = _fmus_for(point.backend, fmu_dir)
        return _row(point, _native.run_point(point.scenario, folder))
    except (KeyboardInterrupt, SystemExit):
        raise
    except BaseException as e:  # noqa: BLE001  (a Rust panic arrives as pyo3's PanicException)
        row = _failed_row(point, f"{type(e).__name__}: {e}")
        return (row, None) if signals else row


class SweepResult:
    """The summary of a sweep: one row per run, in the sweep's point order.

    ``rows`` is a list of dicts (columns ``run``, ``coupling``, the swept fields, then
    :data:`RESULT_COLUMNS`); ``to_pandas()`` gives a DataFrame indexed by ``run``, ``table()`` a
    dict of NumPy columns. ``out_dir`` holds summary.csv and map.png when ``out`` was given.
    """

    def __init__(self, name: str, fields: tuple, rows: list, out_dir: Optional[str]):
        self.name = name
        self.fields = fields
        self.rows = rows
        self.out_dir = out_dir
        self.columns = ("run", "coupling", *fields, *RESULT_COLUMNS)

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self) -> Iterator[dict]:
        return iter(self.rows)

    def __getitem__(self, k: int) -> dict:
        return self.rows[k]

    def table(self) -> dict:
        """The rows as columns: NumPy arrays (``coupling`` and ``error`` as object arrays)."""
        out = {}
        for c in self.columns:
            values = [r[c] for r in self.rows]
            out[c] = np.array(values, dtype=object if c in ("coupling", "error") else None)
        return out

    def to_pandas(self):
        """The rows as a pandas DataFrame indexed by ``run`` (needs pandas)."""
        try:
            import pandas as pd
        except ImportError as e:
            raise ImportError("SweepResult.to_pandas needs pandas: pip install pandas") from e
        return pd.DataFrame(self.rows, columns=list(self.columns)).set_index("run")

    @property
    def stable(self) -> int:
        return sum(bool(r["stable"]) for r in self.rows)

    @property
    def failed(self) -> list:
        """The rows of runs that stopped with an error."""
        return [r for r in self.rows if r["error"] is not None]

    def __repr__(self) -> str:
        return f"<flexjoint.SweepResult {self.name!r}: {len(self)} runs, {self.stable} stable>"


def sweep(
    sweep: Source,
    client=None,
    *,
    out: Optional[Union[str, os.PathLike]] = None,
    fmu_dir: Optional[Union[str, os.PathLike]] = None,
    progress: bool = True,
    batch: Optional[int] = None,
) -> SweepResult:
    """Runs a sweep (a TOML file or a dict with the same fields) and returns its summary table.

    Without ``client``: the runner's local sweep, on this machine's cores (as
    ``cargo run --release -- sweep``). With a ``dask.distributed.Client``: each run is a task on
    the cluster (:func:`run_point`); the rows are the local sweep's, run for run, in the same
    order. A run that fails is reported in its row (``completed`` False, ``error`` set) and the
    sweep goes on; a worker that dies has its tasks run again by Dask. ``progress`` shows
    Dask's progress bar (a widget in a notebook).

    ``out``: also write summary.csv and map.png there, as the command line does.
    ``fmu_dir``: FMUs other than the package's (on a cluster: a path valid on every worker).
    ``batch``: runs per Dask task. By default, enough that each worker gets about
    :data:`TASKS_PER_WORKER` tasks: a task is then many runs, far above Dask's own cost per task
    (several milliseconds, against a few for a short run), and the load stays balanced. The rows
    are the same whatever the batch. Each worker thread loads the FMUs once, at its first task,
    and renews them for every later run.

    What the FMUs warn of goes into each row's ``warnings`` (kind and count) and, after the
    sweep, one line per kind with the runs it concerns on stderr, not one line per run.
    """
    if batch is not None and batch < 1:
        raise ValueError(f"batch must be at least 1, not {batch!r}")
    name, fields, points = _plan(sweep)
    arg = _sweep_arg(sweep)
    out_dir = None if out is None else os.fspath(out)
    if client is None:
        # Every point has the base scenario's backend: the swept fields are numbers.
        folder = _fmus_for(points[0].backend if points else "reference", fmu_dir)
        results = _native.sweep_local(arg, folder, out_dir)
        rows = [_row(p, r) for p, r in zip(points, results)]
    else:
        if batch is None:
            workers = max(1, len(client.scheduler_info().get("workers", {})))
            batch = max(1, math.ceil(len(points) / (TASKS_PER_WORKER * workers)))
        rows = _dask_rows(client, name, points, fmu_dir, progress, batch)
        if out_dir is not None:
            _native.write_sweep_outputs(arg, rows, out_dir)
        for line in _native.warning_lines([(r["run"], r["warnings"] or "") for r in rows], len(rows)):
            print(f"  warning: {line}", file=sys.stderr)
    return SweepResult(name, fields, rows, out_dir)


#: Tasks per Dask worker of a sweep whose ``batch`` is not given: enough to balance the load
#: when runs differ in cost, few enough that Dask's cost per task is small against a task's.
TASKS_PER_WORKER = 8


def run_points(points: Sequence[Point], fmu_dir: Optional[Union[str, os.PathLike]] = None) -> list:
    """Runs several sweep points one after the other: the task of a batched Dask sweep."""
    return [run_point(p, fmu_dir) for p in points]


def _dask_rows(client, name: str, points: Sequence[Point], fmu_dir, progress: bool, batch: int) -> list:
    from distributed import wait

    if not points:
        return []
    # Keys unique to this call: a sweep run twice computes twice, and a row is found by its index.
    token = uuid.uuid4().hex[:8]
    folder = None if fmu_dir is None else os.fspath(fmu_dir)
    chunks = [list(points[k : k + batch]) for k in range(0, len(points), batch)]
    keys = [f"flexjoint-{name}-{token}-{c[0].index}" for c in chunks]
    futures = client.map(run_points, chunks, fmu_dir=folder, key=keys, pure=False)
    if progress:
        from distributed import progress as dask_progress

        # In a console this draws Dask's text bar until the tasks end; in a notebook it returns
        # Dask's widget at once, which only shows when displayed (we are not a cell's last line).
        bar = dask_progress(futures)
        if bar is not None:
            from IPython.display import display

            display(bar)
    wait(futures)
    done = [f for f in futures if f.status == "finished"]
    results = dict(zip((f.key for f in done), client.gather(done)))
    rows = []
    for chunk, future in zip(chunks, futures):
        if future.key in results:
            rows.extend(results[future.key])
        else:
            # The task itself never raises (run_point reports failures in its row): this is Dask
            # giving up on it, e.g. KilledWorker after the task took down several workers.
            try:
                why = repr(future.exception())
            except BaseException as e:  # noqa: BLE001  (cancelled futures raise here)
                why = repr(e)
            rows.extend(_failed_row(p, f"the Dask task failed: {why}") for p in chunk)
    return rows
