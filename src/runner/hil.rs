//! A scenario against a robot: `flexjoint run FILE --hil HOST:PORT --key-file KEY` runs the
//! controller FMU with the FlexibleJointArmHIL FMU in place of FlexibleJointArm, the robot behind
//! it served by `flexjoint driver` (simulated or physical), and reports as a simulated run does:
//! the same records, CSV, figures and summary, plus the link's counters.
//!
//! The scenario's virtual push is sent only to a robot that applies it (a simulated one: the
//! driver's Welcome says so, `virtual_push`); a physical robot is pushed by a hand, so against it
//! the run records no push and measures the compliance of none (the force sensor still reads
//! the hand). The scenario's plant settings (wall, initial pose, sensors) are the robot's own,
//! not the run's: a note says so when they differ from the defaults.

use super::cosim::{self, CosimError, Slave, Value};
use super::results::{Record, Summary};
use super::scenario::RunSpec;
use super::RunOutput;
use crate::closed_loop::Push;
use crate::hil::adapter::{AdapterConfig, DriverInfo, HilAdapter};
use crate::hil::auth::{Auth, Psk};
use crate::plant::PlantParams;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The driver a run is served by, and how to reach it.
#[derive(Debug, Clone, PartialEq)]
pub struct HilTarget {
    pub host: String,
    pub port: u16,
    /// The driver's pre-shared key file (the same as the driver's `--key-file`).
    pub key_file: PathBuf,
    /// FlexibleJointArmHIL's `timeout`: the longest wait for the driver in any call (s).
    pub timeout: f64,
    /// FlexibleJointArmHIL's `min_command_delay` (driver periods).
    pub min_delay: u16,
}

impl HilTarget {
    /// `HOST:PORT` (an IPv6 address in brackets) and the key file.
    pub fn parse(addr: &str, key_file: &Path) -> Result<HilTarget, String> {
        let bad =
            || format!("--hil {addr:?}: give the driver's HOST:PORT, for example 127.0.0.1:47000");
        let (host, port) = addr.rsplit_once(':').ok_or_else(bad)?;
        let host = host.trim_start_matches('[').trim_end_matches(']');
        let port: u16 = port.parse().ok().filter(|p| *p != 0).ok_or_else(bad)?;
        if host.is_empty() {
            return Err(bad());
        }
        Ok(HilTarget {
            host: host.to_owned(),
            port,
            key_file: key_file.to_owned(),
            timeout: 0.1,
            min_delay: 0,
        })
    }

    fn shown(&self) -> String {
        format!("{}:{}", self.host, self.port)
    }
}

/// FlexibleJointArmHIL's integer link diagnostics the report carries, in this order.
pub const LINK_COUNTS: [&str; 10] = [
    "command_delay",
    "commands_sent",
    "commands_applied",
    "late_commands",
    "lost_commands",
    "rejected_commands",
    "pending_commands",
    "held_periods",
    "missed_deadlines",
    "overruns",
];

/// What the summary adds for a run against a robot.
#[derive(Debug, Clone, PartialEq)]
pub struct HilReport {
    pub target: String,
    pub driver: DriverInfo,
    /// FlexibleJointArmHIL's link diagnostics at the end of the run (since arming), in the order
    /// of [`LINK_COUNTS`].
    pub counts: [i32; LINK_COUNTS.len()],
    /// The last step's round trip (s).
    pub link_rtt: f64,
    /// The longest round trip of the probes at arming (s).
    pub arming_rtt: f64,
    /// The controller's `loop_delay_steps`: the command delay in its steps.
    pub loop_delay_steps: i32,
    /// Whether the scenario's push was sent (the robot is simulated) or left to the hand.
    pub push_sent: bool,
    pub notes: Vec<String>,
}

impl HilReport {
    /// The diagnostic `name` of [`LINK_COUNTS`] (0 for another name).
    pub fn count(&self, name: &str) -> i32 {
        LINK_COUNTS
            .iter()
            .position(|n| *n == name)
            .map_or(0, |i| self.counts[i])
    }

    /// The backend's words on the summary's first line.
    pub fn backend(&self) -> String {
        format!(
            "controller FMU and the robot at udp://{} (FlexibleJointArmHIL)",
            self.target
        )
    }

    pub fn print(&self, out: &mut impl Write) -> std::io::Result<()> {
        let d = &self.driver;
        writeln!(
            out,
            "  robot:                       driver period {} µs, watchdog {} ms, {}",
            d.period.as_micros(),
            d.watchdog.as_millis(),
            if self.push_sent {
                "simulated (the scenario's push was sent to it)"
            } else {
                "physical (no virtual push: the push is the hand's, and no compliance is measured)"
            }
        )?;
        let c = |n| self.count(n);
        writeln!(
            out,
            "  link:                        round trip {:.3} ms at arming, command delay {} \
             period(s) (controller loop_delay_steps {}), last round trip {:.3} ms",
            1e3 * self.arming_rtt,
            c("command_delay"),
            self.loop_delay_steps,
            1e3 * self.link_rtt
        )?;
        writeln!(
            out,
            "  commands:                    {} sent = {} applied + {} late + {} lost + {} \
             rejected + {} pending",
            c("commands_sent"),
            c("commands_applied"),
            c("late_commands"),
            c("lost_commands"),
            c("rejected_commands"),
            c("pending_commands"),
        )?;
        writeln!(
            out,
            "  driver:                      {} held periods, {} missed deadlines, {} overruns",
            c("held_periods"),
            c("missed_deadlines"),
            c("overruns"),
        )?;
        for n in &self.notes {
            writeln!(out, "  note: {n}")?;
        }
        Ok(())
    }
}

/// Asks the driver what it serves (a session opened and closed at once): whether its robot
/// takes a virtual push, its period and watchdog.
fn probe(target: &HilTarget, auth: &Auth) -> Result<DriverInfo, String> {
    let cfg = AdapterConfig {
        host: target.host.clone(),
        port: target.port,
        timeout: Duration::from_secs(1),
        realtime: false,
        auth: auth.clone(),
        min_delay: 0,
    };
    let mut a = HilAdapter::connect(cfg).map_err(|e| {
        format!(
            "cannot open a session with the driver at {}: {e}",
            target.shown()
        )
    })?;
    let info = a.driver_info();
    // The FMU opens its own session next; this one is closed now rather than at the lease.
    a.close()
        .map_err(|e| format!("the driver at {}: {e}", target.shown()))?;
    Ok(info)
}

/// Runs the scenario against the driver: the records so far and an error when it stops early.
pub fn run(spec: &RunSpec, fmu_dir: &Path, target: &HilTarget) -> RunOutput {
    let start = Instant::now();
    let mut records = Vec::new();
    let mut setup = 0.0;
    let mut report = None;
    let mut run_spec = spec.clone();
    let error = session(
        spec,
        &mut run_spec,
        fmu_dir,
        target,
        &mut records,
        &mut setup,
        &mut report,
    )
    .err();
    let wall_time = start.elapsed().as_secs_f64() - setup;
    RunOutput {
        summary: Summary::of(&run_spec, &records),
        records,
        wall_time,
        setup_time: setup,
        error,
        hil: report,
    }
}

fn session(
    spec: &RunSpec,
    run_spec: &mut RunSpec,
    fmu_dir: &Path,
    target: &HilTarget,
    records: &mut Vec<Record>,
    setup: &mut f64,
    report: &mut Option<HilReport>,
) -> Result<(), String> {
    let start = Instant::now();
    let auth = Auth::Key(Psk::from_file(&target.key_file).map_err(|e| format!("--key-file: {e}"))?);
    let driver = probe(target, &auth)?;
    let mut notes = Vec::new();
    if !driver.virtual_push && !spec.push.segments.is_empty() {
        // The records then say what was applied: no push; the sensor reads the hand.
        run_spec.push = Push::none();
        notes.push(format!(
            "the scenario's {} push segment(s) were not sent: a physical robot is pushed by a hand",
            spec.push.segments.len()
        ));
    }
    let clip = driver.limits.u_max;
    if (0..2).any(|i| clip[i] < spec.controller.u_max[i]) {
        notes.push(format!(
            "the driver clips the torque at {clip:?} N.m, below the scenario's u_max {:?} N.m: \
             the robot's drives shape this run (a simulated driver takes --u-max)",
            spec.controller.u_max
        ));
    }
    if spec.plant != PlantParams::default() {
        notes.push(
            "the scenario's plant settings (wall, initial pose, friction, substeps) are the \
             robot's own: start the driver with the matching options (for example --wall)"
                .into(),
        );
    }
    if spec.sensor != crate::plant::SensorParams::ideal() {
        notes.push(
            "the scenario's sensor settings are the robot's own: give the simulated driver \
             --enc-link, --enc-motor, --f-noise and the others"
                .into(),
        );
    }
    let e = |e: CosimError| e.to_string();
    let mut ctl = Slave::load(&fmu_dir.join("ImpedanceController.fmu"), "controller").map_err(e)?;
    let mut robot = Slave::load(&fmu_dir.join("FlexibleJointArmHIL.fmu"), "robot").map_err(e)?;
    let mut ctl_params = cosim::controller_parameters(&spec.controller);
    ctl_params.extend(cosim::online_parameters(
        &spec.estimator,
        spec.gain_time_constant,
    ));
    let key = target
        .key_file
        .to_str()
        .ok_or("--key-file: the path is not UTF-8")?;
    robot.set_string("driver_host", &target.host).map_err(e)?;
    robot.set_string("key_file", key).map_err(e)?;
    let robot_params = [
        ("driver_port".to_owned(), Value::Integer(target.port.into())),
        ("timeout".to_owned(), Value::Real(target.timeout)),
        (
            "min_command_delay".to_owned(),
            Value::Integer(target.min_delay.into()),
        ),
    ];
    ctl.setup(&ctl_params, spec.duration).map_err(e)?;
    robot.setup(&robot_params, spec.duration).map_err(e)?;
    // The robot arms first: its session agrees on the command delay, which the controller's
    // stability check takes as the loop's further delay, in its own steps (a fixed parameter,
    // still settable in initialization mode).
    robot.exit_init().map_err(e)?;
    let mut delay = [0];
    robot
        .vrs(&["command_delay"])
        .and_then(|vr| robot.get_integers(&vr, &mut delay, 0.0))
        .map_err(e)?;
    let period = driver.period.as_secs_f64();
    let loop_delay_steps = (f64::from(delay[0]) * period / spec.step - 1e-9)
        .ceil()
        .max(0.0) as i32;
    ctl.set("loop_delay_steps", Value::Integer(loop_delay_steps))
        .map_err(e)?;
    ctl.exit_init().map_err(e)?;
    *setup = start.elapsed().as_secs_f64();
    let stepped = cosim::co_simulate(run_spec, &mut ctl, &mut robot, records);
    // The counters as the adapter has them after the last step, a failed one included.
    let t = records.last().map_or(0.0, |r| r.t);
    let mut c = [0; LINK_COUNTS.len()];
    let mut rtt = [0.0; 2];
    let counted = robot
        .vrs(&LINK_COUNTS)
        .and_then(|vrs| robot.get_integers(&vrs, &mut c, t))
        .and_then(|_| robot.vrs(&["link_rtt", "arming_rtt"]))
        .and_then(|vr| robot.get(&vr, &mut rtt, t));
    ctl.terminate();
    robot.terminate();
    *report = Some(HilReport {
        target: target.shown(),
        driver,
        counts: c,
        link_rtt: rtt[0],
        arming_rtt: rtt[1],
        loop_delay_steps,
        push_sent: driver.virtual_push,
        notes,
    });
    stepped.map_err(e)?;
    counted.map_err(e)
}
