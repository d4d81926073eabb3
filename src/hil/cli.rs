//! `flexjoint driver`: the command line of the robot-side driver.

use super::driver::{self, DriverConfig};
use super::sim::SimRobot;
use super::{os, protocol};
use crate::plant::rapier::RapierPlant;
use crate::plant::{PlantParams, ReferencePlant, Sensor, SensorParams, Wall};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

/// Which plant the simulated robot runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SimPlantKind {
    /// The FlexibleJointArm plant: link and rotor bodies in Rapier.
    Rapier,
    /// Spong's reduced model integrated by RK4 (the project's oracle).
    Reference,
}

/// `flexjoint driver`: the robot-side driver of an HIL session.
#[derive(Debug, Clone, clap::Args)]
pub struct DriverArgs {
    /// Run the simulated robot (the only backend of this build; a physical arm needs a
    /// `RobotDriver` implementation for its I/O boards).
    #[arg(long)]
    pub sim: bool,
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
    /// Torque limits (N·m), joint 1 and 2.
    #[arg(long, num_args = 2, value_names = ["U1", "U2"], default_values_t = [8.4, 0.82])]
    pub u_max: Vec<f64>,
    /// Torque-rate limits (N·m/s).
    #[arg(long, num_args = 2, value_names = ["R1", "R2"], default_values_t = [400.0, 400.0])]
    pub du_max: Vec<f64>,
    /// Spring-deflection limits |θ_M − q| (rad).
    #[arg(long, num_args = 2, value_names = ["D1", "D2"], default_values_t = [0.6, 0.6])]
    pub deflection_max: Vec<f64>,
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
        let pair = |v: &[f64], name: &str| -> Result<[f64; 2], String> {
            match v {
                [a, b] => Ok([*a, *b]),
                _ => Err(format!("--{name} takes two values")),
            }
        };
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

/// The `driver` subcommand.
pub fn run_driver_cli(args: DriverArgs) -> Result<(), Box<dyn std::error::Error>> {
    if !args.sim {
        return Err("no hardware backend in this build: run the simulated robot with --sim".into());
    }
    let pair = |v: &[f64], name: &str| -> Result<[f64; 2], String> {
        match v {
            [a, b] => Ok([*a, *b]),
            _ => Err(format!("--{name} takes two values")),
        }
    };
    let limits = protocol::Limits {
        u_max: pair(&args.u_max, "u-max")?,
        du_max: pair(&args.du_max, "du-max")?,
        deflection_max: pair(&args.deflection_max, "deflection-max")?,
    };
    let bind = std::net::ToSocketAddrs::to_socket_addrs(&(args.host.as_str(), args.port))?
        .next()
        .ok_or("--host resolves to nothing")?;
    let cfg = DriverConfig {
        bind,
        period: Duration::from_micros(args.period_us),
        watchdog: Duration::from_millis(args.watchdog_ms),
        limits,
        realtime: !args.no_realtime,
        record_applied: 0,
    };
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
    let stop = os::stop_on_signals();
    println!(
        "flexjoint driver: simulated robot ({:?} plant) on udp://{}, period {} µs, watchdog {} ms",
        args.plant,
        handle.addr(),
        args.period_us,
        args.watchdog_ms
    );
    let started = Instant::now();
    let mut next_status = args.status_every;
    while !stop.load(Ordering::SeqCst) && handle.is_running() {
        std::thread::sleep(Duration::from_millis(20));
        let t = started.elapsed().as_secs_f64();
        if args.duration.is_some_and(|d| t >= d) {
            break;
        }
        if args.status_every > 0.0 && t >= next_status {
            next_status += args.status_every;
            let s = handle.snapshot();
            let c = s.counters;
            println!(
                "t={t:.0}s {:?} {} realtime={} ticks={} missed={} applied={} late={} dup={} reord={} corrupt={} foreign={} faults={} u=[{:.3}, {:.3}]",
                s.state, s.fault, s.realtime, c.ticks, c.missed_deadlines, c.applied, c.late,
                c.duplicate, c.reordered, c.corrupt, c.foreign, c.faults, s.torque[0], s.torque[1]
            );
        }
    }
    let s = handle.stop();
    if let Some(e) = s.error {
        return Err(format!("driver loop failed: {e}").into());
    }
    println!("flexjoint driver: stopped, torque zero");
    Ok(())
}
