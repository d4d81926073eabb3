//! Sweeps: many runs of one scenario over a grid or random samples of its fields, spread over the
//! cores, with a progress bar, a summary CSV (one row per run) and a map figure.
//!
//! ```toml
//! base = "../paper.toml"        # the scenario every run starts from (relative to this file)
//! couplings = ["direct", "delayed"]
//! [set]                         # fields set in every run (scenario paths)
//! duration = 2.0
//! push = []
//! [grid]                        # the grid: every combination of these values
//! "gains.K_theta[2]" = [1.0, 2.0, 3.0, 4.0, 5.0]
//! "controller.I_M[2]" = [0.002, 0.003, 0.004]
//! # or, instead of [grid]:
//! # [random]
//! # samples = 50
//! # seed = 7
//! # ranges = { "gains.K_theta[2]" = [1.0, 6.0], "controller.I_M[2]" = [0.0015, 0.006] }
//! ```
//!
//! A field is named by its path in the scenario file; `[i]` picks the i-th (from 1) element of a
//! pair: `gains.K_theta[2]` is the second element of `K_theta` in `[gains]`.

use super::logs::{self, Warning};
use super::scenario::{read_file, RunSpec, Scenario, ScenarioError};
use super::{RunOutput, Worker};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Deserialize;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct SweepFile {
    name: Option<String>,
    base: Option<PathBuf>,
    #[serde(default = "both_couplings")]
    couplings: Vec<String>,
    #[serde(default)]
    set: toml::Table,
    /// Field → values; a table so that the file's order is the map's axis order.
    grid: Option<toml::Table>,
    random: Option<RandomSpec>,
}

fn both_couplings() -> Vec<String> {
    vec!["direct".into(), "delayed".into()]
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RandomSpec {
    samples: usize,
    #[serde(default)]
    seed: u64,
    ranges: toml::Table,
}

/// One run of a sweep: the values of the swept fields and the resolved scenario.
#[derive(Debug, Clone)]
pub struct Point {
    pub values: Vec<f64>,
    pub coupling: String,
    pub spec: RunSpec,
    /// The point's scenario as TOML text, name included: `Scenario::parse` of it gives `spec`
    /// again, so a point can be sent to another process (a Dask worker) and run there as here.
    pub scenario: String,
}

/// A parsed sweep: its swept fields and every run.
#[derive(Debug, Clone)]
pub struct Sweep {
    pub name: String,
    pub fields: Vec<String>,
    pub points: Vec<Point>,
}

/// Sets `path` (`a.b[2]`) in a TOML table to `value`, creating tables on the way. A pair element
/// missing from the base takes the default of the pair's other element, so the pair must exist:
/// pairs are completed from the base scenario's resolved defaults by the caller.
fn set_path(root: &mut toml::Table, path: &str, value: toml::Value) -> Result<(), String> {
    let (path, index) = match path.strip_suffix(']').and_then(|p| p.rsplit_once('[')) {
        Some((p, i)) => (
            p,
            Some(
                i.parse::<usize>()
                    .ok()
                    .filter(|i| (1..=2).contains(i))
                    .ok_or_else(|| format!("`{path}`: the index must be 1 or 2"))?,
            ),
        ),
        None => (path, None),
    };
    let mut keys: Vec<&str> = path.split('.').collect();
    let last = keys
        .pop()
        .ok_or_else(|| format!("empty field name `{path}`"))?;
    let mut table = root;
    for k in keys {
        table = table
            .entry(k)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()
            .ok_or_else(|| format!("`{path}`: `{k}` is not a table"))?;
    }
    match index {
        // A number for a pair sets both elements.
        None if table
            .get(last)
            .and_then(|v| v.as_array())
            .is_some_and(|a| a.len() == 2)
            && !value.is_array() =>
        {
            table.insert(
                last.to_string(),
                toml::Value::Array(vec![value.clone(), value]),
            );
        }
        None => {
            table.insert(last.to_string(), value);
        }
        Some(i) => {
            let entry = table.get_mut(last).ok_or_else(|| {
                format!("`{path}[{i}]`: give the whole pair `{last}` in the base scenario or [set]")
            })?;
            let arr = entry
                .as_array_mut()
                .filter(|a| a.len() == 2)
                .ok_or_else(|| format!("`{path}`: `{last}` is not a pair"))?;
            arr[i - 1] = value;
        }
    }
    Ok(())
}

/// The default pairs every sweepable `[i]` field may start from, so that `gains.K_theta[2]`
/// works without writing the pair out in the base scenario.
fn complete_pairs(root: &mut toml::Table, fields: &[String]) {
    let d = RunSpec::default();
    let c = &d.controller;
    let a = &c.arm;
    let pairs: [(&str, [f64; 2]); 16] = [
        ("gains.D_d", c.gains.d_d),
        ("gains.K_d", c.gains.k_d),
        ("gains.K_tau", c.gains.k_tau),
        ("gains.K_theta", c.gains.k_theta),
        ("gains.u_max", c.u_max),
        ("controller.l", a.l),
        ("controller.m", a.m),
        ("controller.lc", a.lc),
        ("controller.I", a.inertia),
        ("controller.K", a.k),
        ("controller.I_M", a.i_m),
        ("plant.b_m", d.plant.b_m),
        ("plant.theta_0", d.plant.theta_0),
        ("sensor.enc_link", d.sensor.link_counts),
        ("sensor.enc_motor", d.sensor.motor_counts),
        ("sensor.F_bias", d.sensor.force_bias),
    ];
    for f in fields.iter().flat_map(|f| f.split(',').map(str::trim)) {
        let base = f.rsplit_once('[').map_or(f, |(b, _)| b);
        let Some(&(_, default)) = pairs.iter().find(|(p, _)| *p == base) else {
            continue;
        };
        let (tables, last) = base.rsplit_once('.').unwrap_or(("", base));
        let Some(t) = table_at(root, tables) else {
            continue;
        };
        t.entry(last)
            .or_insert_with(|| toml::Value::Array(default.iter().map(|v| (*v).into()).collect()));
    }
}

/// Sets every field of `over` in `base`, merging tables so that `[set.gains]` with one field
/// keeps the base scenario's other gains.
fn merge(base: &mut toml::Table, over: &toml::Table) {
    for (k, v) in over {
        match (base.get_mut(k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            _ => {
                base.insert(k.clone(), v.clone());
            }
        }
    }
}

/// The values of one grid key for each of its fields: a key naming several fields
/// (`"sensor.enc_link, sensor.enc_motor"`) takes a number for all or a list with one per field.
fn grid_values(key: &str, v: &toml::Value) -> Result<Vec<Vec<f64>>, String> {
    let n = key.split(',').count();
    let bad = || format!("`{key}` must be a list of numbers, or of lists of {n} numbers");
    let number = |x: &toml::Value| x.as_float().or_else(|| x.as_integer().map(|i| i as f64));
    v.as_array()
        .ok_or_else(bad)?
        .iter()
        .map(|x| match (number(x), x.as_array()) {
            (Some(x), _) => Ok(vec![x; n]),
            (None, Some(a)) if a.len() == n => {
                a.iter().map(|y| number(y).ok_or_else(bad)).collect()
            }
            _ => Err(bad()),
        })
        .collect()
}

/// A TOML array of numbers (integers allowed) as f64.
fn numbers(field: &str, v: &toml::Value) -> Result<Vec<f64>, String> {
    let bad = || format!("`{field}` must be a list of numbers");
    v.as_array()
        .ok_or_else(bad)?
        .iter()
        .map(|x| {
            x.as_float()
                .or_else(|| x.as_integer().map(|i| i as f64))
                .ok_or_else(bad)
        })
        .collect()
}

/// The table at a dotted path, created where missing; None where a key holds a non-table.
fn table_at<'a>(root: &'a mut toml::Table, path: &str) -> Option<&'a mut toml::Table> {
    let mut t = root;
    for k in path.split('.').filter(|k| !k.is_empty()) {
        t = t
            .entry(k)
            .or_insert_with(|| toml::Value::Table(toml::Table::new()))
            .as_table_mut()?;
    }
    Some(t)
}

/// A small deterministic generator (SplitMix64) so a seed reproduces a random sweep anywhere.
struct SplitMix(u64);
impl SplitMix {
    fn next_f64(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 53) as f64
    }
}

impl Sweep {
    pub fn from_file(path: &Path) -> Result<Sweep, ScenarioError> {
        let text = read_file(path)?;
        let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
        let dir = path.parent().unwrap_or(Path::new("."));
        Self::parse(&text, &path.display().to_string(), dir, stem)
    }

    /// Parses a sweep file's text; `origin` names it in errors, `base` is read relative to `dir`,
    /// and `default_name` names the sweep when the text does not.
    pub fn parse(
        text: &str,
        origin: &str,
        dir: &Path,
        default_name: Option<String>,
    ) -> Result<Sweep, ScenarioError> {
        let shown = origin.to_string();
        let syntax = |message: String| ScenarioError::Syntax {
            path: shown.clone(),
            message,
        };
        let file: SweepFile = toml::from_str(text).map_err(|e| syntax(e.to_string()))?;
        let mut base = match &file.base {
            Some(b) => {
                let p = dir.join(b);
                read_file(&p)?
                    .parse::<toml::Table>()
                    .map_err(|e| syntax(format!("base {}: {e}", p.display())))?
            }
            None => toml::Table::new(),
        };
        merge(&mut base, &file.set);
        let (fields, rows): (Vec<String>, Vec<Vec<Vec<f64>>>) = match (&file.grid, &file.random) {
            (Some(grid), None) => {
                let fields: Vec<String> = grid.keys().cloned().collect();
                let mut rows: Vec<Vec<Vec<f64>>> = vec![vec![]];
                for (field, values) in grid {
                    let values = grid_values(field, values).map_err(syntax)?;
                    if values.is_empty() {
                        return Err(syntax(format!("[grid] `{field}` has no values")));
                    }
                    rows = rows
                        .into_iter()
                        .flat_map(|r| {
                            values.iter().map(move |v| {
                                let mut r = r.clone();
                                r.push(v.clone());
                                r
                            })
                        })
                        .collect();
                }
                (fields, rows)
            }
            (None, Some(random)) => {
                let fields: Vec<String> = random.ranges.keys().cloned().collect();
                let ranges = random
                    .ranges
                    .iter()
                    .map(|(f, v)| match numbers(f, v)?[..] {
                        [lo, hi] if lo <= hi => Ok((lo, hi)),
                        _ => Err(format!("[random] `{f}` must be a range [low, high]")),
                    })
                    .collect::<Result<Vec<_>, _>>()
                    .map_err(syntax)?;
                let mut rng = SplitMix(random.seed);
                let rows = (0..random.samples)
                    .map(|_| {
                        ranges
                            .iter()
                            .map(|(lo, hi)| vec![lo + (hi - lo) * rng.next_f64()])
                            .collect()
                    })
                    .collect();
                (fields, rows)
            }
            _ => return Err(syntax("give exactly one of [grid] and [random]".into())),
        };
        complete_pairs(&mut base, &fields);
        let name = file
            .name
            .clone()
            .or(default_name)
            .unwrap_or_else(|| "sweep".into());
        // A base without a name takes the sweep's, written into each point's text so that the
        // text alone resolves to the same run.
        base.entry("name")
            .or_insert_with(|| toml::Value::String(name.clone()));
        let mut points = Vec::new();
        for row in &rows {
            for coupling in &file.couplings {
                let mut t = base.clone();
                t.insert("coupling".into(), coupling.clone().into());
                for (key, v) in fields.iter().zip(row) {
                    for (f, x) in key.split(',').map(str::trim).zip(v) {
                        set_path(&mut t, f, (*x).into()).map_err(syntax)?;
                    }
                }
                let text = toml::to_string(&t).map_err(|e| syntax(e.to_string()))?;
                let spec = Scenario::parse(&text, &shown, None)?;
                points.push(Point {
                    // A key of several fields is shown by its first.
                    values: row.iter().map(|v| v[0]).collect(),
                    coupling: coupling.clone(),
                    spec,
                    scenario: text,
                });
            }
        }
        Ok(Sweep {
            name,
            fields,
            points,
        })
    }
}

/// One summary row of a sweep.
#[derive(Debug, Clone)]
pub struct Row {
    pub point: Point,
    /// None where the run had no sample free of force long enough to measure it.
    pub free_error: Option<f64>,
    pub compliance: Option<f64>,
    pub peak_u: [f64; 2],
    pub saturated_time: f64,
    /// Each joint's time at its torque limit (s).
    pub saturated_joint: [f64; 2],
    /// Compliance of every push (|ΔP| / |K_d⁻¹F| at its plateau's end).
    pub compliances: Vec<f64>,
    pub ripple: [f64; 2],
    pub completed: bool,
    pub stable: bool,
    /// Why the run ended early, as the runner says it (not in `summary.csv`).
    pub error: Option<String>,
    /// What the FMUs warned of during the run, by kind ([`logs`]).
    pub warnings: Vec<Warning>,
}

impl Row {
    /// The row of a finished (or failed) run of `point`.
    pub fn of(point: Point, out: &RunOutput) -> Row {
        let s = &out.summary;
        let completed = out.error.is_none() && !s.diverged;
        // Stable: the run completed, no torque limit was held for more than 1 % of the time
        // while no force acted (a push that asks more than a drive gives is no instability),
        // and the tip tracked within 5 mm while free (where it was ever free).
        let stable = completed
            && s.saturated_free <= 0.01 * point.spec.duration
            && s.free_error.is_none_or(|e| e < 5e-3);
        Row {
            free_error: s.free_error,
            compliance: s.compliance.first().map(|c| c.ratio),
            peak_u: s.peak_u,
            saturated_time: s.saturated_time,
            saturated_joint: s.saturated_joint,
            compliances: s.compliance.iter().map(|c| c.ratio).collect(),
            ripple: s.ripple,
            completed,
            stable,
            error: out.error.clone(),
            warnings: Vec::new(),
            point,
        }
    }
}

/// Runs one point of a sweep on a worker's FMUs, the FMUs' warnings taken into the row: what
/// each worker thread, or a Dask task, does. With `keep`, the run's results.csv is written into
/// that folder.
pub fn run_point_with(point: &Point, worker: &mut Worker, keep: Option<&Path>) -> Row {
    let (out, warnings) = logs::capture(|| worker.simulate(&point.spec));
    let mut row = Row::of(point.clone(), &out);
    row.warnings = warnings;
    if let Some(dir) = keep {
        let written = std::fs::create_dir_all(dir)
            .and_then(|_| super::results::write_csv(&dir.join("results.csv"), &out.records));
        if let Err(e) = written {
            log::error!("cannot write {}: {e}", dir.display());
        }
    }
    row
}

/// [`run_point_with`] on FMUs loaded for this point alone.
pub fn run_point(point: &Point, fmu_dir: &Path) -> Row {
    run_point_with(point, &mut Worker::new(fmu_dir), None)
}

/// What a sweep writes besides its summary.
#[derive(Debug, Clone, Default)]
pub struct Keep {
    /// Each run's results.csv, in `runs/<run>/` of this folder (`sweep --save-runs`).
    pub runs: Option<PathBuf>,
}

/// Runs every point on all cores and writes `summary.csv`, `map.png` and `metrics.png` into
/// `out_dir`.
pub fn run(
    sweep: &Sweep,
    fmu_dir: &Path,
    out_dir: &Path,
    keep: &Keep,
) -> Result<Vec<Row>, Box<dyn std::error::Error>> {
    std::fs::create_dir_all(out_dir)?;
    let start = std::time::Instant::now();
    let rows = run_all_keeping(sweep, fmu_dir, keep);
    let ran = start.elapsed().as_secs_f64();
    let summary = write_outputs(sweep, &rows, out_dir)?;
    let stable = rows.iter().filter(|r| r.stable).count();
    println!(
        "{}: {} runs, {} stable, in {ran:.2} s ({:.0} runs/s; the summary and figures {:.2} s more); {}",
        sweep.name,
        rows.len(),
        stable,
        rows.len() as f64 / ran.max(1e-9),
        start.elapsed().as_secs_f64() - ran,
        summary.display()
    );
    Ok(rows)
}

/// Runs every point on all cores with a progress bar; the rows in the sweep's point order.
pub fn run_all(sweep: &Sweep, fmu_dir: &Path) -> Vec<Row> {
    run_all_keeping(sweep, fmu_dir, &Keep::default())
}

/// [`run_all`], writing what `keep` asks. Each worker thread loads the FMUs once and renews
/// them for each of its runs; under the progress bar, one line per kind of warning the FMUs
/// gave, with the runs it concerns.
pub fn run_all_keeping(sweep: &Sweep, fmu_dir: &Path, keep: &Keep) -> Vec<Row> {
    let n = sweep.points.len();
    let bar = ProgressBar::new(n as u64);
    bar.set_style(
        ProgressStyle::with_template("{msg} [{bar:40}] {pos}/{len} runs, {elapsed} (eta {eta})")
            .expect("the template is valid")
            .progress_chars("=> "),
    );
    bar.set_message(format!("sweep {}", sweep.name));
    let next = AtomicUsize::new(0);
    let rows: Mutex<Vec<Option<Row>>> = Mutex::new(vec![None; n]);
    let workers = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(n.max(1));
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| {
                let mut worker = Worker::new(fmu_dir);
                loop {
                    let k = next.fetch_add(1, Ordering::Relaxed);
                    let Some(point) = sweep.points.get(k) else {
                        break;
                    };
                    let dir = keep
                        .runs
                        .as_ref()
                        .map(|d| d.join("runs").join(k.to_string()));
                    let row = run_point_with(point, &mut worker, dir.as_deref());
                    rows.lock()
                        .expect("no worker panics while holding the lock")[k] = Some(row);
                    bar.inc(1);
                }
            });
        }
    });
    bar.finish();
    let rows: Vec<Row> = rows
        .into_inner()
        .expect("no worker panics while holding the lock")
        .into_iter()
        .map(|r| r.expect("every point ran"))
        .collect();
    for line in warning_lines(&rows) {
        eprintln!("  warning: {line}");
    }
    rows
}

/// One line per kind of warning in `rows`, with the runs it concerns ([`logs::lines`]).
pub fn warning_lines(rows: &[Row]) -> Vec<String> {
    logs::lines(
        rows.iter()
            .enumerate()
            .map(|(k, r)| (k, r.warnings.as_slice())),
        rows.len(),
    )
}

/// Writes `summary.csv`, `map.png` (a sweep over two fields) and `metrics.png` (one or two
/// fields) into `out_dir`, which must exist; returns the CSV's path. The rows may come from [`run_all`] or from elsewhere (Dask).
pub fn write_outputs(
    sweep: &Sweep,
    rows: &[Row],
    out_dir: &Path,
) -> Result<PathBuf, Box<dyn std::error::Error>> {
    let csv = out_dir.join("summary.csv");
    write_csv(&csv, &sweep.fields, rows)?;
    if sweep.fields.len() == 2 {
        map(&out_dir.join("map.png"), sweep, rows)?;
    }
    if (1..=2).contains(&sweep.fields.len()) {
        metrics(&out_dir.join("metrics.png"), sweep, rows)?;
    }
    Ok(csv)
}

/// The result columns of a `summary.csv` row, after `run`, `coupling` and the swept fields.
pub const RESULT_COLUMNS: [&str; 13] = [
    "free_error_m",
    "compliance_ratio",
    "peak_u1",
    "peak_u2",
    "saturated_s",
    "saturated1_s",
    "saturated2_s",
    "ripple1",
    "ripple2",
    "compliance2_ratio",
    "completed",
    "stable",
    "warnings",
];

fn write_csv(
    path: &Path,
    fields: &[String],
    rows: &[Row],
) -> Result<(), Box<dyn std::error::Error>> {
    let mut w = csv::Writer::from_path(path)?;
    let mut header: Vec<String> = vec!["run".into(), "coupling".into()];
    header.extend(fields.iter().cloned());
    header.extend(RESULT_COLUMNS.map(String::from));
    w.write_record(&header)?;
    for (k, r) in rows.iter().enumerate() {
        let mut rec = vec![k.to_string(), r.point.coupling.clone()];
        rec.extend(r.point.values.iter().map(|v| v.to_string()));
        rec.push(r.free_error.map_or(String::new(), |e| format!("{e:.6e}")));
        rec.push(r.compliance.map_or(String::new(), |c| format!("{c:.4}")));
        rec.push(format!("{:.4}", r.peak_u[0]));
        rec.push(format!("{:.4}", r.peak_u[1]));
        rec.push(format!("{:.3}", r.saturated_time));
        rec.push(format!("{:.3}", r.saturated_joint[0]));
        rec.push(format!("{:.3}", r.saturated_joint[1]));
        rec.push(format!("{:.5}", r.ripple[0]));
        rec.push(format!("{:.5}", r.ripple[1]));
        rec.push(
            r.compliances
                .get(1)
                .map_or(String::new(), |c| format!("{c:.4}")),
        );
        rec.push(r.completed.to_string());
        rec.push(r.stable.to_string());
        rec.push(logs::to_field(&r.warnings));
        w.write_record(&rec)?;
    }
    w.flush()?;
    Ok(())
}

/// A map over the two swept fields, one panel per coupling: green where stable (darker the
/// closer the compliance to K_d⁻¹F), red where not.
fn map(path: &Path, sweep: &Sweep, rows: &[Row]) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    // Panels in the order the sweep file lists the couplings.
    let mut couplings: Vec<String> = Vec::new();
    for r in rows {
        if !couplings.contains(&r.point.coupling) {
            couplings.push(r.point.coupling.clone());
        }
    }
    let root = BitMapBackend::new(path, (520 * couplings.len() as u32, 520)).into_drawing_area();
    root.fill(&WHITE)?;
    let panels = root.split_evenly((1, couplings.len()));
    let range = |i: usize| {
        let (lo, hi) = rows
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), r| {
                (lo.min(r.point.values[i]), hi.max(r.point.values[i]))
            });
        let pad = 0.06 * (hi - lo).max(1e-12);
        (lo - pad)..(hi + pad)
    };
    for (panel, coupling) in panels.iter().zip(&couplings) {
        let mut c = ChartBuilder::on(panel)
            .caption(
                format!("{}: {coupling} coupling", sweep.name),
                ("sans-serif", 20),
            )
            .margin(10)
            .x_label_area_size(45)
            .y_label_area_size(70)
            .build_cartesian_2d(range(0), range(1))?;
        c.configure_mesh()
            .x_desc(sweep.fields[0].as_str())
            .y_desc(sweep.fields[1].as_str())
            .draw()?;
        c.draw_series(
            rows.iter()
                .filter(|r| &r.point.coupling == coupling)
                .map(|r| {
                    let color = if r.stable {
                        let off = r.compliance.map_or(0.0, |c| (1.0 - c).abs().min(0.3) / 0.3);
                        RGBColor(40, (200.0 - 90.0 * (1.0 - off)) as u8, 60)
                    } else {
                        RGBColor(210, 40, 40)
                    };
                    Circle::new((r.point.values[0], r.point.values[1]), 9, color.filled())
                }),
        )?;
    }
    root.present()?;
    Ok(())
}

/// The most lines of [`metrics`]: a second field of more values is drawn as points.
const MAX_LINES: usize = 8;

/// Four panels over the first field, one line per value of the second (and per coupling):
/// tracking error while free, compliance of every push, torque ripple, and the time joint 2
/// spends at its drive's limit (beyond it, where u_max is the paper's). A first field spanning
/// more than a decade of positive values is drawn over its log2.
fn metrics(path: &Path, sweep: &Sweep, rows: &[Row]) -> Result<(), Box<dyn std::error::Error>> {
    use plotters::prelude::*;
    type Metric = (&'static str, fn(&Row) -> Vec<f64>);
    let panels: [Metric; 4] = [
        ("tracking error while free (mm)", |r| {
            r.free_error.map(|e| 1e3 * e).into_iter().collect()
        }),
        ("compliance |dP| / |K_d^-1 F| (%)", |r| {
            r.compliances.iter().map(|c| 100.0 * c).collect()
        }),
        ("torque ripple, RMS (N.m)", |r| r.ripple.to_vec()),
        ("joint 2 at its drive's limit (s)", |r| {
            vec![r.saturated_joint[1]]
        }),
    ];
    let span = |v: &mut dyn Iterator<Item = f64>| {
        v.filter(|x| x.is_finite())
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
                (a.min(x), b.max(x))
            })
    };
    let (lo, hi) = span(&mut rows.iter().map(|r| r.point.values[0]));
    let log = lo > 0.0 && hi / lo > 10.0;
    let x_of = |r: &Row| {
        let v = r.point.values[0];
        if log {
            v.log2()
        } else {
            v
        }
    };
    let (x0, x1) = span(&mut rows.iter().map(x_of));
    let x_pad = 0.06 * (x1 - x0).max(1e-9);
    let x_desc = if log {
        format!("log2 {}", sweep.fields[0])
    } else {
        sweep.fields[0].clone()
    };
    let several_couplings = rows
        .iter()
        .any(|r| r.point.coupling != rows[0].point.coupling);
    // The lines: one per (second field's value, coupling), in the order of the rows. A second
    // field of many values (random samples) would be a line and a legend entry per run: then
    // each coupling's runs are points over the first field instead, with no line.
    let mut seconds: Vec<f64> = Vec::new();
    for r in rows {
        if let Some(&v) = r.point.values.get(1) {
            if !seconds.contains(&v) && seconds.len() <= MAX_LINES {
                seconds.push(v);
            }
        }
    }
    let scatter = seconds.len() > MAX_LINES;
    let second_of = |r: &Row| {
        if scatter {
            None
        } else {
            r.point.values.get(1).copied()
        }
    };
    let mut lines: Vec<(Option<f64>, String)> = Vec::new();
    for r in rows {
        let key = (second_of(r), r.point.coupling.clone());
        if !lines.contains(&key) {
            lines.push(key);
        }
    }
    let root = BitMapBackend::new(path, (1200, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    for (k, (area, (title, f))) in root.split_evenly((2, 2)).iter().zip(&panels).enumerate() {
        let (y0, y1) = span(&mut rows.iter().flat_map(f));
        let (y0, y1) = if y0.is_finite() { (y0, y1) } else { (0.0, 1.0) };
        let y_pad = 0.08 * (y1 - y0).max(1e-9);
        let mut c = ChartBuilder::on(area)
            .caption(format!("{}: {title}", sweep.name), ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0 - x_pad..x1 + x_pad, y0 - y_pad..y1 + y_pad)?;
        c.configure_mesh().x_desc(x_desc.as_str()).draw()?;
        for (n, (second, coupling)) in lines.iter().enumerate() {
            let pts: Vec<&Row> = rows
                .iter()
                .filter(|r| second_of(r) == *second && &r.point.coupling == coupling)
                .collect();
            let width = pts.first().map_or(0, |r| f(r).len());
            for j in 0..width {
                let color = Palette99::pick(n * width + j).to_rgba();
                let line: Vec<(f64, f64)> = pts
                    .iter()
                    .filter_map(|r| f(r).get(j).map(|&y| (x_of(r), y)))
                    .collect();
                let which = match (k, width) {
                    (1, 2) => [" push 1", " push 2"][j],
                    (2, 2) => [" u1", " u2"][j],
                    _ => "",
                };
                let label = format!(
                    "{}{}{which}",
                    second.map_or(String::new(), |v| format!("{} = {v}", sweep.fields[1])),
                    if several_couplings {
                        format!(" ({coupling})")
                    } else {
                        String::new()
                    },
                );
                let points =
                    c.draw_series(line.iter().map(|&p| Circle::new(p, 3, color.filled())))?;
                if scatter {
                    let label = format!("{label} ({} runs)", pts.len());
                    points
                        .label(label.trim_start())
                        .legend(move |(x, y)| Circle::new((x + 10, y), 3, color.filled()));
                } else {
                    c.draw_series(LineSeries::new(line.clone(), color.stroke_width(2)))?
                        .label(label)
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                        });
                }
            }
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    root.present()?;
    Ok(())
}
