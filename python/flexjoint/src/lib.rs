//! `flexjoint._native`: the Rust runner as a Python extension module.
//!
//! Everything here calls the runner itself (`flexjoint::runner`), so a run from Python is the
//! runner's own run: the same scenario parsing (unknown fields refused with the same message),
//! the same co-simulation master, summary, CSV and figures. The Python package
//! (`flexjoint/__init__.py`) wraps these functions into its API; they take and return only plain
//! Python values (str, float, bool, list, dict, bytes), so that what crosses to a Dask worker
//! pickles.
//!
//! Long calls (a run, a sweep) release the GIL; errors are raised as Python exceptions carrying
//! the runner's message.

use flexjoint::plant::Wall;
use flexjoint::runner::animate::{self as animation, Scene};
use flexjoint::runner::results::{self, Record, Summary};
use flexjoint::runner::scenario::{
    Backend, RunSpec, Scenario, ScenarioError as RunnerScenarioError,
};
use flexjoint::runner::sweep::{self, Row, Sweep};
use flexjoint::runner::{self as rs, RunOutput};
use pyo3::create_exception;
use pyo3::exceptions::{PyFileNotFoundError, PyOSError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use pyo3::types::{PyBool, PyBytes, PyDict, PyFloat, PyInt, PyList, PyMapping, PyString, PyTuple};
use std::path::{Path, PathBuf};

create_exception!(
    flexjoint._native,
    ScenarioError,
    PyValueError,
    "A scenario or sweep the runner refuses: unknown field, bad value, bad syntax."
);
create_exception!(
    flexjoint._native,
    RunError,
    PyRuntimeError,
    "A run that could not be done or stopped early (an FMU call failed, the law refused)."
);

/// The runner's scenario errors as Python exceptions: a file that cannot be read is an
/// `OSError` (`FileNotFoundError` when missing), anything else a `ScenarioError`.
fn scenario_err(e: RunnerScenarioError) -> PyErr {
    match &e {
        RunnerScenarioError::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(e.to_string())
        }
        RunnerScenarioError::Io { .. } => PyOSError::new_err(e.to_string()),
        _ => ScenarioError::new_err(e.to_string()),
    }
}

/// A Python value as TOML, for scenario and sweep dicts. `None` in a dict leaves the field out
/// (its default), as a missing key in a file does; `where_` names the place in errors.
fn to_toml(v: &Bound<'_, PyAny>, where_: &str) -> PyResult<Option<toml::Value>> {
    if v.is_none() {
        return Ok(None);
    }
    // bool before int: Python's bool is an int.
    if let Ok(b) = v.cast::<PyBool>() {
        return Ok(Some(toml::Value::Boolean(b.is_true())));
    }
    if v.is_instance_of::<PyInt>() {
        return Ok(Some(toml::Value::Integer(v.extract::<i64>()?)));
    }
    if let Ok(f) = v.cast::<PyFloat>() {
        return Ok(Some(toml::Value::Float(f.value())));
    }
    if let Ok(s) = v.cast::<PyString>() {
        return Ok(Some(toml::Value::String(s.to_str()?.to_owned())));
    }
    if let Ok(m) = v.cast::<PyMapping>() {
        let mut table = toml::Table::new();
        for item in m.items()?.iter() {
            let (k, val): (Bound<'_, PyAny>, Bound<'_, PyAny>) = item.extract()?;
            let key: String = k.extract().map_err(|_| {
                PyTypeError::new_err(format!("{where_}: the keys of a scenario dict are strings"))
            })?;
            let inner = if where_.is_empty() {
                key.clone()
            } else {
                format!("{where_}.{key}")
            };
            if let Some(val) = to_toml(&val, &inner)? {
                table.insert(key, val);
            }
        }
        return Ok(Some(toml::Value::Table(table)));
    }
    if v.cast::<PyList>().is_ok() || v.cast::<PyTuple>().is_ok() {
        let mut out = Vec::new();
        for (i, x) in v.try_iter()?.enumerate() {
            let x = x?;
            out.push(
                to_toml(&x, &format!("{where_}[{}]", i + 1))?.ok_or_else(|| {
                    PyTypeError::new_err(format!("{where_}: a list may not hold None"))
                })?,
            );
        }
        return Ok(Some(toml::Value::Array(out)));
    }
    // NumPy arrays and scalars, and anything else list- or number-like.
    if v.hasattr("tolist")? {
        return to_toml(&v.call_method0("tolist")?, where_);
    }
    if let Ok(i) = v.extract::<i64>() {
        return Ok(Some(toml::Value::Integer(i)));
    }
    if let Ok(f) = v.extract::<f64>() {
        return Ok(Some(toml::Value::Float(f)));
    }
    Err(PyTypeError::new_err(format!(
        "{}: a {} has no TOML form; use numbers, strings, booleans, lists and dicts",
        if where_.is_empty() {
            "scenario"
        } else {
            where_
        },
        v.get_type().name()?
    )))
}

/// A dict as the text of a TOML file.
fn dict_to_toml_text(d: &Bound<'_, PyAny>) -> PyResult<String> {
    match to_toml(d, "")? {
        Some(toml::Value::Table(t)) => toml::to_string(&t)
            .map_err(|e| ScenarioError::new_err(format!("cannot write the dict as TOML: {e}"))),
        _ => Err(PyTypeError::new_err(
            "a scenario or sweep dict must be a dict",
        )),
    }
}

/// Where a scenario or sweep comes from: a file (str or path-like) or a dict.
enum Source {
    File(PathBuf),
    Text(String),
}

fn source(obj: &Bound<'_, PyAny>) -> PyResult<Source> {
    if obj.cast::<PyMapping>().is_ok() {
        return Ok(Source::Text(dict_to_toml_text(obj)?));
    }
    match obj.extract::<PathBuf>() {
        Ok(p) => Ok(Source::File(p)),
        Err(_) => Err(PyTypeError::new_err(format!(
            "expected a TOML file's path or a dict, not a {}",
            obj.get_type().name()?
        ))),
    }
}

/// How a dict is named in the runner's messages.
const DICT_ORIGIN: &str = "<dict>";

fn load_scenario(obj: Option<&Bound<'_, PyAny>>) -> PyResult<RunSpec> {
    match obj.map(source).transpose()? {
        None => Ok(RunSpec::default()),
        Some(Source::File(p)) => Scenario::from_file(&p).map_err(scenario_err),
        Some(Source::Text(t)) => Scenario::parse(&t, DICT_ORIGIN, None).map_err(scenario_err),
    }
}

fn load_sweep(obj: &Bound<'_, PyAny>) -> PyResult<Sweep> {
    match source(obj)? {
        Source::File(p) => Sweep::from_file(&p).map_err(scenario_err),
        // A dict's `base` is relative to the working directory, as a path given to Python is.
        Source::Text(t) => {
            Sweep::parse(&t, DICT_ORIGIN, Path::new("."), None).map_err(scenario_err)
        }
    }
}

fn pair<'py>(py: Python<'py>, v: [f64; 2]) -> PyResult<Bound<'py, PyList>> {
    PyList::new(py, v)
}

fn summary_dict<'py>(py: Python<'py>, s: &Summary) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    // None where no sample was free of force long enough to measure it.
    d.set_item("free_error", s.free_error)?;
    let pushes = PyList::empty(py);
    for c in &s.compliance {
        let p = PyDict::new(py);
        p.set_item("push", c.push)?;
        p.set_item("t", c.t)?;
        p.set_item("force", pair(py, c.force)?)?;
        p.set_item("dP", pair(py, c.dp)?)?;
        p.set_item("expected", pair(py, c.expected)?)?;
        p.set_item("ratio", c.ratio)?;
        pushes.append(p)?;
    }
    d.set_item("compliance", pushes)?;
    d.set_item("peak_u", pair(py, s.peak_u)?)?;
    d.set_item("saturated_time", s.saturated_time)?;
    d.set_item("saturated_joint", pair(py, s.saturated_joint)?)?;
    d.set_item("drive_limit", pair(py, s.drive_limit)?)?;
    d.set_item("ripple", pair(py, s.ripple)?)?;
    d.set_item("peak_deflection", pair(py, s.peak_deflection)?)?;
    d.set_item("steps", s.steps)?;
    d.set_item("diverged", s.diverged)?;
    Ok(d)
}

/// The records as one row-major block of `Record::COLUMNS` f64s (native byte order), which
/// NumPy reads without a copy per value.
fn records_bytes(records: &[Record]) -> Vec<u8> {
    let mut out = Vec::with_capacity(records.len() * Record::COLUMNS.len() * 8);
    for r in records {
        for v in r.row() {
            out.extend_from_slice(&v.to_ne_bytes());
        }
    }
    out
}

/// The inverse of [`records_bytes`]: records from a row-major block (dP is derived, not read).
fn records_from_bytes(data: &[u8]) -> PyResult<Vec<Record>> {
    let width = Record::COLUMNS.len() * 8;
    if !data.len().is_multiple_of(width) {
        return Err(PyValueError::new_err(format!(
            "signals must be rows of {} float64 columns ({})",
            Record::COLUMNS.len(),
            Record::COLUMNS.join(", ")
        )));
    }
    Ok(data
        .chunks_exact(width)
        .map(|row| {
            let mut v = [0.0; 27];
            for (x, b) in v.iter_mut().zip(row.chunks_exact(8)) {
                *x = f64::from_ne_bytes(b.try_into().expect("8 bytes"));
            }
            Record::from_row(&v)
        })
        .collect())
}

fn run_dict<'py>(py: Python<'py>, spec: &RunSpec, out: &RunOutput) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", &spec.name)?;
    d.set_item("columns", PyList::new(py, Record::COLUMNS)?)?;
    d.set_item("data", PyBytes::new(py, &records_bytes(&out.records)))?;
    d.set_item("summary", summary_dict(py, &out.summary)?)?;
    d.set_item("error", out.error.as_deref())?;
    d.set_item("wall_time", out.wall_time)?;
    d.set_item("setup_time", out.setup_time)?;
    d.set_item("step", spec.step)?;
    d.set_item("duration", spec.duration)?;
    d.set_item("scene", scene_dict(py, &Scene::of(spec))?)?;
    Ok(d)
}

/// What the animation needs of a run's scenario besides its signals (`animate::Scene`), kept
/// with the run's signals so that `animate` draws any run Python holds.
fn scene_dict<'py>(py: Python<'py>, scene: &Scene) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("name", &scene.name)?;
    d.set_item("l", pair(py, scene.l)?)?;
    match &scene.wall {
        None => d.set_item("wall", py.None())?,
        Some(w) => {
            let wall = PyDict::new(py);
            wall.set_item("p", pair(py, w.point)?)?;
            wall.set_item("n", pair(py, w.normal)?)?;
            wall.set_item("k", w.k)?;
            wall.set_item("c", w.c)?;
            d.set_item("wall", wall)?;
        }
    }
    d.set_item("force_bias", pair(py, scene.force_bias)?)?;
    d.set_item("force_threshold", scene.force_threshold)?;
    Ok(d)
}

fn scene_item<'py, T>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<T>
where
    T: for<'a> FromPyObject<'a, 'py, Error = PyErr>,
{
    d.get_item(key)?
        .ok_or_else(|| PyValueError::new_err(format!("a run's scene has no `{key}`")))?
        .extract()
}

/// The inverse of [`scene_dict`].
fn scene_from(d: &Bound<'_, PyDict>) -> PyResult<Scene> {
    let wall: Option<Bound<'_, PyAny>> = d.get_item("wall")?.filter(|w| !w.is_none());
    let wall = wall
        .map(|w| w.cast_into::<PyDict>().map_err(PyErr::from))
        .transpose()?;
    Ok(Scene {
        name: scene_item(d, "name")?,
        l: scene_item(d, "l")?,
        wall: wall
            .map(|w| -> PyResult<Wall> {
                Ok(Wall {
                    point: scene_item(&w, "p")?,
                    normal: scene_item(&w, "n")?,
                    k: scene_item(&w, "k")?,
                    c: scene_item(&w, "c")?,
                })
            })
            .transpose()?,
        force_bias: scene_item(d, "force_bias")?,
        force_threshold: scene_item(d, "force_threshold")?,
    })
}

/// Writes the animation of the signals in `data` (rows of `Record::COLUMNS`) to `path`, a GIF
/// (`flexjoint run`'s arm.gif); `scene` is the run's (as `run` returns it). Returns the file,
/// its frames, bytes and the seconds it took.
#[pyfunction]
#[pyo3(signature = (data, scene, path, fps=25.0, speed=1.0))]
fn animate<'py>(
    py: Python<'py>,
    data: &[u8],
    scene: &Bound<'py, PyDict>,
    path: PathBuf,
    fps: f64,
    speed: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let records = records_from_bytes(data)?;
    let scene = scene_from(scene)?;
    let opts = animation::Options { fps, speed };
    opts.validate().map_err(PyValueError::new_err)?;
    if records.is_empty() {
        return Err(RunError::new_err("no samples to animate"));
    }
    let written = py
        .detach(|| {
            animation::write(&path, &scene, &records, &opts)
                .map_err(|e| format!("cannot write {}: {e}", path.display()))
        })
        .map_err(RunError::new_err)?;
    let d = PyDict::new(py);
    d.set_item("path", &written.path)?;
    d.set_item("frames", written.frames)?;
    d.set_item("bytes", written.bytes)?;
    d.set_item("seconds", written.seconds)?;
    d.set_item("fps", 100.0 / f64::from(opts.delay_cs()))?;
    d.set_item("speed", speed)?;
    Ok(d)
}

/// Runs a scenario (a TOML path, a dict, or None for the paper's experiment) with the FMUs in
/// `fmu_dir`; with `out_dir`, writes `results.csv`, the figures and `summary.txt` there and prints
/// the summary, as `cargo run --release -- run` does. Returns the signals and the summary; a run
/// that stops early returns what it has, with `error` set.
#[pyfunction]
#[pyo3(signature = (scenario, fmu_dir, out_dir=None))]
fn run<'py>(
    py: Python<'py>,
    scenario: Option<&Bound<'py, PyAny>>,
    fmu_dir: PathBuf,
    out_dir: Option<PathBuf>,
) -> PyResult<Bound<'py, PyDict>> {
    let spec = load_scenario(scenario)?;
    let out = py.detach(|| match &out_dir {
        None => Ok(rs::simulate(&spec, &fmu_dir)),
        // The error is made a String here: the runner's boxed errors are not Send.
        Some(dir) => rs::run_and_report(&spec, &fmu_dir, dir).map_err(|e| e.to_string()),
    });
    let out = out.map_err(RunError::new_err)?;
    run_dict(py, &spec, &out)
}

/// Checks a scenario without running it; returns its name, backend and its text as the
/// runner resolves it (the Python package uses it to refuse a bad scenario before a sweep).
#[pyfunction]
#[pyo3(signature = (scenario=None))]
fn check_scenario<'py>(
    py: Python<'py>,
    scenario: Option<&Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    let spec = load_scenario(scenario)?;
    let d = PyDict::new(py);
    d.set_item("name", &spec.name)?;
    d.set_item("backend", backend_name(spec.backend))?;
    d.set_item("step", spec.step)?;
    d.set_item("duration", spec.duration)?;
    Ok(d)
}

/// The TOML text of a dict, as the runner will read it.
#[pyfunction]
fn dict_to_toml(d: &Bound<'_, PyAny>) -> PyResult<String> {
    dict_to_toml_text(d)
}

fn backend_name(b: Backend) -> &'static str {
    match b {
        Backend::Fmu => "fmu",
        Backend::Reference => "reference",
    }
}

/// Writes the figures of the main job (the paper's figures 2 to 7 and V) of the signals in
/// `data` (rows of `Record::COLUMNS`, as `run` returns them) into `out_dir`; returns the paths.
#[pyfunction]
fn figures(py: Python<'_>, data: &[u8], out_dir: PathBuf) -> PyResult<Vec<PathBuf>> {
    let records = records_from_bytes(data)?;
    if records.is_empty() {
        return Err(RunError::new_err("no samples to draw"));
    }
    py.detach(|| {
        std::fs::create_dir_all(&out_dir)
            .map_err(|e| format!("cannot create {}: {e}", out_dir.display()))?;
        rs::figures::write_all(&out_dir, &records).map_err(|e| {
            format!("cannot draw the figures: {e} (are fonts installed? fonts-dejavu-core)")
        })
    })
    .map_err(RunError::new_err)
}

/// Writes the signals as the runner's `results.csv`.
#[pyfunction]
fn write_csv(py: Python<'_>, data: &[u8], path: PathBuf) -> PyResult<()> {
    let records = records_from_bytes(data)?;
    py.detach(|| results::write_csv(&path, &records))
        .map_err(|e| PyOSError::new_err(format!("cannot write {}: {e}", path.display())))
}

/// A sweep expanded by the runner: its name, swept fields, and every point in run order, each
/// as (values, coupling, scenario TOML text, backend). The random samples are drawn here, from
/// the file's seed, so every process that runs a point runs the same one.
#[pyfunction]
fn sweep_plan<'py>(py: Python<'py>, sweep: &Bound<'py, PyAny>) -> PyResult<Bound<'py, PyDict>> {
    let s = load_sweep(sweep)?;
    let d = PyDict::new(py);
    d.set_item("name", &s.name)?;
    d.set_item("fields", PyList::new(py, &s.fields)?)?;
    let points = PyList::empty(py);
    for p in &s.points {
        points.append((
            p.values.clone(),
            &p.coupling,
            &p.scenario,
            backend_name(p.spec.backend),
        ))?;
    }
    d.set_item("points", points)?;
    Ok(d)
}

/// A summary row's results (the run's values and coupling are the point's, added by Python).
fn result_dict<'py>(py: Python<'py>, r: &Row) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    d.set_item("free_error_m", r.free_error.unwrap_or(f64::NAN))?;
    d.set_item("compliance_ratio", r.compliance.unwrap_or(f64::NAN))?;
    d.set_item("peak_u1", r.peak_u[0])?;
    d.set_item("peak_u2", r.peak_u[1])?;
    d.set_item("saturated_s", r.saturated_time)?;
    d.set_item("saturated1_s", r.saturated_joint[0])?;
    d.set_item("saturated2_s", r.saturated_joint[1])?;
    d.set_item("ripple1", r.ripple[0])?;
    d.set_item("ripple2", r.ripple[1])?;
    d.set_item(
        "compliance2_ratio",
        r.compliances.get(1).copied().unwrap_or(f64::NAN),
    )?;
    d.set_item("completed", r.completed)?;
    d.set_item("stable", r.stable)?;
    d.set_item("error", r.error.as_deref())?;
    d.set_item("warnings", rs::logs::to_field(&r.warnings))?;
    Ok(d)
}

/// Runs a sweep on this machine's cores (the runner's threads, with its progress bar); with
/// `out_dir`, writes `summary.csv` and `map.png` there. Returns the rows' results in point order.
#[pyfunction]
#[pyo3(signature = (sweep, fmu_dir, out_dir=None))]
fn sweep_local<'py>(
    py: Python<'py>,
    sweep: &Bound<'py, PyAny>,
    fmu_dir: PathBuf,
    out_dir: Option<PathBuf>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let s = load_sweep(sweep)?;
    let rows = py
        .detach(|| -> Result<Vec<Row>, String> {
            if let Some(dir) = &out_dir {
                std::fs::create_dir_all(dir)
                    .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
            }
            let rows = sweep::run_all(&s, &fmu_dir);
            if let Some(dir) = &out_dir {
                sweep::write_outputs(&s, &rows, dir).map_err(|e| e.to_string())?;
            }
            Ok(rows)
        })
        .map_err(RunError::new_err)?;
    rows.iter().map(|r| result_dict(py, r)).collect()
}

thread_local! {
    /// Each thread's FMUs, one worker per folder: a Dask worker's thread loads them at its first
    /// task and every later run renews them (src/runner/mod.rs, `Worker`).
    static WORKERS: std::cell::RefCell<Vec<rs::Worker>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// The wall time this thread spent loading the FMUs of `fmu_dir` (s), or None where it has not.
#[pyfunction]
fn load_time(fmu_dir: PathBuf) -> Option<f64> {
    WORKERS.with(|w| {
        w.borrow()
            .iter()
            .find(|w| w.fmu_dir() == fmu_dir)
            .and_then(|w| w.load_time())
    })
}

/// One line per kind of warning of a sweep's rows, with the runs it concerns: `rows` gives each
/// row's run index and its `warnings` field, `total` the sweep's runs.
#[pyfunction]
fn warning_lines(rows: Vec<(usize, String)>, total: usize) -> Vec<String> {
    let parsed: Vec<(usize, Vec<rs::logs::Warning>)> = rows
        .iter()
        .map(|(k, w)| (*k, rs::logs::from_field(w)))
        .collect();
    rs::logs::lines(parsed.iter().map(|(k, w)| (*k, w.as_slice())), total)
}

/// Runs one point of a sweep, given by its scenario text (from `sweep_plan`): what a Dask task
/// does. Returns the row's results; with `signals`, also the run (as `run` returns it) under
/// the key `run`, from the same simulation.
#[pyfunction]
#[pyo3(signature = (scenario, fmu_dir, signals=false))]
fn run_point<'py>(
    py: Python<'py>,
    scenario: &str,
    fmu_dir: PathBuf,
    signals: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let spec = Scenario::parse(scenario, "sweep point", None).map_err(scenario_err)?;
    let point = sweep::Point {
        values: Vec::new(),
        coupling: String::new(),
        spec,
        scenario: scenario.to_owned(),
    };
    let (out, warnings) = py.detach(|| {
        WORKERS.with(|w| {
            let mut workers = w.borrow_mut();
            let worker = match workers.iter().position(|w| w.fmu_dir() == fmu_dir) {
                Some(k) => &mut workers[k],
                None => {
                    workers.push(rs::Worker::new(&fmu_dir));
                    workers.last_mut().expect("just pushed")
                }
            };
            rs::logs::capture(|| worker.simulate(&point.spec))
        })
    });
    let mut row = Row::of(point.clone(), &out);
    row.warnings = warnings;
    let d = result_dict(py, &row)?;
    if signals {
        d.set_item("run", run_dict(py, &point.spec, &out)?)?;
    }
    Ok(d)
}

fn get<'py, T>(d: &Bound<'py, PyDict>, key: &str) -> PyResult<T>
where
    T: for<'a> FromPyObject<'a, 'py, Error = PyErr>,
{
    d.get_item(key)?
        .ok_or_else(|| PyValueError::new_err(format!("a sweep row has no `{key}`")))?
        .extract()
}

/// Writes `summary.csv` (and `map.png`) for rows computed elsewhere (on Dask), exactly as the
/// local sweep writes them; `results` are in the sweep's point order.
#[pyfunction]
fn write_sweep_outputs(
    py: Python<'_>,
    sweep: &Bound<'_, PyAny>,
    results: Vec<Bound<'_, PyDict>>,
    out_dir: PathBuf,
) -> PyResult<PathBuf> {
    let s = load_sweep(sweep)?;
    if results.len() != s.points.len() {
        return Err(PyValueError::new_err(format!(
            "{} rows for a sweep of {} runs",
            results.len(),
            s.points.len()
        )));
    }
    let rows = s
        .points
        .iter()
        .zip(&results)
        .map(|(p, d)| {
            let c: f64 = get(d, "compliance_ratio")?;
            let c2: f64 = get(d, "compliance2_ratio")?;
            let free: f64 = get(d, "free_error_m")?;
            Ok(Row {
                point: p.clone(),
                free_error: (!free.is_nan()).then_some(free),
                compliance: (!c.is_nan()).then_some(c),
                peak_u: [get(d, "peak_u1")?, get(d, "peak_u2")?],
                saturated_time: get(d, "saturated_s")?,
                saturated_joint: [get(d, "saturated1_s")?, get(d, "saturated2_s")?],
                // Every push's compliance, as far as a row carries them: the first two.
                compliances: [c, c2].into_iter().take_while(|x| !x.is_nan()).collect(),
                ripple: [get(d, "ripple1")?, get(d, "ripple2")?],
                completed: get(d, "completed")?,
                stable: get(d, "stable")?,
                error: get(d, "error")?,
                warnings: rs::logs::from_field(&get::<String>(d, "warnings")?),
            })
        })
        .collect::<PyResult<Vec<Row>>>()?;
    py.detach(|| -> Result<PathBuf, String> {
        std::fs::create_dir_all(&out_dir)
            .map_err(|e| format!("cannot create {}: {e}", out_dir.display()))?;
        sweep::write_outputs(&s, &rows, &out_dir).map_err(|e| e.to_string())
    })
    .map_err(RunError::new_err)
}

/// The importer hands the FMUs' log lines to `log` with the instance's name as the target
/// ("controller", "plant"); here they become Python log records of `flexjoint.fmu.<instance>`,
/// beside the crate's own lines under `flexjoint.<module>`. Without it a run's error that says
/// "see the FMU's log above" would have nothing above it.
struct FmuLog(pyo3_log::Logger);

impl log::Log for FmuLog {
    fn enabled(&self, m: &log::Metadata) -> bool {
        m.level() <= log::max_level()
    }

    fn log(&self, r: &log::Record) {
        if r.module_path() != Some("logger") {
            return self.0.log(r);
        }
        let target = format!("flexjoint::fmu::{}", r.target());
        self.0.log(
            &log::Record::builder()
                .args(*r.args())
                .level(r.level())
                .target(&target)
                .module_path(r.module_path())
                .build(),
        );
    }

    fn flush(&self) {}
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    // Warnings and errors by default; a run asks its FMUs for every call's line only when info
    // lines are kept (src/runner/cosim.rs), and Python's logging then filters by its own levels.
    // `RUST_LOG=info` keeps them, as for the command line (a level only; anything else keeps
    // the default).
    let level = std::env::var("RUST_LOG")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(log::LevelFilter::Warn);
    let logger = pyo3_log::Logger::new(py, pyo3_log::Caching::LoggersAndLevels)?.filter(level);
    // A second import of the module in one process keeps the first logger.
    if log::set_boxed_logger(Box::new(rs::logs::Capturing(FmuLog(logger)))).is_ok() {
        log::set_max_level(level);
    }
    m.add("ScenarioError", py.get_type::<ScenarioError>())?;
    m.add("RunError", py.get_type::<RunError>())?;
    m.add("COLUMNS", PyList::new(py, Record::COLUMNS)?)?;
    m.add("RESULT_COLUMNS", PyList::new(py, sweep::RESULT_COLUMNS)?)?;
    m.add("SSP_FILE", rs::ssp::FILE_NAME)?;
    m.add_function(wrap_pyfunction!(run, m)?)?;
    m.add_function(wrap_pyfunction!(check_scenario, m)?)?;
    m.add_function(wrap_pyfunction!(dict_to_toml, m)?)?;
    m.add_function(wrap_pyfunction!(figures, m)?)?;
    m.add_function(wrap_pyfunction!(animate, m)?)?;
    m.add_function(wrap_pyfunction!(write_csv, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_plan, m)?)?;
    m.add_function(wrap_pyfunction!(sweep_local, m)?)?;
    m.add_function(wrap_pyfunction!(run_point, m)?)?;
    m.add_function(wrap_pyfunction!(write_sweep_outputs, m)?)?;
    m.add_function(wrap_pyfunction!(load_time, m)?)?;
    m.add_function(wrap_pyfunction!(warning_lines, m)?)?;
    Ok(())
}
