//! The driver's loop turned by hand: each datagram and each tick when the caller says, on the
//! caller's thread, without the loop's clock or its wait. For the fuzz targets (`fuzz/`), which
//! need every datagram's whole effect on the session state machine to happen within one input, and
//! for tests that want a tick at a time. The safety rules are the loop's own; only the pacing is
//! the caller's.

use super::*;

/// A driver whose datagrams and ticks are fed by hand ([`DriverStepper::receive`],
/// [`DriverStepper::tick`]). Its answers go out on its socket, as the loop's do.
pub struct DriverStepper<R: RobotDriver> {
    inner: DriverLoop<R>,
    shared: Mutex<Snapshot>,
    captured: Captured,
}

impl<R: RobotDriver> DriverStepper<R> {
    /// A driver as [`spawn`] makes it (the same checks of `cfg`, its socket bound), not running.
    pub fn new(cfg: DriverConfig, robot: R) -> io::Result<Self> {
        let mut inner = DriverLoop::new(cfg, robot)?;
        inner.zero_torque();
        Ok(DriverStepper {
            inner,
            shared: Mutex::new(Snapshot::default()),
            captured: Captured::default(),
        })
    }

    /// The driver's address, for a client to send to and to hear from.
    pub fn local_addr(&self) -> io::Result<SocketAddr> {
        self.inner.socket.local_addr()
    }

    /// One datagram, as the loop receives it from `from`.
    pub fn receive(&mut self, bytes: &[u8], from: SocketAddr) {
        self.inner.receive(bytes, from);
    }

    /// Every datagram waiting on the driver's socket, as the loop drains it while it waits.
    pub fn drain(&mut self) {
        self.inner.drain_socket();
    }

    /// One tick: operator commands first, as the loop takes them, then the period's work.
    pub fn tick(&mut self, operator: &[Operator]) {
        for c in operator {
            self.inner.operator_command(*c);
        }
        self.inner.run_tick(1);
    }

    /// What the loop would publish now.
    pub fn snapshot(&mut self) -> Snapshot {
        self.inner.publish(&self.shared, &mut self.captured);
        self.shared
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }

    /// Ends as the loop ends: torque zero, the power stage disabled.
    pub fn stop(mut self) -> R {
        self.inner.zero_torque();
        self.inner.robot.disable();
        self.inner.robot
    }
}
