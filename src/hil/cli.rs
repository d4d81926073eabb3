//! `flexjoint driver`: the command line of the robot-side driver, its operator's commands on
//! stdin, and `flexjoint keygen`.

use super::auth::{Auth, Psk};
use super::driver::RobotDriver;
use super::driver::{self, DriverConfig, DriverHandle, Operator, Snapshot};
use super::os;
use super::protocol::Limits;
use super::quanser::{config::RobotFile, QuanserRobot};
use super::sim::SimRobot;
use crate::hil::driver::chatter::ChatterLimits;
use crate::plant::rapier::RapierPlant;
use crate::plant::{PlantParams, ReferencePlant, Sensor, SensorParams, Wall};
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::mpsc;
use std::time::{Duration, Instant};

/// Which plant the simulated robot runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SimPlantKind {
    /// The FlexibleJointArm plant: link and rotor bodies in Rapier.
    Rapier,
    /// Spong's reduced model integrated by RK4 (the project's oracle).
    Reference,
}

/// Which robot the driver drives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum RobotKind {
    /// The simulated robot (the same as --sim).
    Sim,
    /// A robot on a Quanser card through the Quanser HIL API (the SDK's libhil.so, loaded at
    /// start), described by --robot-config (robots/quanser-2dsfj.toml: the paper's robot).
    Quanser,
}

/// `flexjoint driver`: the robot-side driver of an HIL session.
#[derive(Debug, Clone, clap::Args)]
pub struct DriverArgs {
    /// Run the simulated robot (the same as --robot sim).
    #[arg(long)]
    pub sim: bool,
    /// The robot to drive: the simulated one, or one on a Quanser card (docs/robot-setup.md).
    #[arg(long, value_enum)]
    pub robot: Option<RobotKind>,
    /// The robot file of --robot quanser: card, channels, signs, conversions (TOML).
    #[arg(long, value_name = "FILE")]
    pub robot_config: Option<PathBuf>,
    /// The pre-shared key (64 hex digits, mode 0600; make one with `flexjoint keygen PATH`):
    /// every datagram is authenticated with it, and the client needs the same file.
    #[arg(long, value_name = "PATH")]
    pub key_file: Option<PathBuf>,
    /// No key: anyone who can send to the port can drive the robot. Only with --sim, on a host
    /// whose every process is trusted.
    #[arg(long)]
    pub insecure: bool,
    /// UDP port to listen on.
    #[arg(long, default_value_t = 47_000)]
    pub port: u16,
    /// Address to listen on; 0.0.0.0 to accept clients from other machines.
    #[arg(long, default_value = "127.0.0.1")]
    pub host: String,
    #[arg(long, value_enum, default_value_t = SimPlantKind::Rapier)]
    pub plant: SimPlantKind,
    /// Loop period (µs).
    #[arg(long, default_value_t = 1000)]
    pub period_us: u64,
    /// Watchdog period (ms): no valid command for this long while armed → zero torque, latched.
    #[arg(long, default_value_t = 50)]
    pub watchdog_ms: u64,
    /// The largest command delay (periods) agreed at arming: a client whose measured round trip
    /// needs more is refused, with its round trip in the message. A command answering tick k is
    /// applied at tick k + d; (max + 1) periods must be shorter than the watchdog.
    #[arg(long, default_value_t = driver::DEFAULT_MAX_DELAY)]
    pub max_delay: u16,
    /// Session lease (ms): a session whose client sends nothing for this long is closed and the
    /// robot is free for another client; until then every other Hello is refused.
    #[arg(long, default_value_t = driver::DEFAULT_LEASE.as_millis() as u64)]
    pub lease_ms: u64,
    /// Hybrid wait: sleep to this long before each deadline and spin the rest (µs); 0 sleeps to
    /// the deadline (no spinning: for a shared laptop).
    #[arg(long, default_value_t = driver::DEFAULT_SPIN_US)]
    pub spin_us: u64,
    /// Pin the driver's loop to this CPU.
    #[arg(long)]
    pub cpu: Option<usize>,
    /// Do not lock the driver's memory (mlockall).
    #[arg(long)]
    pub no_mlock: bool,
    /// Torque limits (N·m), joint 1 and 2.
    #[arg(long, num_args = 2, value_names = ["U1", "U2"], default_values_t = Limits::default().u_max)]
    pub u_max: Vec<f64>,
    /// Torque-rate limits (N·m/s).
    #[arg(long, num_args = 2, value_names = ["R1", "R2"], default_values_t = Limits::default().du_max)]
    pub du_max: Vec<f64>,
    /// Spring-deflection limits |θ_M − q| (rad).
    #[arg(long, num_args = 2, value_names = ["D1", "D2"], default_values_t = Limits::default().deflection_max)]
    pub deflection_max: Vec<f64>,
    /// Virtual-push limits per workspace axis (N): a command with a larger |f_ext| is rejected.
    #[arg(long, num_args = 2, value_names = ["FX", "FY"], default_values_t = Limits::default().f_ext_max)]
    pub f_ext_max: Vec<f64>,
    /// Chatter fault: the fraction of u_max a torque half-swing must reach to count.
    #[arg(long, default_value_t = ChatterLimits::default().near_limit)]
    pub chatter_near_limit: f64,
    /// Chatter fault: counted sign changes per second beyond which a joint chatters.
    #[arg(long, default_value_t = ChatterLimits::default().rate)]
    pub chatter_rate: f64,
    /// Chatter fault: the window over which the sign changes are counted (s).
    #[arg(long, default_value_t = ChatterLimits::default().window)]
    pub chatter_window: f64,
    /// Put the default wall (x = 0.25 m, facing +x) in the simulated robot's workspace.
    #[arg(long)]
    pub wall: bool,
    /// Stop after this many seconds (default: run until SIGINT or SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Do not ask for SCHED_FIFO.
    #[arg(long)]
    pub no_realtime: bool,
    /// Print a status line every this many seconds (0: never).
    #[arg(long, default_value_t = 1.0)]
    pub status_every: f64,
    /// The simulated robot's sensors (src/plant/sensor.rs); ideal unless these are given.
    #[command(flatten)]
    pub sensor: SensorArgs,
}

/// The sensor model of the simulated robot, as driver options (the FlexibleJointArm FMU's
/// `enc_*`, `velocity_from_counts`, `F_*`, `sensor_*` parameters).
#[derive(Debug, Clone, clap::Args)]
pub struct SensorArgs {
    /// Link encoder resolution, counts per revolution, joints 1 and 2 (0: ideal).
    #[arg(long, num_args = 2, value_names = ["C1", "C2"], default_values_t = [0.0, 0.0])]
    pub enc_link: Vec<f64>,
    /// Motor encoder resolution after the gear, counts per revolution (0: ideal).
    #[arg(long, num_args = 2, value_names = ["C1", "C2"], default_values_t = [0.0, 0.0])]
    pub enc_motor: Vec<f64>,
    /// Velocities as differences of the encoder counts (default: the true velocities).
    #[arg(long)]
    pub velocity_from_counts: bool,
    /// Force noise, standard deviation per axis (N).
    #[arg(long, default_value_t = 0.0)]
    pub f_noise: f64,
    /// Force sensor offset, x and y (N).
    #[arg(long, num_args = 2, value_names = ["BX", "BY"], default_values_t = [0.0, 0.0], allow_negative_numbers = true)]
    pub f_bias: Vec<f64>,
    /// Force sensor bandwidth, first-order low-pass (Hz; 0: unlimited).
    #[arg(long, default_value_t = 0.0)]
    pub f_bandwidth: f64,
    /// Deliver every reading one period late.
    #[arg(long)]
    pub sensor_delay: bool,
    /// Seed of the force noise.
    #[arg(long, default_value_t = 0)]
    pub sensor_seed: u64,
}

impl SensorArgs {
    pub fn params(&self) -> Result<SensorParams, String> {
        let p = SensorParams {
            link_counts: pair(&self.enc_link, "enc-link")?,
            motor_counts: pair(&self.enc_motor, "enc-motor")?,
            velocity_from_counts: self.velocity_from_counts,
            force_noise: self.f_noise,
            force_bias: pair(&self.f_bias, "f-bias")?,
            force_bandwidth: self.f_bandwidth,
            delay: self.sensor_delay,
            seed: self.sensor_seed,
        };
        p.validate().map_err(|e| e.to_string())?;
        Ok(p)
    }
}

/// The two values of an option that takes two (clap's `num_args = 2` gives a Vec).
fn pair(v: &[f64], name: &str) -> Result<[f64; 2], String> {
    match v {
        [a, b] => Ok([*a, *b]),
        _ => Err(format!("--{name} takes two values")),
    }
}

/// The key the driver starts with, or why it may not start.
fn driver_auth(args: &DriverArgs) -> Result<(Auth, String), String> {
    match (&args.key_file, args.insecure) {
        (Some(_), true) => Err("--key-file and --insecure exclude each other".into()),
        (Some(path), false) => {
            let k = Psk::from_file(path).map_err(|e| e.to_string())?;
            let from = format!("from {}", path.display());
            Ok((Auth::Key(k), from))
        }
        (None, true) if args.sim => Ok((Auth::Insecure, String::new())),
        (None, true) => Err("--insecure is only for the simulated robot (--sim)".into()),
        (None, false) => Err(
            "no key: give --key-file PATH (make one with `flexjoint keygen PATH` and give the \
             client the same file), or, for the simulated robot on a host whose every process \
             is trusted, --insecure"
                .into(),
        ),
    }
}

fn status_line(t: f64, s: &Snapshot) -> String {
    let c = s.counters;
    format!(
        "t={t:.0}s {:?} {} estop={} session={} delay={} commands={} queued={} ticks={} missed={} applied={} held={} late={} dup={} reord={} rejected={} unauth={} foreign={} refused={} corrupt={} faults={} u=[{:.3}, {:.3}] q=[{:.4}, {:.4}] theta_m=[{:.4}, {:.4}] F=[{:.3}, {:.3}]",
        s.state,
        s.fault,
        s.estop,
        s.session.map_or("none".into(), |(id, peer)| format!("{id:08x}@{peer}")),
        s.delay,
        c.commands,
        c.queued,
        c.ticks,
        c.missed_deadlines,
        c.applied,
        c.held,
        c.late,
        c.link.duplicate,
        c.link.reordered,
        c.rejected,
        c.link.unauthenticated,
        c.link.foreign,
        c.refused,
        c.link.corrupt,
        c.faults,
        s.torque[0],
        s.torque[1],
        // The last reading: what a person turning a joint by hand, or pressing on the force
        // sensor, checks the channels and signs with (docs/robot-setup.md).
        s.last.theta[0],
        s.last.theta[1],
        s.last.theta_m[0],
        s.last.theta_m[1],
        s.last.force[0],
        s.last.force[1]
    )
}

/// The operator's commands, one per line on stdin, until stdin ends.
fn read_operator_lines() -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    let _ = std::thread::Builder::new()
        .name("driver-operator".into())
        .spawn(move || {
            for line in std::io::stdin().lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
    rx
}

fn operator_line(line: &str, handle: &DriverHandle, t: f64) {
    let cmd = match line.trim() {
        "" => return,
        "estop" | "stop" => Operator::EStop,
        "release" => Operator::Release,
        "close" => Operator::Close,
        "status" => {
            println!("{}", status_line(t, &handle.snapshot()));
            return;
        }
        other => {
            println!(
                "operator: unknown command {other:?}; commands: estop, release, close, status"
            );
            return;
        }
    };
    handle.operator(cmd);
    println!(
        "operator: {}",
        match cmd {
            Operator::EStop => "e-stop engaged; torque zero until `release` and a client's Arm",
            Operator::Release =>
                "released the operator's and the session's e-stop (the hardware's is the \
                 hardware's)",
            Operator::Close => "session closed; the robot is free for another client",
        }
    );
}

/// Which robot the arguments choose, or why they choose none.
fn robot_kind(args: &DriverArgs) -> Result<RobotKind, String> {
    match (args.sim, args.robot) {
        (true, Some(RobotKind::Quanser)) => {
            Err("--sim and --robot quanser exclude each other: choose one robot".into())
        }
        (true, _) | (false, Some(RobotKind::Sim)) => Ok(RobotKind::Sim),
        (false, Some(RobotKind::Quanser)) => Ok(RobotKind::Quanser),
        (false, None) => Err(
            "no robot: give --sim for the simulated robot, or --robot quanser \
             --robot-config FILE for one on a Quanser card (robots/quanser-2dsfj.toml is the \
             paper's; docs/robot-setup.md)"
                .into(),
        ),
    }
}

/// The `driver` subcommand.
pub fn run_driver_cli(mut args: DriverArgs) -> Result<(), Box<dyn std::error::Error>> {
    let kind = robot_kind(&args)?;
    args.sim = kind == RobotKind::Sim;
    if kind == RobotKind::Sim && args.robot_config.is_some() {
        return Err("--robot-config is for --robot quanser; the simulated robot takes none".into());
    }
    let (auth, key_from) = driver_auth(&args)?;
    let limits = Limits {
        u_max: pair(&args.u_max, "u-max")?,
        du_max: pair(&args.du_max, "du-max")?,
        deflection_max: pair(&args.deflection_max, "deflection-max")?,
        f_ext_max: pair(&args.f_ext_max, "f-ext-max")?,
    };
    let bind = std::net::ToSocketAddrs::to_socket_addrs(&(args.host.as_str(), args.port))?
        .next()
        .ok_or("--host resolves to nothing")?;
    let cfg = DriverConfig {
        bind,
        period: Duration::from_micros(args.period_us),
        watchdog: Duration::from_millis(args.watchdog_ms),
        lease: Duration::from_millis(args.lease_ms),
        limits,
        auth: auth.clone(),
        realtime: !args.no_realtime,
        spin: Duration::from_micros(args.spin_us),
        cpu: args.cpu,
        lock_memory: !args.no_mlock,
        record_applied: 0,
        chatter: ChatterLimits {
            near_limit: args.chatter_near_limit,
            rate: args.chatter_rate,
            window: args.chatter_window,
        },
        max_delay: args.max_delay,
    };
    let (handle, robot) = match kind {
        RobotKind::Sim => {
            let plant = PlantParams {
                wall: args.wall.then(Wall::default),
                ..PlantParams::default()
            };
            let sensor = Sensor::new(args.sensor.params()?, plant.theta_0)?;
            let handle = match args.plant {
                SimPlantKind::Rapier => {
                    driver::spawn(cfg, SimRobot::with_sensor(RapierPlant::new(plant)?, sensor))?
                }
                SimPlantKind::Reference => driver::spawn(
                    cfg,
                    SimRobot::with_sensor(ReferencePlant::new(plant)?, sensor),
                )?,
            };
            (handle, format!("simulated robot ({:?} plant)", args.plant))
        }
        RobotKind::Quanser => {
            let path = args.robot_config.as_ref().ok_or(
                "--robot quanser needs --robot-config FILE (robots/quanser-2dsfj.toml is the \
                 paper's robot; docs/robot-setup.md)",
            )?;
            let file = RobotFile::load(path)?;
            for (i, j) in file.joint.iter().enumerate() {
                if cfg.limits.u_max[i] > j.drive.torque_limit {
                    eprintln!(
                        "flexjoint driver: note: joint {} is limited to {} N·m by its drive \
                         (torque_limit in {}), below --u-max {}: the backend clips there",
                        i + 1,
                        j.drive.torque_limit,
                        path.display(),
                        cfg.limits.u_max[i]
                    );
                }
            }
            let robot = QuanserRobot::open(file, cfg.period)?;
            let what = format!(
                "{} (HIL library {}, card watchdog {} ms)",
                robot.info().name,
                robot.library().display(),
                robot.watchdog_timeout() * 1e3
            );
            (driver::spawn(cfg, robot)?, what)
        }
    };
    let stop = os::stop_on_signals();
    println!(
        "flexjoint driver: {robot} on udp://{}, period {} µs, watchdog {} ms, lease {} ms",
        handle.addr(),
        args.period_us,
        args.watchdog_ms,
        args.lease_ms
    );
    println!(
        "flexjoint driver: authentication {} {key_from}",
        auth.describe()
    );
    if !auth.is_secure() {
        eprintln!(
            "flexjoint driver: WARNING: INSECURE: no key. Every process on this host, and every \
             host that can reach udp://{}, can open a session and move the robot. Use \
             --key-file for anything but a rehearsal on a trusted host.",
            handle.addr()
        );
    }
    let s = handle.wait_started(Duration::from_secs(2));
    let h = s.host;
    println!(
        "flexjoint driver: loop SCHED_FIFO {}, memory {}, CPU {}, hybrid wait spin {} µs",
        if h.realtime {
            "granted"
        } else {
            "refused (normal priority)"
        },
        if h.memory_locked {
            "locked"
        } else {
            "not locked"
        },
        h.cpu.map_or("not pinned".into(), |c| c.to_string()),
        h.spin_ns / 1000
    );
    for note in &s.host_notes {
        println!("flexjoint driver: {note}");
    }
    if kind == RobotKind::Quanser && !h.realtime {
        eprintln!(
            "flexjoint driver: WARNING: no SCHED_FIFO: a tick late by more than the card's \
             watchdog timeout cuts the motors (fault Hardware); run the driver as root or with \
             an rtprio limit (docs/robot-setup.md)"
        );
    }
    println!(
        "flexjoint driver: operator commands on stdin: estop, release, close, status (none \
         reaches the robot over the network)"
    );
    let operator = read_operator_lines();
    let started = Instant::now();
    let mut next_status = args.status_every;
    let mut robot_error = None;
    while !stop.load(Ordering::SeqCst) && handle.is_running() {
        std::thread::sleep(Duration::from_millis(20));
        let t = started.elapsed().as_secs_f64();
        let s = handle.snapshot();
        if s.robot_error.is_some() && s.robot_error != robot_error {
            if let Some((tick, msg)) = &s.robot_error {
                eprintln!("flexjoint driver: robot I/O at tick {tick}: {msg}");
            }
            robot_error = s.robot_error;
        }
        while let Ok(line) = operator.try_recv() {
            operator_line(&line, &handle, t);
        }
        if args.duration.is_some_and(|d| t >= d) {
            break;
        }
        if args.status_every > 0.0 && t >= next_status {
            next_status += args.status_every;
            println!("{}", status_line(t, &handle.snapshot()));
        }
    }
    let s = handle.stop();
    if let Some(e) = s.error {
        return Err(format!("driver loop failed: {e}").into());
    }
    println!("flexjoint driver: stopped, torque zero");
    Ok(())
}

/// `flexjoint keygen PATH`: a new pre-shared key in a new file of mode 0600.
pub fn run_keygen(path: &Path) -> Result<(), Box<dyn std::error::Error>> {
    let k = Psk::generate()?;
    k.write_new(path)?;
    println!(
        "wrote a new HIL key to {} (mode 0600, fingerprint {}); give the driver `--key-file {0}` \
         and the FlexibleJointArmHIL FMU `key_file` the same file",
        path.display(),
        k.fingerprint()
    );
    Ok(())
}
