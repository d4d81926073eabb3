//! The stand-in Quanser board: the process behind `tests/standin/hil_standin.c`, the card that a
//! driver on the Quanser backend (src/hil/quanser/) talks to in the tests, with the arm behind it.
//!
//! ```sh
//! cargo run --release --example standin_board -- --config BOARD.toml --socket /tmp/board.sock --log /tmp/board.log
//! FLEXJOINT_HIL_LIBRARY=target/release/libhil_standin.so FLEXJOINT_STANDIN_SOCKET=/tmp/board.sock \
//!   cargo run --release -- driver --robot quanser --robot-config ROBOT.toml --key-file KEY
//! ```
//!
//! What it simulates, as the card and the arm would do it:
//! - the arm: the project's exact reference plant (`ReferencePlant`, src/plant/reference.rs),
//!   driven by the torque that the analog outputs command through the amplifier (current mode:
//!   τ = η·N·K_t·k_a·V; voltage mode: τ = η·N·K_t·(k_a·V − K_m·N·θ̇_M)/R_m), zero while the
//!   amplifier-enable line is not driven to its enabled level;
//! - quadrature encoders: a counter of the edges passed since `hil_set_encoder_counts` set its
//!   value, the edges at sign·angle·counts/2π, the pose where the value was set in the middle of
//!   its count;
//! - the force sensor: the tip force (the wall's contact and a hand's push set on the control
//!   line) rotated into the sensor's frame by −(θ1 + θ2 + mounting) and turned into volts by the
//!   inverse calibration (`volts_per_newton`, the first two columns of C⁻¹), plus a bias;
//! - digital lines: directions as `hil_set_digital_directions` sets them (a write to a line that
//!   is not an output is refused), the amplifier enable, an e-stop input;
//! - the card's watchdog, on the board's own clock: not reloaded within its timeout, it expires
//!   on its own and puts the outputs in their expiration states, whether or not a client is
//!   connected (a killed driver leaves it to expire); then writes are refused until
//!   `hil_watchdog_clear`.
//!
//! Pacing: the plant advances one `period` at every successful `hil_watchdog_reload` (the
//! backend reloads once per driver tick), with the torque on the outputs then, and not on the
//! board's own clock. A driver tick is then exactly one plant step, as the simulator backend's
//! `advance` is, so that the two backends integrate the same plant with the same torques at the
//! same ticks and a comparison measures the backend (quantization, conversions, velocity
//! estimation), not two clocks' phase; and a loaded machine that delays a tick delays the arm
//! with it instead of adding noise. The watchdog alone runs on the wall clock, since its point is
//! to act when the host does not. `pace = "read"` advances at every encoder read instead.
//!
//! Every call is recorded, one line each, in the log: `<µs since start> <client> <request> ->
//! <answer>`, and the board's own events as `<µs> board <event>`. Control lines (`ctl ...`, the
//! tests') set a hand's force, the e-stop input, injected I/O errors, and read the board's state
//! as JSON.

use flexjoint::closed_loop::{Push, PushSegment};
use flexjoint::plant::{PlantParams, ReferencePlant, Wall};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, BTreeSet};
use std::io::{BufRead, BufReader, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

/// The stand-in's error codes (their messages are in hil_standin.c's `message_of`).
mod code {
    pub const CARD_NOT_FOUND: i32 = -1002;
    pub const CHANNEL: i32 = -1003;
    pub const WATCHDOG_EXPIRED: i32 = -1005;
    pub const INVALID_CARD: i32 = -1006;
    pub const INVALID_ARGUMENT: i32 = -1007;
    pub const PROTOCOL: i32 = -1008;
    pub const NOT_OUTPUT: i32 = -1009;
    pub const WATCHDOG_TIMEOUT: i32 = -1010;
}

/// The board: which card it is, what it has, and the arm wired to it.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BoardConfig {
    /// `hil_open` succeeds only for this card type and identifier.
    pub card_type: String,
    pub card_identifier: String,
    /// Channels the card has: encoder inputs, analog inputs and outputs, digital lines.
    #[serde(default = "eight")]
    pub encoders: u32,
    #[serde(default = "eight")]
    pub analog_inputs: u32,
    #[serde(default = "eight")]
    pub analog_outputs: u32,
    #[serde(default = "eight")]
    pub digital_lines: u32,
    /// The analog outputs' range (±V); the card clips what is written to it.
    #[serde(default = "ten")]
    pub output_range: f64,
    /// Plant step per driver tick (s).
    #[serde(default = "millisecond")]
    pub period: f64,
    /// "reload" (default) or "read": what advances the plant by one period.
    #[serde(default = "reload")]
    pub pace: String,
    /// The arm's initial link angles (rad); it starts there at rest.
    pub theta_0: [f64; 2],
    /// The default wall of the simulated workspace (x = 0.25 m).
    #[serde(default)]
    pub wall: bool,
    pub joints: [JointWiring; 2],
    pub enable_line: u32,
    #[serde(default = "yes")]
    pub enable_active_high: bool,
    pub estop_line: Option<u32>,
    /// The level the e-stop input reads while the e-stop is engaged.
    #[serde(default)]
    pub estop_engaged_high: bool,
    pub force: ForceWiring,
    /// A hand that pushes the tip on a schedule (the scenario's pushes, for a comparison with a
    /// simulated robot that takes them as a virtual push), its clock started when the amplifier
    /// is first enabled (the driver arms).
    #[serde(default)]
    pub hand: Vec<HandPush>,
}

/// One push of the scheduled hand, as a scenario's `[[push]]`.
#[derive(Debug, Clone, Copy, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct HandPush {
    pub start: f64,
    pub end: f64,
    pub force: [f64; 2],
    #[serde(default)]
    pub ramp: f64,
}

fn eight() -> u32 {
    8
}
fn ten() -> f64 {
    10.0
}
fn millisecond() -> f64 {
    1e-3
}
fn reload() -> String {
    "reload".into()
}
fn yes() -> bool {
    true
}

/// One joint's encoders and drive.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct JointWiring {
    /// The motor encoder: its channel, counts per revolution of θ_M (after the gear, quadrature
    /// included) and the wiring's sign.
    pub motor_encoder: u32,
    pub motor_counts: f64,
    pub motor_sign: f64,
    /// The link encoder (q; joint 2's is relative to link 1).
    pub link_encoder: u32,
    pub link_counts: f64,
    pub link_sign: f64,
    pub output: u32,
    /// "current" or "voltage".
    pub amplifier: String,
    /// The amplifier's gain: A/V in current mode, V/V in voltage mode.
    pub amp_gain: f64,
    /// The motor's torque constant (N·m/A), gear ratio, gearbox efficiency; in voltage mode
    /// its resistance (Ω) and back-EMF constant (V·s/rad, at the motor shaft).
    pub k_t: f64,
    pub gear: f64,
    pub efficiency: f64,
    #[serde(default)]
    pub resistance: f64,
    #[serde(default)]
    pub k_m: f64,
    /// The torque's sign on the wire: a positive volt turns θ_M by this sign.
    #[serde(default = "one")]
    pub torque_sign: f64,
}

fn one() -> f64 {
    1.0
}

/// The force sensor's analog channels and their volts per newton of the in-plane force in the
/// sensor's frame (one row per channel: [V/N of Fx, V/N of Fy]).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct ForceWiring {
    pub channels: Vec<u32>,
    pub volts_per_newton: Vec<[f64; 2]>,
    /// The sensor's mounting angle on link 2 (rad).
    #[serde(default)]
    pub mounting: f64,
    /// Volts on each channel at zero force (what a tare removes).
    #[serde(default)]
    pub bias: Vec<f64>,
}

/// What `ctl state` answers.
#[derive(Debug, Clone, Serialize, Deserialize, Default)]
pub struct BoardState {
    pub open: bool,
    pub analog_out: Vec<f64>,
    pub digital_out: Vec<Option<bool>>,
    pub outputs_lines: Vec<u32>,
    pub amplifier_enabled: bool,
    pub torque: [f64; 2],
    pub watchdog_running: bool,
    pub watchdog_expired: bool,
    pub watchdog_timeout: f64,
    /// From the last reload to the expiry, as the board's clock measured it (s).
    pub expired_after: Option<f64>,
    pub steps: u64,
    pub q: [f64; 2],
    pub theta_m: [f64; 2],
    pub dq: [f64; 2],
    pub dtheta_m: [f64; 2],
    pub tip: [f64; 2],
    pub calls: u64,
}

struct Watchdog {
    timeout: Option<f64>,
    running: bool,
    expired: bool,
    last_reload: Instant,
    expired_after: Option<f64>,
    analog: BTreeMap<u32, f64>,
    /// t_digital_state: 0 low, 1 high, 2 tristate, 3 no change.
    digital: BTreeMap<u32, i32>,
}

struct Board {
    cfg: BoardConfig,
    plant: ReferencePlant,
    /// A hand's push on the tip (N, workspace), from the control line.
    hand: [f64; 2],
    /// The scheduled hand, and the step at which its clock started (the first enable).
    script: Push,
    armed_at: Option<u64>,
    open: bool,
    analog_out: Vec<f64>,
    /// Driven level of each output line; None: not an output, or tristate.
    digital_out: Vec<Option<bool>>,
    outputs: BTreeSet<u32>,
    estop: bool,
    /// Per encoder channel: its continuous count when the counts were set, and the value set.
    offsets: BTreeMap<u32, (f64, i64)>,
    /// Injected errors: call name → code, until cleared.
    fail: BTreeMap<String, i32>,
    wd: Watchdog,
    steps: u64,
    calls: u64,
    start: Instant,
    log: std::fs::File,
}

type Reply = Result<String, i32>;

impl Board {
    fn new(cfg: BoardConfig, log: std::fs::File) -> Result<Board, String> {
        let plant = ReferencePlant::new(PlantParams {
            theta_0: cfg.theta_0,
            wall: cfg.wall.then(Wall::default),
            ..PlantParams::default()
        })
        .map_err(|e| e.to_string())?;
        let now = Instant::now();
        Ok(Board {
            analog_out: vec![0.0; cfg.analog_outputs as usize],
            digital_out: vec![None; cfg.digital_lines as usize],
            script: Push {
                segments: cfg
                    .hand
                    .iter()
                    .map(|h| PushSegment {
                        start: h.start,
                        end: h.end,
                        force: h.force,
                        ramp: h.ramp,
                    })
                    .collect(),
            },
            armed_at: None,
            cfg,
            plant,
            hand: [0.0; 2],
            open: false,
            outputs: BTreeSet::new(),
            estop: false,
            offsets: BTreeMap::new(),
            fail: BTreeMap::new(),
            wd: Watchdog {
                timeout: None,
                running: false,
                expired: false,
                last_reload: now,
                expired_after: None,
                analog: BTreeMap::new(),
                digital: BTreeMap::new(),
            },
            steps: 0,
            calls: 0,
            start: now,
            log,
        })
    }

    fn us(&self) -> u128 {
        self.start.elapsed().as_micros()
    }

    fn event(&mut self, what: &str) {
        let line = format!("{} board {what}\n", self.us());
        let _ = self.log.write_all(line.as_bytes());
    }

    fn amplifier_enabled(&self) -> bool {
        let line = self.cfg.enable_line as usize;
        self.digital_out.get(line).copied().flatten() == Some(self.cfg.enable_active_high)
    }

    /// The torque after the gear on each joint from the outputs now (N·m).
    fn torque(&self) -> [f64; 2] {
        if !self.amplifier_enabled() {
            return [0.0; 2];
        }
        let dtheta_m = self.plant.state().dtheta_m;
        std::array::from_fn(|i| {
            let j = &self.cfg.joints[i];
            let r = self.cfg.output_range;
            let v = self.analog_out[j.output as usize].clamp(-r, r);
            let current = if j.amplifier == "voltage" {
                // The motor shaft turns N times θ̇_M; its back-EMF opposes the amplifier's volts.
                (j.amp_gain * v - j.k_m * j.gear * j.torque_sign * dtheta_m[i]) / j.resistance
            } else {
                j.amp_gain * v
            };
            j.torque_sign * j.efficiency * j.gear * j.k_t * current
        })
    }

    /// The force of every hand on the tip now: the control line's and the scheduled one's.
    fn hands(&self) -> [f64; 2] {
        let t = self.armed_at.map_or(f64::NEG_INFINITY, |k| {
            (self.steps - k) as f64 * self.cfg.period
        });
        let f = self.script.at(t).0;
        [self.hand[0] + f[0], self.hand[1] + f[1]]
    }

    fn step(&mut self) {
        if self.armed_at.is_none() && self.amplifier_enabled() {
            self.armed_at = Some(self.steps);
        }
        let u = self.torque();
        self.plant.step(u, self.hands(), self.cfg.period);
        self.steps += 1;
    }

    /// The continuous count of an encoder channel at the arm's state now, before the offset.
    fn raw_counts(&self, ch: u32) -> Option<f64> {
        let s = self.plant.state();
        self.cfg.joints.iter().enumerate().find_map(|(i, j)| {
            let turn = std::f64::consts::TAU;
            if j.motor_encoder == ch {
                Some(j.motor_sign * s.theta_m[i] * j.motor_counts / turn)
            } else if j.link_encoder == ch {
                Some(j.link_sign * s.q[i] * j.link_counts / turn)
            } else {
                None
            }
        })
    }

    /// The counter: the edges passed since the counts were set, plus the value set. The pose
    /// where they were set sits in the middle of its count (a real arm's pose is anywhere within
    /// it, and the middle is its mean: the sensor model's rounding about the calibrated pose,
    /// src/plant/sensor.rs), so that the counter reads ⌊raw − raw_set + ½⌋ + set.
    fn counts(&self, ch: u32) -> i64 {
        let raw = self.raw_counts(ch).unwrap_or(0.0);
        let (at_set, set) = self.offsets.get(&ch).copied().unwrap_or((0.0, 0));
        (raw - at_set + 0.5).floor() as i64 + set
    }

    /// The sensor's volts on one analog input channel.
    fn volts(&self, ch: u32) -> f64 {
        let f = &self.cfg.force;
        let Some(k) = f.channels.iter().position(|c| *c == ch) else {
            return 0.0;
        };
        let s = self.plant.state();
        let fb = self.plant.sensor_force(self.hands());
        // Base frame to the sensor's: rotate by −(θ1 + θ2 + mounting).
        let a = s.q[0] + s.q[1] + f.mounting;
        let (sn, cs) = a.sin_cos();
        let fs = [cs * fb[0] + sn * fb[1], -sn * fb[0] + cs * fb[1]];
        let g = f.volts_per_newton[k];
        g[0] * fs[0] + g[1] * fs[1] + f.bias.get(k).copied().unwrap_or(0.0)
    }

    fn expire(&mut self) {
        self.wd.expired = true;
        self.wd.running = false;
        let after = self.wd.last_reload.elapsed().as_secs_f64();
        self.wd.expired_after = Some(after);
        let analog: Vec<(u32, f64)> = self.wd.analog.iter().map(|(c, v)| (*c, *v)).collect();
        for (c, v) in analog {
            self.analog_out[c as usize] = v;
        }
        let digital: Vec<(u32, i32)> = self.wd.digital.iter().map(|(c, s)| (*c, *s)).collect();
        for (c, s) in digital {
            match s {
                0 => self.digital_out[c as usize] = Some(false),
                1 => self.digital_out[c as usize] = Some(true),
                2 => self.digital_out[c as usize] = None,
                _ => {}
            }
        }
        let msg = format!(
            "watchdog expired {:.0} us after the last reload (timeout {:.0} us): analog {:?}, \
             digital {:?}, amplifier {}",
            after * 1e6,
            self.wd.timeout.unwrap_or(0.0) * 1e6,
            self.analog_out,
            self.digital_out,
            if self.amplifier_enabled() {
                "ENABLED"
            } else {
                "disabled"
            }
        );
        self.event(&msg);
    }

    fn state(&self) -> BoardState {
        let s = self.plant.state();
        BoardState {
            open: self.open,
            analog_out: self.analog_out.clone(),
            digital_out: self.digital_out.clone(),
            outputs_lines: self.outputs.iter().copied().collect(),
            amplifier_enabled: self.amplifier_enabled(),
            torque: self.torque(),
            watchdog_running: self.wd.running,
            watchdog_expired: self.wd.expired,
            watchdog_timeout: self.wd.timeout.unwrap_or(0.0),
            expired_after: self.wd.expired_after,
            steps: self.steps,
            q: s.q,
            theta_m: s.theta_m,
            dq: s.qd,
            dtheta_m: s.dtheta_m,
            tip: self.plant.tip(),
            calls: self.calls,
        }
    }

    fn check(&self, name: &str, kind: &str, chans: &[u32]) -> Result<(), i32> {
        if let Some(c) = self.fail.get(name) {
            return Err(*c);
        }
        if !self.open {
            return Err(code::INVALID_CARD);
        }
        let n = match kind {
            "encoder" => self.cfg.encoders,
            "analog_in" => self.cfg.analog_inputs,
            "analog_out" => self.cfg.analog_outputs,
            _ => self.cfg.digital_lines,
        };
        if chans.iter().any(|c| *c >= n) {
            return Err(code::CHANNEL);
        }
        Ok(())
    }

    fn writable(&self) -> Result<(), i32> {
        if self.wd.expired {
            Err(code::WATCHDOG_EXPIRED)
        } else {
            Ok(())
        }
    }

    /// Answers one request line of the card's API.
    fn call(&mut self, name: &str, args: &[&str]) -> Reply {
        let arg = |i: usize| args.get(i).copied().ok_or(code::PROTOCOL);
        match name {
            "open" => {
                if let Some(c) = self.fail.get("open") {
                    return Err(*c);
                }
                if arg(0)? != self.cfg.card_type || arg(1)? != self.cfg.card_identifier {
                    return Err(code::CARD_NOT_FOUND);
                }
                self.open = true;
                Ok(String::new())
            }
            "close" => {
                self.open = false;
                Ok(String::new())
            }
            "read_encoder" => {
                let ch = uints(arg(0)?)?;
                self.check(name, "encoder", &ch)?;
                if self.cfg.pace == "read" {
                    self.step();
                }
                Ok(join(ch.iter().map(|c| self.counts(*c).to_string())))
            }
            "read_analog" => {
                let ch = uints(arg(0)?)?;
                self.check(name, "analog_in", &ch)?;
                Ok(join(ch.iter().map(|c| format!("{:e}", self.volts(*c)))))
            }
            "read_digital" => {
                let ch = uints(arg(0)?)?;
                self.check(name, "digital", &ch)?;
                Ok(join(ch.iter().map(|c| {
                    let level = if Some(*c) == self.cfg.estop_line {
                        self.estop == self.cfg.estop_engaged_high
                    } else {
                        self.digital_out[*c as usize].unwrap_or(false)
                    };
                    u8::from(level).to_string()
                })))
            }
            "write_analog" => {
                let ch = uints(arg(0)?)?;
                let v = doubles(arg(1)?)?;
                self.check(name, "analog_out", &ch)?;
                same_len(&ch, &v)?;
                self.writable()?;
                for (c, v) in ch.iter().zip(v) {
                    self.analog_out[*c as usize] = v;
                }
                Ok(String::new())
            }
            "write_digital" => {
                let ch = uints(arg(0)?)?;
                let v = doubles(arg(1)?)?;
                self.check(name, "digital", &ch)?;
                same_len(&ch, &v)?;
                self.writable()?;
                if ch.iter().any(|c| !self.outputs.contains(c)) {
                    return Err(code::NOT_OUTPUT);
                }
                for (c, v) in ch.iter().zip(v) {
                    self.digital_out[*c as usize] = Some(v != 0.0);
                }
                Ok(String::new())
            }
            "set_encoder_counts" => {
                let ch = uints(arg(0)?)?;
                let v = doubles(arg(1)?)?;
                self.check(name, "encoder", &ch)?;
                same_len(&ch, &v)?;
                for (c, v) in ch.iter().zip(v) {
                    let raw = self.raw_counts(*c).unwrap_or(0.0);
                    self.offsets.insert(*c, (raw, v as i64));
                }
                Ok(String::new())
            }
            "set_digital_directions" => {
                let inputs = uints(arg(0)?)?;
                let outputs = uints(arg(1)?)?;
                let all: Vec<u32> = inputs.iter().chain(&outputs).copied().collect();
                self.check(name, "digital", &all)?;
                self.writable()?;
                for c in inputs {
                    self.outputs.remove(&c);
                    self.digital_out[c as usize] = None;
                }
                for c in outputs {
                    if self.outputs.insert(c) {
                        self.digital_out[c as usize] = Some(false);
                    }
                }
                Ok(String::new())
            }
            "watchdog_set_analog_expiration_state" => {
                let ch = uints(arg(0)?)?;
                let v = doubles(arg(1)?)?;
                self.check(name, "analog_out", &ch)?;
                same_len(&ch, &v)?;
                for (c, v) in ch.iter().zip(v) {
                    self.wd.analog.insert(*c, v);
                }
                Ok(String::new())
            }
            "watchdog_set_digital_expiration_state" => {
                let ch = uints(arg(0)?)?;
                let v = doubles(arg(1)?)?;
                self.check(name, "digital", &ch)?;
                same_len(&ch, &v)?;
                if v.iter().any(|s| !(0.0..=3.0).contains(s)) {
                    return Err(code::INVALID_ARGUMENT);
                }
                for (c, v) in ch.iter().zip(v) {
                    self.wd.digital.insert(*c, v as i32);
                }
                Ok(String::new())
            }
            "watchdog_start" => {
                let t: f64 = arg(0)?.parse().map_err(|_| code::PROTOCOL)?;
                self.check(name, "", &[])?;
                if !(1e-4..=10.0).contains(&t) {
                    return Err(code::WATCHDOG_TIMEOUT);
                }
                self.writable()?;
                self.wd.timeout = Some(t);
                self.wd.running = true;
                self.wd.last_reload = Instant::now();
                Ok(String::new())
            }
            "watchdog_reload" => {
                self.check(name, "", &[])?;
                if self.wd.expired {
                    return Err(0);
                }
                if self.wd.running {
                    self.wd.last_reload = Instant::now();
                }
                if self.cfg.pace != "read" {
                    self.step();
                }
                Err(1)
            }
            "watchdog_stop" => {
                self.check(name, "", &[])?;
                self.wd.running = false;
                Ok(String::new())
            }
            "watchdog_clear" => {
                self.check(name, "", &[])?;
                self.wd.expired = false;
                self.wd.running = false;
                self.wd.expired_after = None;
                Ok(String::new())
            }
            "watchdog_is_expired" => {
                self.check(name, "", &[])?;
                Err(i32::from(self.wd.expired))
            }
            _ => Err(code::PROTOCOL),
        }
    }

    /// A control line of the tests (`ctl ...`); never part of the card's API.
    fn control(&mut self, args: &[&str]) -> Reply {
        let num = |i: usize| -> Result<f64, i32> {
            args.get(i)
                .and_then(|s| s.parse().ok())
                .ok_or(code::PROTOCOL)
        };
        match args.first().copied() {
            Some("state") => serde_json::to_string(&self.state()).map_err(|_| code::PROTOCOL),
            Some("hand") => {
                self.hand = [num(1)?, num(2)?];
                Ok(String::new())
            }
            Some("estop") => {
                self.estop = num(1)? != 0.0;
                Ok(String::new())
            }
            Some("fail") => {
                let call = args.get(1).ok_or(code::PROTOCOL)?.to_string();
                let c = num(2)? as i32;
                if c == 0 {
                    self.fail.remove(&call);
                } else {
                    self.fail.insert(call, c);
                }
                Ok(String::new())
            }
            _ => Err(code::PROTOCOL),
        }
    }
}

fn uints(s: &str) -> Result<Vec<u32>, i32> {
    if s == "-" {
        return Ok(Vec::new());
    }
    s.split(',')
        .map(|x| x.parse().map_err(|_| code::PROTOCOL))
        .collect()
}

fn doubles(s: &str) -> Result<Vec<f64>, i32> {
    if s == "-" {
        return Ok(Vec::new());
    }
    s.split(',')
        .map(|x| x.parse().map_err(|_| code::PROTOCOL))
        .collect()
}

fn same_len<A, B>(a: &[A], b: &[B]) -> Result<(), i32> {
    if a.len() == b.len() {
        Ok(())
    } else {
        Err(code::INVALID_ARGUMENT)
    }
}

fn join(it: impl Iterator<Item = String>) -> String {
    it.collect::<Vec<_>>().join(" ")
}

struct Shared {
    board: Mutex<Board>,
    /// Woken at every reload, start and stop, so that the watchdog's wait starts anew.
    changed: Condvar,
}

/// The board's threads run at SCHED_FIFO where the host grants it, as a card's firmware runs
/// beside the host rather than under its scheduler: on a loaded machine a board at normal
/// priority answers late, and the driver's ticks (which wait for each answer) with it, so that
/// the tests would measure the host's load instead of the backend. Below the driver's loop,
/// which blocks in each call anyway.
const BOARD_PRIORITY: i32 = 45;

/// The card's watchdog on the board's own clock: it expires at last reload + timeout whether or
/// not anyone is connected.
fn watchdog(shared: Arc<Shared>) {
    flexjoint::hil::os::try_realtime(BOARD_PRIORITY);
    let mut b = shared.board.lock().unwrap();
    loop {
        let due = match (b.wd.running, b.wd.timeout) {
            (true, Some(t)) => Some(b.wd.last_reload + Duration::from_secs_f64(t)),
            _ => None,
        };
        match due {
            None => b = shared.changed.wait(b).unwrap(),
            Some(due) => {
                let now = Instant::now();
                if now >= due {
                    b.expire();
                } else {
                    b = shared.changed.wait_timeout(b, due - now).unwrap().0;
                }
            }
        }
    }
}

fn serve(shared: Arc<Shared>, stream: UnixStream, client: u64) {
    let realtime = flexjoint::hil::os::try_realtime(BOARD_PRIORITY);
    shared.board.lock().unwrap().event(&format!(
        "client {client} connected (board thread SCHED_FIFO {})",
        if realtime { "granted" } else { "refused" }
    ));
    let mut out = match stream.try_clone() {
        Ok(s) => s,
        Err(_) => return,
    };
    for line in BufReader::new(stream).lines() {
        let Ok(line) = line else { break };
        let words: Vec<&str> = line.split_whitespace().collect();
        let Some((name, args)) = words.split_first() else {
            continue;
        };
        let mut b = shared.board.lock().unwrap();
        let reply = if *name == "ctl" {
            b.control(args)
        } else {
            b.calls += 1;
            b.call(name, args)
        };
        // Ok: the call succeeded (0) with values; Err: its result alone (an error code, or the
        // 1/0 of reload and is_expired).
        let answer = match reply {
            Ok(v) if v.is_empty() => "0".to_owned(),
            Ok(v) => format!("0 {v}"),
            Err(c) => c.to_string(),
        };
        if *name != "ctl" {
            let entry = format!("{} {client} {line} -> {answer}\n", b.us());
            let _ = b.log.write_all(entry.as_bytes());
        }
        if matches!(
            *name,
            "watchdog_reload" | "watchdog_start" | "watchdog_stop"
        ) {
            shared.changed.notify_all();
        }
        drop(b);
        if out.write_all(format!("{answer}\n").as_bytes()).is_err() {
            break;
        }
    }
    let mut b = shared.board.lock().unwrap();
    b.event(&format!("client {client} gone"));
}

fn main() {
    if let Err(e) = run() {
        eprintln!("standin board: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), String> {
    let mut config = None;
    let mut socket = None;
    let mut log = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} takes a value"));
        match a.as_str() {
            "--config" => config = Some(PathBuf::from(value()?)),
            "--socket" => socket = Some(PathBuf::from(value()?)),
            "--log" => log = Some(PathBuf::from(value()?)),
            other => return Err(format!("unknown argument {other}")),
        }
    }
    let usage = "usage: standin_board --config BOARD.toml --socket PATH --log PATH";
    let (config, socket, log) = match (config, socket, log) {
        (Some(c), Some(s), Some(l)) => (c, s, l),
        _ => return Err(usage.into()),
    };
    let text = std::fs::read_to_string(&config)
        .map_err(|e| format!("cannot read {}: {e}", config.display()))?;
    let cfg: BoardConfig =
        toml::from_str(&text).map_err(|e| format!("{}: {e}", config.display()))?;
    let log =
        std::fs::File::create(&log).map_err(|e| format!("cannot write {}: {e}", log.display()))?;
    let _ = std::fs::remove_file(&socket);
    let listener = UnixListener::bind(&socket)
        .map_err(|e| format!("cannot listen on {}: {e}", socket.display()))?;
    let shared = Arc::new(Shared {
        board: Mutex::new(Board::new(cfg, log)?),
        changed: Condvar::new(),
    });
    let s = shared.clone();
    std::thread::spawn(move || watchdog(s));
    // The board ends with its stdin (the test that started it), so that none outlives its test.
    std::thread::spawn(|| {
        let _ = std::io::copy(&mut std::io::stdin(), &mut std::io::sink());
        std::process::exit(0);
    });
    println!("standin board: listening on {}", socket.display());
    let _ = std::io::stdout().flush();
    for (client, stream) in listener.incoming().enumerate() {
        let Ok(stream) = stream else { continue };
        let s = shared.clone();
        std::thread::spawn(move || serve(s, stream, client as u64));
    }
    Ok(())
}
