//! The Quanser backend of [`RobotDriver`]: the paper's robot (Quanser's 2-DOF Serial Flexible
//! Joint) through a Quanser data-acquisition card (Q8-USB or another card of the HIL API), the
//! API's shared library loaded at run time ([`ffi`]), the channels and conversions from a robot
//! file ([`config`], `robots/quanser-2dsfj.toml`), and the card's own watchdog.
//!
//! Each tick the driver calls, on its loop's thread: [`RobotDriver::heartbeat`] (reload the card's
//! watchdog; the first call starts it), `read` (encoders, the force sensor's inputs, the e-stop
//! input), and, while armed, `write_torque` (both analog outputs). Every fault, disarm, e-stop and
//! exit ends in `disable`: 0 V on both outputs and the enable line at its disabling level. If the
//! driver stops reloading the watchdog (killed, or its host hung), the card itself puts the
//! outputs at 0 V and the enable line in its expiration state within the file's timeout.
//!
//! docs/robot-setup.md is the guide to the hardware and the messages.

pub mod config;
pub mod ffi;

use super::driver::{RobotDriver, RobotError, RobotInfo, Sensors};
use config::{Expiration, RobotFile, VelocityFilter, MAX_FORCE_CHANNELS};
use ffi::{Api, Card, DigitalState, HilError};
use std::collections::VecDeque;
use std::path::Path;
use std::time::Duration;

/// Why the backend could not start, with what to check; the driver exits non-zero with it
/// before it accepts a client.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct StartError(pub String);

/// The Quanser backend: one open card and the robot file's channels and conversions.
pub struct QuanserRobot {
    card: Card,
    file: RobotFile,
    /// Encoder channels in the order motor 1, link 1, motor 2, link 2.
    encoders: [u32; 4],
    outputs: [u32; 2],
    force_channels: Vec<u32>,
    /// The watchdog's timeout (s).
    timeout: f64,
    watchdog_running: bool,
    enabled: bool,
    estop: bool,
    /// Time since the last read, summed over the driver's periods (s).
    since_read: f64,
    filters: [VelocityFilter; 4],
    /// The last motor velocities after the gear, for the back-EMF of a voltage amplifier.
    dtheta_m: [f64; 2],
    /// The force sensor's tare (V), and its last raw readings while disarmed.
    tare: Vec<f64>,
    recent: VecDeque<Vec<f64>>,
}

impl QuanserRobot {
    /// Loads the HIL library and opens the card of `file`, sets it up (directions, counts,
    /// watchdog expiration states, outputs zero and disabled, the force sensor tared), and
    /// checks every channel of the file by using it once. `period` is the driver's: the card's
    /// watchdog timeout is `file.card.watchdog_periods` of it.
    pub fn open(file: RobotFile, period: Duration) -> Result<QuanserRobot, StartError> {
        let lib = file.library();
        let messages = file.messages_library();
        let api =
            Api::load(&lib, Some(messages.as_path())).map_err(|e| StartError(e.to_string()))?;
        if let Err(why) = api.messages() {
            log::warn!("HIL error messages unavailable: {why}; errors will carry codes only");
        }
        let (t, id) = (file.card.card_type.clone(), file.card.identifier.clone());
        let card = api.open(&t, &id).map_err(|e| {
            StartError(format!(
                "cannot open the {t} card \"{id}\" through {}: {e}. Check that the card is \
                 plugged in and powered, that no other program (QUARC, another driver) holds \
                 it, and [card] type and identifier in the robot file",
                lib.display()
            ))
        })?;
        let j = &file.joint;
        let encoders = [
            j[0].motor_encoder.channel,
            j[0].link_encoder.channel,
            j[1].motor_encoder.channel,
            j[1].link_encoder.channel,
        ];
        let outputs = [j[0].drive.channel, j[1].drive.channel];
        let force_channels = file
            .force
            .as_ref()
            .map_or(Vec::new(), |f| f.channels.clone());
        let bw = file.velocity.bandwidth;
        let mut r = QuanserRobot {
            card,
            encoders,
            outputs,
            force_channels,
            timeout: period.as_secs_f64() * f64::from(file.card.watchdog_periods),
            watchdog_running: false,
            enabled: false,
            estop: true,
            since_read: 0.0,
            filters: [VelocityFilter::new(bw); 4],
            dtheta_m: [0.0; 2],
            tare: Vec::new(),
            recent: VecDeque::new(),
            file,
        };
        r.set_up()?;
        Ok(r)
    }

    /// The card's set-up at start, each call's error naming the robot file's field it used.
    fn set_up(&mut self) -> Result<(), StartError> {
        let field = |f: &str, e: HilError| {
            StartError(format!(
                "{e}. Check {f} in the robot file: the card has no such channel, or it is not \
                 free for this use"
            ))
        };
        // A driver killed earlier leaves the card's watchdog expired and the card refusing I/O
        // until it is cleared.
        if self
            .card
            .watchdog_is_expired()
            .map_err(|e| StartError(format!("{e}: the card does not answer")))?
        {
            self.card.watchdog_clear().map_err(|e| {
                StartError(format!("{e}: cannot clear the card's expired watchdog"))
            })?;
            log::warn!("the card's watchdog had expired (an earlier driver stopped): cleared");
        }
        let a = self.file.amplifier;
        let inputs: Vec<u32> = a.estop_line.into_iter().collect();
        self.card
            .set_digital_directions(&inputs, &[a.enable_line])
            .map_err(|e| field("amplifier.enable_line and amplifier.estop_line", e))?;
        // Disabled, zero torque: before anything else is set.
        self.card
            .write_digital(&[a.enable_line], &[!a.enable_level.is_high()])
            .map_err(|e| field("amplifier.enable_line", e))?;
        for (i, &ch) in self.outputs.iter().enumerate() {
            self.card
                .write_analog(&[ch], &[0.0])
                .map_err(|e| field(&format!("joint[{}].drive.channel", i + 1), e))?;
        }
        self.card
            .watchdog_set_analog_expiration_state(&self.outputs, &[0.0, 0.0])
            .map_err(|e| field("joint[1].drive.channel and joint[2].drive.channel", e))?;
        let expire = match a.expiration_state {
            Expiration::Low => DigitalState::Low,
            Expiration::High => DigitalState::High,
            Expiration::Tristate => DigitalState::Tristate,
        };
        self.card
            .watchdog_set_digital_expiration_state(&[a.enable_line], &[expire])
            .map_err(|e| field("amplifier.expiration_state", e))?;
        let names = ["motor_encoder", "link_encoder"];
        for (k, &ch) in self.encoders.iter().enumerate() {
            let joint = &self.file.joint[k / 2];
            let counts = if k % 2 == 0 {
                joint.motor_start_counts()
            } else {
                joint.link_start_counts()
            }
            .expect("validated: the calibration counts fit");
            let f = format!("joint[{}].{}.channel", k / 2 + 1, names[k % 2]);
            self.card
                .set_encoder_counts(&[ch], &[counts])
                .map_err(|e| field(&f, e))?;
            let mut c = [0];
            self.card
                .read_encoder(&[ch], &mut c)
                .map_err(|e| field(&f, e))?;
        }
        for (k, &ch) in self.force_channels.clone().iter().enumerate() {
            let mut v = [0.0];
            self.card
                .read_analog(&[ch], &mut v)
                .map_err(|e| field(&format!("force.channels[{}]", k + 1), e))?;
        }
        if let Some(line) = a.estop_line {
            let mut l = [false];
            self.card
                .read_digital(&[line], &mut l)
                .map_err(|e| field("amplifier.estop_line", e))?;
        }
        // The sensor's offset at start-up: the mean of the file's number of readings.
        if let Some(n) = self.file.force.as_ref().map(|f| f.tare_samples) {
            let mut v = vec![0.0; self.force_channels.len()];
            for _ in 0..n {
                self.card
                    .read_analog(&self.force_channels, &mut v)
                    .map_err(|e| field("force.channels", e))?;
                self.remember(&v);
            }
            self.tare = self.mean_recent();
        }
        Ok(())
    }

    /// Keeps the raw force readings of the last `tare_samples` ticks while disarmed.
    fn remember(&mut self, v: &[f64]) {
        let n = self.file.force.as_ref().map_or(0, |f| f.tare_samples);
        if n == 0 {
            return;
        }
        // Once the window is full, the oldest reading's buffer takes the newest: no
        // allocation per tick.
        let mut slot = if self.recent.len() == n {
            self.recent.pop_front().unwrap_or_default()
        } else {
            Vec::with_capacity(v.len())
        };
        slot.clear();
        slot.extend_from_slice(v);
        self.recent.push_back(slot);
    }

    fn mean_recent(&self) -> Vec<f64> {
        let mut m = vec![0.0; self.force_channels.len()];
        for v in &self.recent {
            for (a, b) in m.iter_mut().zip(v) {
                *a += b;
            }
        }
        let n = self.recent.len().max(1) as f64;
        m.iter().map(|s| s / n).collect()
    }

    /// The force sensor's current tare (V), one per channel.
    pub fn tare(&self) -> &[f64] {
        &self.tare
    }

    /// The HIL library the backend loaded.
    pub fn library(&self) -> &Path {
        self.card.api().path()
    }

    /// The card watchdog's timeout (s).
    pub fn watchdog_timeout(&self) -> f64 {
        self.timeout
    }

    /// Zero on both outputs and the enable line at its disabling level; every error reported.
    fn cut(&mut self) -> Result<(), HilError> {
        let a = self.file.amplifier;
        let zero = self.card.write_analog(&self.outputs, &[0.0, 0.0]);
        let off = self
            .card
            .write_digital(&[a.enable_line], &[!a.enable_level.is_high()]);
        self.enabled = false;
        zero.and(off)
    }
}

impl QuanserRobot {
    /// The card's watchdog expired: the card has cut the outputs and refuses I/O until it is
    /// cleared. Stop and clear it (stopped first, so that it cannot expire again before the
    /// outputs are written), make sure of zero and disabled, and start it again, so that the
    /// driver reports the fault and can re-arm later; the error says what happened.
    fn expired(&mut self, reload: Option<HilError>) -> RobotError {
        let stopped = self.card.watchdog_stop();
        let cleared = self.card.watchdog_clear();
        let cut = self.cut();
        let restarted = self
            .card
            .watchdog_start(self.timeout)
            .and_then(|()| self.card.watchdog_reload().map(drop));
        let mut msg = format!(
            "the card's watchdog expired: the driver did not reload it within {} ms (a late \
             tick or a stalled bus); the card set the outputs to 0 V and the enable line to its \
             expiration state",
            self.timeout * 1e3
        );
        if let Some(e) = reload {
            msg.push_str(&format!(" ({e})"));
        }
        for r in [stopped, cleared, cut, restarted] {
            if let Err(e) = r {
                msg.push_str(&format!("; then {e}"));
            }
        }
        RobotError(msg)
    }
}

fn io(e: HilError) -> RobotError {
    RobotError(e.to_string())
}

impl RobotDriver for QuanserRobot {
    fn info(&self) -> RobotInfo {
        RobotInfo {
            name: format!(
                "{} on {} \"{}\"",
                self.file.name, self.file.card.card_type, self.file.card.identifier
            ),
            arm: self.file.arm_params(),
            virtual_push: false,
        }
    }

    fn read(&mut self) -> Result<Sensors, RobotError> {
        let mut c = [0i32; 4];
        self.card.read_encoder(&self.encoders, &mut c).map_err(io)?;
        let j = &self.file.joint;
        let theta = [j[0].link_angle(c[1]), j[1].link_angle(c[3])];
        let theta_m = [j[0].motor_angle(c[0]), j[1].motor_angle(c[2])];
        let dt = std::mem::take(&mut self.since_read);
        let dtheta = [
            self.filters[1].update(theta[0], dt),
            self.filters[3].update(theta[1], dt),
        ];
        let dtheta_m = [
            self.filters[0].update(theta_m[0], dt),
            self.filters[2].update(theta_m[1], dt),
        ];
        self.dtheta_m = dtheta_m;
        let mut f = [0.0; 2];
        // On the stack, not cloned or allocated: this is the 1 kHz path.
        let mut buf = [0.0; MAX_FORCE_CHANNELS];
        let v = &mut buf[..self.force_channels.len()];
        if let Some(sensor) = &self.file.force {
            self.card.read_analog(&self.force_channels, v).map_err(io)?;
            f = sensor.base_force(v, &self.tare, theta);
        }
        if self.file.force.is_some() && !self.enabled {
            self.remember(v);
        }
        if let (Some(line), Some(level)) = (
            self.file.amplifier.estop_line,
            self.file.amplifier.estop_level,
        ) {
            let mut l = [false];
            match self.card.read_digital(&[line], &mut l) {
                Ok(()) => self.estop = l[0] == level.is_high(),
                Err(e) => {
                    // An e-stop input that cannot be read is an engaged one.
                    self.estop = true;
                    return Err(io(e));
                }
            }
        } else {
            self.estop = false;
        }
        Ok(Sensors {
            theta,
            dtheta,
            theta_m,
            dtheta_m,
            f,
            df: [0.0; 2],
        })
    }

    fn write_torque(&mut self, u: [f64; 2]) -> Result<(), RobotError> {
        let j = &self.file.joint;
        let v = [
            j[0].drive.command(u[0], self.dtheta_m[0], j[0].gear_ratio),
            j[1].drive.command(u[1], self.dtheta_m[1], j[1].gear_ratio),
        ];
        // Never a command the amplifier cannot be given: zero it instead (the driver latches a
        // fault on the error).
        if !v.iter().all(|x| x.is_finite()) {
            let _ = self.cut();
            return Err(RobotError(format!(
                "the torque {u:?} gave the commands {v:?} V: not finite"
            )));
        }
        self.card.write_analog(&self.outputs, &v).map_err(io)
    }

    fn disable(&mut self) {
        if let Err(e) = self.cut() {
            // Not silent: the watchdog still cuts the outputs if the card stops answering.
            log::error!(
                "disabling the amplifiers failed: {e}; the card's watchdog cuts them within {} ms \
                 if the card stops answering: use the e-stop",
                self.timeout * 1e3
            );
        }
    }

    fn enable(&mut self) -> Result<(), RobotError> {
        // The tare: the mean of the readings since the last arming (nobody touches the tip
        // while the client arms); with none, the last tare stands.
        if self.file.force.is_some() && !self.recent.is_empty() {
            self.tare = self.mean_recent();
            self.recent.clear();
        }
        let a = self.file.amplifier;
        self.card
            .write_analog(&self.outputs, &[0.0, 0.0])
            .map_err(io)?;
        self.card
            .write_digital(&[a.enable_line], &[a.enable_level.is_high()])
            .map_err(io)?;
        self.enabled = true;
        Ok(())
    }

    fn estop_engaged(&mut self) -> bool {
        self.estop
    }

    fn heartbeat(&mut self) -> Result<(), RobotError> {
        if !self.watchdog_running {
            // Started at the first tick, not at open: the driver's set-up between the two may
            // take longer than the timeout. Reloaded at once, so that every tick reloads it.
            self.card.watchdog_start(self.timeout).map_err(io)?;
            self.watchdog_running = true;
        }
        match self.card.watchdog_reload() {
            Ok(true) => Ok(()),
            Ok(false) => Err(self.expired(None)),
            // A card may report the expiry as an error of the reload itself.
            Err(e) => match self.card.watchdog_is_expired() {
                Ok(true) => Err(self.expired(Some(e))),
                _ => Err(io(e)),
            },
        }
    }

    fn advance(&mut self, h: f64) {
        self.since_read += h;
    }
}

impl Drop for QuanserRobot {
    /// Zero and disabled, the watchdog stopped, the card closed (by `Card`'s own drop).
    fn drop(&mut self) {
        if let Err(e) = self.cut() {
            log::error!("at exit, zeroing and disabling the amplifiers failed: {e}");
        }
        if self.watchdog_running {
            let _ = self.card.watchdog_stop();
        }
    }
}
