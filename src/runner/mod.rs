//! The runner: co-simulates the controller and the plant (through their FMUs, or the exact
//! reference loop), writes the results CSV and the paper's figures, prints a summary, animates the
//! arm; scenario files and sweeps.

pub mod animate;
pub mod cosim;
pub mod figures;
pub mod hil;
pub mod logs;
pub mod results;
pub mod scenario;
pub mod ssp;
pub mod sweep;

use crate::closed_loop::{self, LoopConfig};
use results::{Record, Summary};
use scenario::{Backend, RunSpec};
use std::path::Path;
use std::time::Instant;

/// A finished (or failed) run.
#[derive(Debug)]
pub struct RunOutput {
    pub records: Vec<Record>,
    pub summary: Summary,
    /// Wall time of the co-simulation's steps (s).
    pub wall_time: f64,
    /// Wall time of loading and initializing the FMUs before the first step (s).
    pub setup_time: f64,
    /// Why the run ended early, if it did.
    pub error: Option<String>,
    /// A run against a robot ([`hil::run`]): the driver and the link's counters.
    pub hil: Option<hil::HilReport>,
}

impl RunOutput {
    /// Simulated seconds per wall-clock second.
    pub fn real_time_factor(&self, spec: &RunSpec) -> f64 {
        self.records.len() as f64 * spec.step / self.wall_time
    }
}

/// Runs the scenario with its backend; `fmu_dir` holds the FMUs for [`Backend::Fmu`], loaded
/// for this run alone (a sweep's workers keep theirs: [`Worker`]).
pub fn simulate(spec: &RunSpec, fmu_dir: &Path) -> RunOutput {
    Worker::new(fmu_dir).simulate(spec)
}

/// What runs one after the other keep: the FMUs of one folder, unpacked and loaded at the first
/// run that needs them and renewed for each next run ([`cosim::Pair`]), never loaded again.
pub struct Worker {
    fmu_dir: std::path::PathBuf,
    pair: Option<cosim::Pair>,
    /// The FMU files' modification times when they were loaded: FMUs packaged anew since (a
    /// rebuild in the same Python session) are loaded anew.
    stamp: Option<[std::time::SystemTime; 2]>,
    loads: usize,
}

impl Worker {
    pub fn new(fmu_dir: &Path) -> Self {
        Worker {
            fmu_dir: fmu_dir.to_path_buf(),
            pair: None,
            stamp: None,
            loads: 0,
        }
    }

    /// The folder whose FMUs this worker runs.
    pub fn fmu_dir(&self) -> &Path {
        &self.fmu_dir
    }

    /// How many times this worker has unpacked and loaded the FMUs: 1 after any number of runs
    /// that found them.
    pub fn loads(&self) -> usize {
        self.loads
    }

    /// Wall time of loading the FMUs (s), once they are loaded.
    pub fn load_time(&self) -> Option<f64> {
        self.pair.as_ref().map(|p| p.load_time)
    }

    fn stamp_now(&self) -> Option<[std::time::SystemTime; 2]> {
        let time = |name: &str| {
            std::fs::metadata(self.fmu_dir.join(name))
                .and_then(|m| m.modified())
                .ok()
        };
        Some([
            time("ImpedanceController.fmu")?,
            time("FlexibleJointArm.fmu")?,
        ])
    }

    /// Runs the scenario with its backend. A run that fails leaves the FMUs to the next run,
    /// renewed; FMUs that cannot be loaded are tried again at the next run.
    pub fn simulate(&mut self, spec: &RunSpec) -> RunOutput {
        let start = Instant::now();
        let (records, error, setup_time) = match spec.backend {
            Backend::Reference => {
                let cfg = LoopConfig {
                    controller: spec.controller.clone(),
                    plant: spec.plant,
                    push: spec.push.clone(),
                    coupling: spec.coupling,
                    h: spec.step,
                    duration: spec.duration,
                    force_rate: false,
                    sensor: spec.sensor,
                    estimator: spec.estimator,
                    gain_time_constant: spec.gain_time_constant,
                    gain_schedule: spec.gain_schedule.clone(),
                };
                let (samples, err) = closed_loop::run_partial(&cfg);
                (
                    samples.iter().map(Record::from_sample).collect(),
                    err.map(|e| e.to_string()),
                    0.0,
                )
            }
            Backend::Fmu => {
                let stamp = self.stamp_now();
                if stamp.is_none() || stamp != self.stamp {
                    self.pair = None;
                }
                let loaded = match self.pair.take() {
                    Some(p) => Ok((p, 0.0)),
                    None => {
                        self.loads += 1;
                        cosim::Pair::load(&self.fmu_dir).map(|p| {
                            let t = p.load_time;
                            (p, t)
                        })
                    }
                };
                match loaded {
                    Ok((mut pair, load)) => {
                        let (records, err, setup) = pair.run(spec);
                        self.pair = Some(pair);
                        self.stamp = stamp;
                        (records, err.map(|e| e.to_string()), load + setup)
                    }
                    Err(e) => (Vec::new(), Some(e.to_string()), 0.0),
                }
            }
        };
        let wall_time = start.elapsed().as_secs_f64() - setup_time;
        let summary = Summary::of(spec, &records);
        RunOutput {
            records,
            summary,
            wall_time,
            setup_time,
            error,
            hil: None,
        }
    }
}

/// Runs a scenario and writes `results.csv`, the figures and `summary.txt` into `out_dir`.
pub fn run_and_report(
    spec: &RunSpec,
    fmu_dir: &Path,
    out_dir: &Path,
) -> Result<RunOutput, Box<dyn std::error::Error>> {
    run_and_report_with(spec, out_dir, || simulate(spec, fmu_dir))
}

/// [`run_and_report`] with the run that `run` makes (a session against a robot: [`hil::run`]).
pub fn run_and_report_with(
    spec: &RunSpec,
    out_dir: &Path,
    run: impl FnOnce() -> RunOutput,
) -> Result<RunOutput, Box<dyn std::error::Error>> {
    run_report_and_animate(spec, out_dir, run, None).map(|(out, _)| out)
}

/// [`run_and_report_with`], and with `animation` the run's animation ([`animate_run`]) too,
/// drawn while the CSV and the figures are written: the three take the run's records alone,
/// so they go side by side on the cores rather than one after the other (issue 28). The
/// animation's line comes after the summary.
pub fn run_report_and_animate(
    spec: &RunSpec,
    out_dir: &Path,
    run: impl FnOnce() -> RunOutput,
    animation: Option<&animate::Options>,
) -> Result<(RunOutput, Option<animate::Written>), Box<dyn std::error::Error>> {
    std::fs::create_dir_all(out_dir)
        .map_err(|e| format!("cannot create {}: {e}", out_dir.display()))?;
    let out = run();
    if out.records.is_empty() {
        return Err(out
            .error
            .unwrap_or_else(|| "the run produced no samples".into())
            .into());
    }
    type Drawn<T> = Result<T, String>;
    let csv = out_dir.join("results.csv");
    let (written, csv_done, pictures) = std::thread::scope(|s| {
        let gif = animation.map(|opts| {
            let (out, path) = (&out, out_dir.join(animate::FILE_NAME));
            s.spawn(move || -> Drawn<animate::Written> {
                animate::write(&path, &animate::Scene::of(spec), &out.records, opts)
                    .map_err(|e| format!("cannot draw {}: {e}", path.display()))
            })
        });
        let table = s.spawn(|| -> Drawn<()> {
            results::write_csv(&csv, &out.records)
                .map_err(|e| format!("cannot write {}: {e}", csv.display()))
        });
        let pictures = figures::write_all(out_dir, &out.records).map_err(|e| {
            format!("cannot draw the figures: {e} (are fonts installed? fonts-dejavu-core)")
        });
        let joined = |what: &str| format!("writing {what} panicked");
        (
            gif.map(|h| h.join().unwrap_or_else(|_| Err(joined("the animation")))),
            table.join().unwrap_or_else(|_| Err(joined("the CSV"))),
            pictures,
        )
    });
    csv_done?;
    let pictures = pictures?;
    let mut text = Vec::new();
    let backend = match (&out.hil, spec.backend) {
        (Some(h), _) => h.backend(),
        (None, Backend::Fmu) => "controller and plant FMUs".into(),
        (None, Backend::Reference) => "exact reference loop".into(),
    };
    let coupling = match spec.coupling {
        closed_loop::Coupling::DirectFeedthrough => "direct feedthrough",
        closed_loop::Coupling::OneStepDelay => "one-step delay",
    };
    use std::io::Write;
    writeln!(
        text,
        "{}: {} over {} s at {} ms, {}",
        spec.name,
        backend,
        spec.duration,
        1e3 * spec.step,
        coupling
    )?;
    // The sampled motor loop's margin as the controller FMU computes it (docs/control-law.md
    // (38)–(40)), for the scenario's gains and for each scheduled set.
    let motor_cutoff = spec
        .estimator
        .velocities
        .then_some(spec.estimator.cutoff_motor);
    // Against a robot, the session's agreed command delay is the loop's too.
    let delay = usize::from(spec.coupling == closed_loop::Coupling::OneStepDelay)
        + usize::from(spec.sensor.delay)
        + out
            .hil
            .as_ref()
            .map_or(0, |h| usize::try_from(h.loop_delay_steps).unwrap_or(0));
    if let Ok(c) = crate::control::Controller::new(spec.controller.clone()) {
        let r = c
            .motor_loops(spec.step, motor_cutoff, delay)
            .map(|l| l.radius());
        if let [Some(r1), Some(r2)] = r {
            writeln!(
                text,
                "  stability radius of the sampled motor loops: {:.4}, {:.4}",
                r1.radius, r2.radius
            )?;
        }
        for w in c.stability_check(spec.step, motor_cutoff, delay) {
            writeln!(text, "  warning: {w}")?;
        }
    }
    for step in &spec.gain_schedule {
        let params = crate::control::ControllerParams {
            gains: step.gains,
            ..spec.controller.clone()
        };
        if let Ok(c) = crate::control::Controller::new(params) {
            for w in c.stability_check(spec.step, motor_cutoff, delay) {
                writeln!(text, "  warning from t = {} s (gain schedule): {w}", step.t)?;
            }
        }
    }
    out.summary.print(&mut text)?;
    if let Some(h) = &out.hil {
        h.print(&mut text)?;
    }
    writeln!(
        text,
        "  co-simulation wall time:     {:.3} s, {:.0} times faster than real time \
         (+ {:.3} s loading the FMUs)",
        out.wall_time,
        out.real_time_factor(spec),
        out.setup_time
    )?;
    if let Some(e) = &out.error {
        writeln!(text, "  stopped: {e}")?;
    }
    writeln!(text, "  results: {}", csv.display())?;
    writeln!(
        text,
        "  figures: {}",
        pictures
            .iter()
            .filter_map(|p| p.file_name().map(|f| f.to_string_lossy().into_owned()))
            .collect::<Vec<_>>()
            .join(", ")
    )?;
    std::fs::write(out_dir.join("summary.txt"), &text)?;
    std::io::stdout().write_all(&text)?;
    let written = match (written, animation) {
        (Some(w), Some(opts)) => {
            let w = w?;
            println!("{}", w.line(opts));
            Some(w)
        }
        _ => None,
    };
    Ok((out, written))
}

/// Writes the run's animation ([`animate::FILE_NAME`]) into `out_dir` and prints what it cost,
/// after the summary (the co-simulation wall time does not include it; the main job's total does).
pub fn animate_run(
    spec: &RunSpec,
    out: &RunOutput,
    out_dir: &Path,
    opts: &animate::Options,
) -> Result<animate::Written, Box<dyn std::error::Error>> {
    let path = out_dir.join(animate::FILE_NAME);
    let written = animate::write(&path, &animate::Scene::of(spec), &out.records, opts)
        .map_err(|e| format!("cannot draw {}: {e}", path.display()))?;
    println!("{}", written.line(opts));
    Ok(written)
}

/// Packages every FMU of the project into `dir` that is missing or older than the shared
/// library this executable was built with.
pub fn ensure_fmus(dir: &Path) -> Result<(), Box<dyn std::error::Error>> {
    use crate::fmi::package;
    let lib = package::built_library()?;
    let lib_time = std::fs::metadata(&lib)?.modified()?;
    for entry in crate::fmus::MODELS {
        let id = &(entry.description)().model_identifier;
        let fmu = dir.join(format!("{id}.fmu"));
        let fresh = std::fs::metadata(&fmu)
            .and_then(|m| m.modified())
            .is_ok_and(|t| t >= lib_time);
        if !fresh {
            let p = package::write_fmu(entry, &lib, dir)?;
            println!("packaged {}", p.display());
        }
    }
    let ssp = dir.join(ssp::FILE_NAME);
    let ssp_fresh = std::fs::metadata(&ssp)
        .and_then(|m| m.modified())
        .is_ok_and(|t| t >= lib_time);
    if !ssp_fresh {
        println!("wrote {}", ssp::write(dir)?.display());
    }
    Ok(())
}
