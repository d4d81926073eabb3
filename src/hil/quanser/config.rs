//! The robot file (TOML): which card, which channel carries what, and every conversion between
//! the card's units (counts, volts) and the arm's (rad, rad/s, N, N·m) that the Quanser backend
//! makes. `robots/quanser-2dsfj.toml` is the commented example, docs/robot-setup.md the guide.
//!
//! The conversions, each a function here and tested against the file's numbers:
//!
//! - angle from counts: θ = s·2π·c / (n·g), with s the encoder's sign, n its quadrature counts
//!   per revolution of the shaft it sits on, g the gear ratio if it sits on the motor shaft
//!   (before the gear) and 1 otherwise; the counts set at start-up are round(s·θ₀·n·g / 2π),
//!   θ₀ the joint's calibration angle (docs/control-law.md's conventions: q₂ relative to link 1,
//!   motor angles after the gear);
//! - velocity: the difference of two angles over the time between their reads, through a
//!   first-order low-pass of the file's bandwidth (none at 0);
//! - force: F_s = C·(V − V₀) in the sensor's frame (C the calibration matrix's F_x and F_y rows,
//!   V₀ the tare), and F = R(q₁ + q₂ + α)·F_s in the base frame (α the mounting angle, R the
//!   planar rotation), the force acting on the robot;
//! - torque to the amplifier's command: τ clipped to ± the drive's limit, the motor current
//!   i = τ / (K_t·N·η); in current mode V = i / G (G in A/V); in voltage mode
//!   V = (R·i + K_b·N·θ̇_M) / G (G in V/V, θ̇_M the motor velocity after the gear); then the sign,
//!   and the output's range.

use crate::model::ArmParams;
use serde::Deserialize;
use std::f64::consts::TAU;
use std::path::{Path, PathBuf};

/// The HIL library's standard place (the Quanser HIL SDK for Linux installs it there; Quanser's
/// own examples link with `-L/opt/quanser/hil_sdk/lib -lhil -lquanser_common`).
pub const DEFAULT_LIBRARY: &str = "/opt/quanser/hil_sdk/lib/libhil.so";
/// The library of the SDK's error messages (`msg_get_error_messageA`), beside it.
pub const DEFAULT_MESSAGES_LIBRARY: &str = "/opt/quanser/hil_sdk/lib/libquanser_common.so";
/// The environment variable that overrides the HIL library's path (the tests' stand-in board).
pub const LIBRARY_ENV: &str = "FLEXJOINT_HIL_LIBRARY";

/// A robot file, as read.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotFile {
    /// What the driver calls the robot.
    #[serde(default = "default_name")]
    pub name: String,
    pub card: CardConfig,
    /// The arm's geometry, for the tip position the driver reports.
    #[serde(default)]
    pub arm: ArmConfig,
    /// Joint 1 (shoulder), then joint 2 (elbow): `[[joint]]` twice.
    pub joint: Vec<Joint>,
    pub amplifier: Amplifier,
    /// The force sensor; without one the driver reports zero force.
    pub force: Option<ForceSensor>,
    #[serde(default)]
    pub velocity: Velocity,
}

fn default_name() -> String {
    "Quanser robot".into()
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CardConfig {
    /// The HIL API's card type: "q8_usb", "q8", "qpid_e", ...
    #[serde(rename = "type")]
    pub card_type: String,
    /// Which card of that type: "0" for the first.
    #[serde(default = "default_identifier")]
    pub identifier: String,
    /// The HIL library (default [`DEFAULT_LIBRARY`]; the environment's [`LIBRARY_ENV`] wins).
    pub library: Option<PathBuf>,
    /// The messages library (default [`DEFAULT_MESSAGES_LIBRARY`]), used when the HIL library
    /// does not export `msg_get_error_messageA` itself.
    pub messages_library: Option<PathBuf>,
    /// The card's watchdog timeout, in driver periods.
    #[serde(default = "default_watchdog_periods")]
    pub watchdog_periods: u32,
}

fn default_identifier() -> String {
    "0".into()
}
fn default_watchdog_periods() -> u32 {
    5
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmConfig {
    /// Link lengths (m).
    #[serde(default = "default_lengths")]
    pub l: [f64; 2],
}

fn default_lengths() -> [f64; 2] {
    ArmParams::default().l
}

impl Default for ArmConfig {
    fn default() -> Self {
        ArmConfig {
            l: default_lengths(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Joint {
    #[serde(default)]
    pub name: String,
    /// Motor revolutions per output revolution, N.
    pub gear_ratio: f64,
    /// The joint's angle in the pose the arm is in at start-up, springs relaxed (rad): both
    /// encoders are set to it (q₂ relative to link 1).
    pub calibration: f64,
    pub motor_encoder: MotorEncoder,
    pub link_encoder: LinkEncoder,
    pub drive: Drive,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorEncoder {
    pub channel: u32,
    /// Quadrature counts per revolution of the shaft it sits on (lines × 4).
    pub counts_per_rev: f64,
    /// +1 or −1: −1 when the counts fall as the joint turns positive.
    pub sign: f64,
    /// It sits after the gear (on the output) rather than on the motor shaft.
    #[serde(default)]
    pub after_gear: bool,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LinkEncoder {
    pub channel: u32,
    /// Quadrature counts per revolution of the link (lines × 4).
    pub counts_per_rev: f64,
    pub sign: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The amplifier sets the motor current (torque = K_t·N·η·i).
    Current,
    /// The amplifier sets the motor voltage (V = R·i + K_b·N·θ̇_M).
    Voltage,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Drive {
    /// The analog output that commands the amplifier.
    pub channel: u32,
    pub mode: Mode,
    /// +1 or −1: −1 when a positive command turns the joint negative.
    pub sign: f64,
    /// The amplifier's gain: A per V of command (current mode), V per V (voltage mode).
    pub gain: f64,
    /// Motor torque constant K_t (N·m/A).
    pub torque_constant: f64,
    /// Gearbox efficiency η (0 to 1].
    #[serde(default = "one")]
    pub efficiency: f64,
    /// Armature resistance R (Ω), voltage mode only.
    pub resistance: Option<f64>,
    /// Back-EMF constant K_b (V·s/rad at the motor shaft), voltage mode only.
    pub back_emf: Option<f64>,
    /// The analog output's range (V): [minimum, maximum].
    pub output_range: [f64; 2],
    /// The drive's torque limit after the gear (N·m): the backend clips to it.
    pub torque_limit: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Level {
    Low,
    High,
}

impl Level {
    pub fn is_high(self) -> bool {
        self == Level::High
    }
}

/// The amplifier-enable line's state when the card's watchdog expires.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Expiration {
    Low,
    High,
    /// High impedance: the amplifier's own pull resistor decides (the Q8 family's only choice
    /// when the analog outputs expire to 0 V, hil.h).
    Tristate,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Amplifier {
    /// The digital output that enables both amplifiers.
    pub enable_line: u32,
    /// The level that enables them.
    pub enable_level: Level,
    /// The line's state when the card's watchdog expires: one that disables them.
    pub expiration_state: Expiration,
    /// The digital input of the hardware e-stop chain, if one is wired.
    pub estop_line: Option<u32>,
    /// The level of that input that means "e-stop engaged".
    pub estop_level: Option<Level>,
}

/// The most analog inputs a force sensor has (a six-axis sensor's six gauges).
pub const MAX_FORCE_CHANNELS: usize = 6;

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ForceSensor {
    /// The analog inputs of the sensor's amplifier, in the calibration matrix's column order.
    pub channels: Vec<u32>,
    /// The calibration matrix's rows for F_x and F_y in the sensor's frame (N per V): two rows,
    /// one column per channel.
    pub matrix: Vec<Vec<f64>>,
    /// The angle of the sensor's x axis from link 2's axis (rad).
    #[serde(default)]
    pub mounting_angle: f64,
    /// The tare is the mean of this many readings: at start-up, and the last ones before each
    /// arming.
    #[serde(default = "default_tare_samples")]
    pub tare_samples: usize,
}

fn default_tare_samples() -> usize {
    100
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct Velocity {
    /// The low-pass on the encoders' differences (Hz); 0: none.
    #[serde(default)]
    pub bandwidth: f64,
}

/// A refused robot file: which field, and why.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{path}: {field}: {why}")]
pub struct ConfigError {
    pub path: String,
    pub field: String,
    pub why: String,
}

/// Each check names its field: `check(ok, "joint[1].gear_ratio", "must be positive")`.
struct Checker<'a> {
    path: &'a str,
}

impl Checker<'_> {
    fn fail(&self, field: impl Into<String>, why: impl Into<String>) -> ConfigError {
        ConfigError {
            path: self.path.to_owned(),
            field: field.into(),
            why: why.into(),
        }
    }
    fn positive(&self, field: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() && v > 0.0 {
            Ok(())
        } else {
            Err(self.fail(field, format!("must be positive and finite (got {v})")))
        }
    }
    fn finite(&self, field: &str, v: f64) -> Result<(), ConfigError> {
        if v.is_finite() {
            Ok(())
        } else {
            Err(self.fail(field, format!("must be finite (got {v})")))
        }
    }
    fn sign(&self, field: &str, v: f64) -> Result<(), ConfigError> {
        if v == 1.0 || v == -1.0 {
            Ok(())
        } else {
            Err(self.fail(field, format!("must be 1 or -1 (got {v})")))
        }
    }
    fn distinct(&self, what: &str, chans: &[(String, u32)]) -> Result<(), ConfigError> {
        for (i, (a, ca)) in chans.iter().enumerate() {
            if let Some((b, _)) = chans[..i].iter().find(|(_, cb)| cb == ca) {
                return Err(self.fail(
                    a.as_str(),
                    format!("{what} {ca} is already {b}: each needs its own"),
                ));
            }
        }
        Ok(())
    }
}

/// The largest robot file read (a real one is a few kilobytes).
const MAX_FILE_LEN: u64 = 1 << 20;

impl RobotFile {
    /// Reads and validates a robot file; the error names the file and the field.
    pub fn load(path: &Path) -> Result<RobotFile, ConfigError> {
        let shown = path.display().to_string();
        let fail = |why: String| ConfigError {
            path: shown.clone(),
            field: "(file)".into(),
            why,
        };
        // A device or a FIFO named by mistake would block the driver's start, and a huge file
        // is not a robot file: both are refused before anything is read.
        let meta = std::fs::metadata(path).map_err(|e| fail(format!("cannot read it: {e}")))?;
        if !meta.is_file() {
            return Err(fail(
                "not a regular file: name the robot's .toml file".into(),
            ));
        }
        if meta.len() > MAX_FILE_LEN {
            return Err(fail(format!(
                "{} bytes, more than a robot file's {MAX_FILE_LEN}: is this the right file?",
                meta.len()
            )));
        }
        let text =
            std::fs::read_to_string(path).map_err(|e| fail(format!("cannot read it: {e}")))?;
        Self::parse(&text, &shown)
    }

    /// Parses and validates the text of a robot file (`path` names it in errors).
    pub fn parse(text: &str, path: &str) -> Result<RobotFile, ConfigError> {
        let file: RobotFile = toml::from_str(text).map_err(|e| ConfigError {
            path: path.to_owned(),
            field: "(syntax)".into(),
            why: e.to_string().trim().to_owned(),
        })?;
        file.validate(path)?;
        Ok(file)
    }

    /// Every rule a robot file must meet; the first broken one is the error.
    pub fn validate(&self, path: &str) -> Result<(), ConfigError> {
        let c = Checker { path };
        if self.card.card_type.trim().is_empty() {
            return Err(c.fail("card.type", "must name the card type, e.g. \"q8_usb\""));
        }
        if self.card.identifier.trim().is_empty() {
            return Err(c.fail(
                "card.identifier",
                "must not be empty (\"0\": the first card)",
            ));
        }
        if !(2..=1000).contains(&self.card.watchdog_periods) {
            return Err(c.fail(
                "card.watchdog_periods",
                format!(
                    "must be 2 to 1000 periods (got {}): one period leaves no margin for a late \
                     tick, and a long timeout lets the motors run on after the host stops",
                    self.card.watchdog_periods
                ),
            ));
        }
        for (i, l) in self.arm.l.iter().enumerate() {
            c.positive(&format!("arm.l[{}]", i + 1), *l)?;
        }
        if self.joint.len() != 2 {
            return Err(c.fail(
                "joint",
                format!(
                    "needs exactly two [[joint]] tables, shoulder then elbow (got {})",
                    self.joint.len()
                ),
            ));
        }
        let mut encoders = Vec::new();
        let mut outputs = Vec::new();
        for (i, j) in self.joint.iter().enumerate() {
            let f = |name: &str| format!("joint[{}].{name}", i + 1);
            c.positive(&f("gear_ratio"), j.gear_ratio)?;
            c.finite(&f("calibration"), j.calibration)?;
            let m = &j.motor_encoder;
            c.positive(&f("motor_encoder.counts_per_rev"), m.counts_per_rev)?;
            c.sign(&f("motor_encoder.sign"), m.sign)?;
            let l = &j.link_encoder;
            c.positive(&f("link_encoder.counts_per_rev"), l.counts_per_rev)?;
            c.sign(&f("link_encoder.sign"), l.sign)?;
            for (field, counts) in [
                ("motor_encoder", j.motor_start_counts()),
                ("link_encoder", j.link_start_counts()),
            ] {
                if counts.is_none() {
                    return Err(c.fail(
                        f(field),
                        "the calibration angle's counts do not fit the card's 32-bit counter",
                    ));
                }
            }
            encoders.push((f("motor_encoder.channel"), m.channel));
            encoders.push((f("link_encoder.channel"), l.channel));
            let d = &j.drive;
            c.sign(&f("drive.sign"), d.sign)?;
            c.positive(&f("drive.gain"), d.gain)?;
            c.positive(&f("drive.torque_constant"), d.torque_constant)?;
            c.positive(&f("drive.torque_limit"), d.torque_limit)?;
            if !(d.efficiency.is_finite() && d.efficiency > 0.0 && d.efficiency <= 1.0) {
                return Err(c.fail(
                    f("drive.efficiency"),
                    format!("must be in (0, 1] (got {})", d.efficiency),
                ));
            }
            let [lo, hi] = d.output_range;
            if !(lo.is_finite() && hi.is_finite() && lo < 0.0 && hi > 0.0) {
                return Err(c.fail(
                    f("drive.output_range"),
                    format!(
                        "must be [minimum, maximum] with minimum < 0 < maximum, finite (got \
                         [{lo}, {hi}]): zero torque must be a command the output can give"
                    ),
                ));
            }
            match d.mode {
                Mode::Current => {
                    for (name, v) in [("resistance", d.resistance), ("back_emf", d.back_emf)] {
                        if v.is_some() {
                            return Err(c.fail(
                                f(&format!("drive.{name}")),
                                "is for mode = \"voltage\"; a current amplifier needs none",
                            ));
                        }
                    }
                }
                Mode::Voltage => {
                    let Some(r) = d.resistance else {
                        return Err(c.fail(
                            f("drive.resistance"),
                            "is missing: mode = \"voltage\" needs the armature resistance (Ω)",
                        ));
                    };
                    c.positive(&f("drive.resistance"), r)?;
                    let Some(kb) = d.back_emf else {
                        return Err(c.fail(
                            f("drive.back_emf"),
                            "is missing: mode = \"voltage\" needs the back-EMF constant (V·s/rad)",
                        ));
                    };
                    if !(kb.is_finite() && kb >= 0.0) {
                        return Err(c.fail(
                            f("drive.back_emf"),
                            format!("must be finite and not negative (got {kb})"),
                        ));
                    }
                }
            }
            outputs.push((f("drive.channel"), d.channel));
        }
        c.distinct("encoder channel", &encoders)?;
        c.distinct("analog output", &outputs)?;
        let a = &self.amplifier;
        let disables = !matches!(
            (a.expiration_state, a.enable_level),
            (Expiration::High, Level::High) | (Expiration::Low, Level::Low)
        );
        if !disables {
            return Err(c.fail(
                "amplifier.expiration_state",
                "is the enabling level: when the card's watchdog expires the amplifiers must be \
                 disabled",
            ));
        }
        match (a.estop_line, a.estop_level) {
            (Some(line), Some(_)) if line == a.enable_line => {
                return Err(c.fail(
                    "amplifier.estop_line",
                    format!("{line} is already amplifier.enable_line"),
                ))
            }
            (Some(_), None) => {
                return Err(c.fail(
                    "amplifier.estop_level",
                    "is missing: give the input's level that means \"e-stop engaged\"",
                ))
            }
            (None, Some(_)) => {
                return Err(c.fail("amplifier.estop_level", "is given without estop_line"))
            }
            _ => {}
        }
        if let Some(fs) = &self.force {
            if fs.channels.is_empty() || fs.channels.len() > MAX_FORCE_CHANNELS {
                return Err(c.fail(
                    "force.channels",
                    format!(
                        "must list 1 to {MAX_FORCE_CHANNELS} analog inputs (got {})",
                        fs.channels.len()
                    ),
                ));
            }
            let named: Vec<(String, u32)> = fs
                .channels
                .iter()
                .enumerate()
                .map(|(i, &ch)| (format!("force.channels[{}]", i + 1), ch))
                .collect();
            c.distinct("analog input", &named)?;
            if fs.matrix.len() != 2 {
                return Err(c.fail(
                    "force.matrix",
                    format!(
                        "must have two rows, F_x and F_y of the sensor's frame (got {})",
                        fs.matrix.len()
                    ),
                ));
            }
            for (r, row) in fs.matrix.iter().enumerate() {
                let field = format!("force.matrix[{}]", r + 1);
                if row.len() != fs.channels.len() {
                    return Err(c.fail(
                        field,
                        format!(
                            "has {} columns for {} channels: one per channel",
                            row.len(),
                            fs.channels.len()
                        ),
                    ));
                }
                for (k, v) in row.iter().enumerate() {
                    c.finite(&format!("{field}[{}]", k + 1), *v)?;
                }
            }
            c.finite("force.mounting_angle", fs.mounting_angle)?;
            if !(1..=10_000).contains(&fs.tare_samples) {
                return Err(c.fail(
                    "force.tare_samples",
                    format!("must be 1 to 10000 (got {})", fs.tare_samples),
                ));
            }
        }
        let bw = self.velocity.bandwidth;
        if !(bw.is_finite() && bw >= 0.0) {
            return Err(c.fail(
                "velocity.bandwidth",
                format!("must be finite and not negative (got {bw}); 0 for none"),
            ));
        }
        Ok(())
    }

    /// The HIL library to load: the environment's override, the file's, or the standard place.
    pub fn library(&self) -> PathBuf {
        match std::env::var_os(LIBRARY_ENV) {
            Some(p) if !p.is_empty() => PathBuf::from(p),
            _ => self
                .card
                .library
                .clone()
                .unwrap_or_else(|| PathBuf::from(DEFAULT_LIBRARY)),
        }
    }

    /// The messages library to try when the HIL library has no message function.
    pub fn messages_library(&self) -> PathBuf {
        self.card
            .messages_library
            .clone()
            .unwrap_or_else(|| PathBuf::from(DEFAULT_MESSAGES_LIBRARY))
    }

    /// The arm's parameters for the tip position: the file's link lengths, the rest the
    /// project's defaults (they do not enter the tip).
    pub fn arm_params(&self) -> ArmParams {
        ArmParams {
            l: self.arm.l,
            ..ArmParams::default()
        }
    }
}

/// The counts that mean `angle` on an encoder of `per_rad` counts per radian and `sign`, if
/// they fit the card's 32-bit counter.
fn counts_of(angle: f64, per_rad: f64, sign: f64) -> Option<i32> {
    let c = (sign * angle * per_rad).round();
    (c.is_finite() && c >= i32::MIN as f64 && c <= i32::MAX as f64).then_some(c as i32)
}

impl Joint {
    /// The motor encoder's counts per radian of the motor angle after the gear.
    fn motor_per_rad(&self) -> f64 {
        let g = if self.motor_encoder.after_gear {
            1.0
        } else {
            self.gear_ratio
        };
        self.motor_encoder.counts_per_rev * g / TAU
    }
    fn link_per_rad(&self) -> f64 {
        self.link_encoder.counts_per_rev / TAU
    }
    /// θ_M after the gear from the motor encoder's counts (rad).
    pub fn motor_angle(&self, counts: i32) -> f64 {
        self.motor_encoder.sign * counts as f64 / self.motor_per_rad()
    }
    /// q from the link encoder's counts (rad).
    pub fn link_angle(&self, counts: i32) -> f64 {
        self.link_encoder.sign * counts as f64 / self.link_per_rad()
    }
    /// The motor encoder's counts at start-up: the calibration angle's.
    pub fn motor_start_counts(&self) -> Option<i32> {
        counts_of(
            self.calibration,
            self.motor_per_rad(),
            self.motor_encoder.sign,
        )
    }
    pub fn link_start_counts(&self) -> Option<i32> {
        counts_of(
            self.calibration,
            self.link_per_rad(),
            self.link_encoder.sign,
        )
    }
}

impl Drive {
    /// The motor current for a torque after the gear, i = τ / (K_t·N·η) (A).
    pub fn current(&self, tau: f64, gear_ratio: f64) -> f64 {
        tau / (self.torque_constant * gear_ratio * self.efficiency)
    }

    /// The analog output's command (V) for torque `u` after the gear, at motor velocity
    /// `dtheta_m` after the gear: the torque clipped to the drive's limit, converted for the
    /// amplifier's mode, signed, and clipped to the output's range. Not finite in, 0 V out.
    pub fn command(&self, u: f64, dtheta_m: f64, gear_ratio: f64) -> f64 {
        if !u.is_finite() {
            return 0.0;
        }
        let tau = u.clamp(-self.torque_limit, self.torque_limit);
        let i = self.current(tau, gear_ratio);
        let v = match self.mode {
            Mode::Current => i / self.gain,
            Mode::Voltage => {
                let r = self.resistance.unwrap_or(0.0);
                let kb = self.back_emf.unwrap_or(0.0);
                // A velocity that is not finite adds no back-EMF term rather than poisoning
                // the command (the reading that gave it has latched a fault already).
                let w = if dtheta_m.is_finite() { dtheta_m } else { 0.0 };
                (r * i + kb * gear_ratio * w) / self.gain
            }
        };
        let [lo, hi] = self.output_range;
        (self.sign * v).clamp(lo, hi)
    }
}

impl ForceSensor {
    /// The force in the sensor's frame, F_s = C·(V − V₀) (N).
    pub fn sensor_force(&self, volts: &[f64], tare: &[f64]) -> [f64; 2] {
        let mut f = [0.0; 2];
        for (r, row) in self.matrix.iter().enumerate().take(2) {
            f[r] = row
                .iter()
                .zip(volts.iter().zip(tare))
                .map(|(c, (v, v0))| c * (v - v0))
                .sum();
        }
        f
    }

    /// The force on the robot in the base frame: F_s rotated by q₁ + q₂ + α (N).
    pub fn base_force(&self, volts: &[f64], tare: &[f64], q: [f64; 2]) -> [f64; 2] {
        let [fx, fy] = self.sensor_force(volts, tare);
        let (s, c) = (q[0] + q[1] + self.mounting_angle).sin_cos();
        [c * fx - s * fy, s * fx + c * fy]
    }
}

/// Velocities from successive angles: the difference over the time between the reads, through
/// a first-order low-pass.
#[derive(Debug, Clone, Copy)]
pub struct VelocityFilter {
    bandwidth: f64,
    last: Option<f64>,
    v: f64,
}

impl VelocityFilter {
    pub fn new(bandwidth: f64) -> Self {
        VelocityFilter {
            bandwidth,
            last: None,
            v: 0.0,
        }
    }
    /// The velocity after a new angle read `dt` seconds after the last one (0 on the first
    /// read, and the last velocity when no time has passed).
    pub fn update(&mut self, angle: f64, dt: f64) -> f64 {
        if let Some(last) = self.last {
            if dt > 0.0 {
                let raw = (angle - last) / dt;
                self.v = if self.bandwidth > 0.0 {
                    let a = 1.0 - (-TAU * self.bandwidth * dt).exp();
                    self.v + a * (raw - self.v)
                } else {
                    raw
                };
            }
        }
        self.last = Some(angle);
        self.v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const EXAMPLE: &str = include_str!("../../../robots/quanser-2dsfj.toml");

    fn example() -> RobotFile {
        RobotFile::parse(EXAMPLE, "robots/quanser-2dsfj.toml").expect("the shipped example")
    }

    /// The example with one line replaced (`from` must occur exactly once).
    fn edited(from: &str, to: &str) -> Result<RobotFile, ConfigError> {
        assert_eq!(
            EXAMPLE.matches(from).count(),
            1,
            "{from:?} once in the example"
        );
        RobotFile::parse(&EXAMPLE.replacen(from, to, 1), "edited.toml")
    }

    fn refused(from: &str, to: &str) -> ConfigError {
        match edited(from, to) {
            Ok(_) => panic!("{to:?} in place of {from:?} was accepted"),
            Err(e) => e,
        }
    }

    #[test]
    fn the_shipped_example_parses_and_validates() {
        let f = example();
        assert_eq!(f.joint.len(), 2);
        assert_eq!(f.card.card_type, "q8_usb");
        assert!(f.force.is_some());
        // Every channel distinct, the watchdog a few periods.
        assert!((2..=20).contains(&f.card.watchdog_periods));
    }

    #[test]
    fn counts_convert_to_radians_exactly_for_both_signs() {
        let mut j = example().joint[0].clone();
        j.gear_ratio = 100.0;
        j.motor_encoder = MotorEncoder {
            channel: 0,
            counts_per_rev: 4096.0,
            sign: 1.0,
            after_gear: false,
        };
        j.link_encoder = LinkEncoder {
            channel: 1,
            counts_per_rev: 4096.0,
            sign: -1.0,
        };
        // One motor revolution is 1/100 of a joint revolution; a quarter link revolution.
        assert_eq!(j.motor_angle(4096), TAU / 100.0);
        assert_eq!(j.motor_angle(-409_600), -TAU);
        assert_eq!(j.link_angle(1024), -TAU / 4.0);
        assert_eq!(j.link_angle(-2048), TAU / 2.0);
        j.motor_encoder.after_gear = true;
        j.motor_encoder.sign = -1.0;
        assert_eq!(j.motor_angle(2048), -TAU / 2.0);
        // The start-up counts mean the calibration angle, to the count.
        j.calibration = std::f64::consts::FRAC_PI_2;
        assert_eq!(j.link_start_counts(), Some(-1024));
        assert_eq!(j.motor_start_counts(), Some(-1024));
        assert_eq!(j.link_angle(j.link_start_counts().unwrap()), j.calibration);
        j.motor_encoder.after_gear = false;
        assert_eq!(j.motor_start_counts(), Some(-102_400));
        assert_eq!(j.motor_angle(-102_400), j.calibration);
    }

    fn drive(mode: Mode) -> Drive {
        Drive {
            channel: 0,
            mode,
            sign: 1.0,
            gain: 0.5,
            torque_constant: 0.05,
            efficiency: 0.8,
            resistance: (mode == Mode::Voltage).then_some(2.0),
            back_emf: (mode == Mode::Voltage).then_some(0.04),
            output_range: [-10.0, 10.0],
            torque_limit: 3.0,
        }
    }

    #[test]
    fn torque_converts_to_amps_in_current_mode_exactly_with_either_sign() {
        let mut d = drive(Mode::Current);
        let n = 50.0;
        // τ = K_t·N·η·i: 1 N·m is 1/(0.05·50·0.8) = 0.5 A, 1 V at 0.5 A/V.
        assert_eq!(d.current(1.0, n), 0.5);
        assert_eq!(d.command(1.0, 123.0, n), 1.0);
        assert_eq!(d.command(-2.0, 0.0, n), -2.0);
        d.sign = -1.0;
        assert_eq!(d.command(1.0, 0.0, n), -1.0);
        assert_eq!(d.command(-2.0, 0.0, n), 2.0);
        // The drive's limit, then the output's range.
        assert_eq!(d.command(100.0, 0.0, n), -3.0);
        d.sign = 1.0;
        d.gain = 0.1;
        assert_eq!(d.command(2.5, 0.0, n), 10.0);
        assert_eq!(d.command(-2.5, 0.0, n), -10.0);
        assert_eq!(d.command(f64::NAN, 0.0, n), 0.0);
    }

    #[test]
    fn torque_converts_to_volts_in_voltage_mode_with_the_back_emf() {
        let mut d = drive(Mode::Voltage);
        d.gain = 2.0;
        let n = 50.0;
        // V = (R·i + K_b·N·θ̇_M) / G: i = 0.5 A at 1 N·m, 2 Ω → 1 V; 0.04·50·3 = 6 V; / 2.
        assert_eq!(d.command(1.0, 0.0, n), 0.5);
        assert_eq!(d.command(1.0, 3.0, n), 3.5);
        assert_eq!(d.command(-1.0, -3.0, n), -3.5);
        assert_eq!(d.command(0.0, -1.0, n), -1.0);
        d.sign = -1.0;
        assert_eq!(d.command(1.0, 3.0, n), -3.5);
        assert_eq!(d.command(-1.0, 0.0, n), 0.5);
        assert_eq!(d.command(1.0, f64::INFINITY, n), -0.5);
    }

    #[test]
    fn force_volts_go_through_the_matrix_the_tare_and_the_rotation() {
        let s = ForceSensor {
            channels: vec![0, 1, 2],
            matrix: vec![vec![2.0, 0.0, 1.0], vec![0.0, -4.0, 0.5]],
            mounting_angle: 0.0,
            tare_samples: 1,
        };
        let v = [1.5, 0.25, 2.0];
        let tare = [0.5, 0.5, 0.0];
        // F_x = 2·1 + 0 + 1·2 = 4; F_y = 0 − 4·(−0.25) + 0.5·2 = 2.
        assert_eq!(s.sensor_force(&v, &tare), [4.0, 2.0]);
        assert_eq!(s.base_force(&v, &tare, [0.0, 0.0]), [4.0, 2.0]);
        // Link 2 along +y (q₁ + q₂ = π/2): the sensor's x is the base's y.
        let f = s.base_force(&v, &tare, [0.25, std::f64::consts::FRAC_PI_2 - 0.25]);
        assert!(
            (f[0] + 2.0).abs() < 1e-12 && (f[1] - 4.0).abs() < 1e-12,
            "{f:?}"
        );
        // The mounting angle adds to the links' angles.
        let m = ForceSensor {
            mounting_angle: std::f64::consts::PI,
            ..s.clone()
        };
        let f = m.base_force(&v, &tare, [0.0, 0.0]);
        assert!(
            (f[0] + 4.0).abs() < 1e-12 && (f[1] + 2.0).abs() < 1e-12,
            "{f:?}"
        );
        // Tared at the reading itself: zero.
        assert_eq!(s.sensor_force(&v, &v), [0.0, 0.0]);
    }

    #[test]
    fn velocities_are_differences_of_angles_over_the_time_between_reads() {
        let mut f = VelocityFilter::new(0.0);
        assert_eq!(f.update(1.0, 0.0), 0.0);
        assert_eq!(f.update(1.5, 0.5), 1.0);
        assert_eq!(f.update(1.5, 0.0), 1.0, "no time passed: the last velocity");
        assert_eq!(f.update(0.5, 0.25), -4.0);
        // Filtered: one step of the first-order low-pass.
        let mut f = VelocityFilter::new(10.0);
        f.update(0.0, 0.0);
        let a = 1.0 - (-TAU * 10.0 * 0.001f64).exp();
        assert_eq!(f.update(0.001, 0.001), a * 1.0);
    }

    #[test]
    fn a_voltage_amplifier_with_negative_signs_reads_from_the_file_and_converts_exactly() {
        // Joint 2 of the example on a voltage amplifier, its encoders and drive reversed, with
        // numbers whose conversions are exact in binary.
        let mut text = EXAMPLE.to_owned();
        for (from, to) in [
            ("gear_ratio = 50.0", "gear_ratio = 64.0"),
            ("sign = 1.0 # motor encoder 2", "sign = -1.0"),
            ("sign = 1.0 # link encoder 2", "sign = -1.0"),
            (
                "mode = \"current\" # joint 2",
                "mode = \"voltage\"\nresistance = 2.0\nback_emf = 0.03125",
            ),
            ("sign = 1.0 # drive 2", "sign = -1.0"),
            ("gain = 0.5 # joint 2", "gain = 4.0"),
            (
                "torque_constant = 0.01939 # joint 2",
                "torque_constant = 0.0625",
            ),
            ("efficiency = 0.9 # joint 2", "efficiency = 0.5"),
        ] {
            assert_eq!(text.matches(from).count(), 1, "{from:?}");
            text = text.replacen(from, to, 1);
        }
        let f = RobotFile::parse(&text, "voltage.toml").unwrap();
        let j = &f.joint[1];
        assert_eq!(j.drive.mode, Mode::Voltage);
        // K_t·N·η = 0.0625·64·0.5 = 2: 0.5 N·m is 0.25 A, R·i = 0.5 V; K_b·N·θ̇_M = 2·θ̇_M V;
        // the gain 4 V/V, the sign −1.
        assert_eq!(j.drive.current(0.5, j.gear_ratio), 0.25);
        assert_eq!(j.drive.command(0.5, 0.0, j.gear_ratio), -0.125);
        assert_eq!(j.drive.command(0.5, 1.5, j.gear_ratio), -0.875);
        assert_eq!(j.drive.command(-0.5, -1.5, j.gear_ratio), 0.875);
        // The drive's 0.82 N·m limit first: 0.82/2 A, ·2 Ω, /4, negated.
        assert_eq!(
            j.drive.command(5.0, 0.0, j.gear_ratio),
            -(2.0 * (0.82 / 2.0)) / 4.0
        );
        // Encoders: 4096 counts per motor revolution through 64:1, 4096 per link revolution,
        // both reversed; the start-up counts of the calibration angle π/2.
        assert_eq!(j.motor_angle(-4096 * 64), TAU);
        assert_eq!(j.link_angle(1024), -TAU / 4.0);
        assert_eq!(j.link_start_counts(), Some(-1024));
        assert_eq!(j.motor_start_counts(), Some(-1024 * 64));
        // Joint 1 is the file's current amplifier: K_t·N·η = 0.0993·100·0.9, gain 0.5 A/V.
        let j1 = &f.joint[0];
        let i = 1.0 / (0.0993 * 100.0 * 0.9);
        assert_eq!(j1.drive.current(1.0, j1.gear_ratio), i);
        assert_eq!(j1.drive.command(1.0, 9.0, j1.gear_ratio), i / 0.5);
    }

    #[test]
    fn bad_files_are_refused_with_the_field_named() {
        let cases: [(&str, &str, &str); 14] = [
            (
                "gear_ratio = 100.0",
                "gear_ratio = -100.0",
                "joint[1].gear_ratio",
            ),
            (
                "watchdog_periods = 5",
                "watchdog_periods = 1",
                "card.watchdog_periods",
            ),
            (
                "output_range = [-10.0, 10.0] # joint 1",
                "output_range = [10.0, -10.0]",
                "joint[1].drive.output_range",
            ),
            (
                "output_range = [-10.0, 10.0] # joint 2",
                "output_range = [0.0, 10.0]",
                "joint[2].drive.output_range",
            ),
            (
                "efficiency = 0.9 # joint 1",
                "efficiency = 1.5",
                "joint[1].drive.efficiency",
            ),
            (
                "torque_limit = 0.82",
                "torque_limit = 0.0",
                "joint[2].drive.torque_limit",
            ),
            (
                "sign = 1.0 # motor encoder 1",
                "sign = 2.0",
                "joint[1].motor_encoder.sign",
            ),
            (
                "channel = 3 # link encoder 2",
                "channel = 0",
                "joint[2].link_encoder.channel",
            ),
            (
                "channel = 1 # drive 2",
                "channel = 0",
                "joint[2].drive.channel",
            ),
            (
                "expiration_state = \"tristate\"",
                "expiration_state = \"high\"",
                "amplifier.expiration_state",
            ),
            ("estop_level = \"low\"", "", "amplifier.estop_level"),
            (
                "channels = [0, 1, 2, 3, 4, 5]",
                "channels = [0, 1, 2, 3, 4, 4]",
                "force.channels[6]",
            ),
            (
                "mode = \"current\" # joint 1",
                "mode = \"voltage\"",
                "joint[1].drive.resistance",
            ),
            ("bandwidth = 0.0", "bandwidth = -1.0", "velocity.bandwidth"),
        ];
        for (from, to, field) in cases {
            let e = refused(from, to);
            assert_eq!(e.field, field, "{to:?}: {e}");
            assert!(e.to_string().contains(field), "{e}");
        }
        // Unknown and missing fields: the parser names them.
        let e = refused("gear_ratio = 100.0", "gear_ratio = 100.0\ngear = 3");
        assert!(e.to_string().contains("unknown field `gear`"), "{e}");
        let e = refused("torque_constant = 0.0993 # joint 1", "");
        assert!(e.to_string().contains("torque_constant"), "{e}");
        let e = refused("type = \"q8_usb\"", "type = \"\"");
        assert_eq!(e.field, "card.type");
    }

    #[test]
    fn the_library_path_comes_from_the_file_or_the_standard_place() {
        // The environment variable is read by library(); the tests of this crate never set it
        // (the stand-in's tests run the binary with it).
        if std::env::var_os(LIBRARY_ENV).is_some() {
            return;
        }
        let mut f = example();
        f.card.library = None;
        assert_eq!(f.library(), PathBuf::from(DEFAULT_LIBRARY));
        f.card.library = Some("/x/libhil.so".into());
        assert_eq!(f.library(), PathBuf::from("/x/libhil.so"));
    }
}
