//! The robot-side driver: a 1 kHz loop that owns the robot's I/O through [`RobotDriver`], speaks
//! the HIL protocol to one client, and owns safety, because the network between it and the
//! controller can fail at any time.
//!
//! The loop waits on two file descriptors: the UDP socket and a `timerfd` armed with absolute
//! expirations at `start + k·period`, so that lateness in one period never shifts the next
//! deadline. Commands are handled the moment they are read; the tick (integrate a simulated
//! robot, read sensors, check safety, send the measurement) runs at each expiration.

use super::os;
use super::protocol::{
    self, capabilities, flags, Body, Counters, Datagram, DecodeError, DriverState, Fault, Header,
    Kind, Limits, Measurement, SeqClass, SeqWindow, MAX_DATAGRAM,
};
use crate::model::{ArmParams, Vec2};
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// One reading of the robot's sensors.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Sensors {
    /// Link angles q from the link-side encoders (rad; q2 relative to link 1).
    pub q: [f64; 2],
    /// Link velocities (rad/s).
    pub qd: [f64; 2],
    /// Motor angles after the gear θ_M, from the motor encoders (rad).
    pub theta_m: [f64; 2],
    /// Motor velocities (rad/s).
    pub dtheta_m: [f64; 2],
    /// Force sensor reading: the force acting on the robot's end effector, workspace frame (N),
    /// without a virtual push.
    pub force: [f64; 2],
}

impl Sensors {
    fn is_finite(&self) -> bool {
        [self.q, self.qd, self.theta_m, self.dtheta_m, self.force]
            .iter()
            .flatten()
            .all(|v| v.is_finite())
    }
}

/// A failure of the robot's I/O; the driver latches [`Fault::Sensor`] on it.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("robot I/O: {0}")]
pub struct RobotError(pub String);

/// The seam between the driver loop and a robot: the physical arm or a simulation.
///
/// What a hardware backend must provide:
/// - `read` returns, within a small fraction of the period (the loop calls it once per tick, on
///   the loop's thread), the link angles and motor angles in the conventions of
///   docs/control-law.md (q2 relative to link 1, motor angles after the gear, zero at the
///   calibrated pose), velocities (a tachometer, or differences of encoder counts filtered by the
///   backend: the law differentiates nothing), and the force sensor's reading transformed to the
///   workspace frame as the force acting on the robot, with the sensor's offset removed at
///   start-up. It returns `Err` on any bus or device failure rather than stale values.
/// - `write_torque` sets the motor torques (after the gear, N·m), converting to amplifier
///   current through the motor constants and gear ratios, and holds them until the next call.
///   The driver has already applied its limits; the backend applies the amplifier's own.
/// - `disable` zeroes the torque by the most direct means the hardware has (amplifier enable
///   line, brake); the driver calls it on every fault, and it must not fail silently.
/// - `enable` undoes `disable` when a client arms, and fails if the hardware cannot.
/// - `estop_engaged` reads the hardware e-stop chain, if there is one.
/// - `info` gives the arm's geometry, used for the end-effector position the driver reports.
///
/// The loop never calls a backend from more than one thread, and never blocks on the network
/// while holding it.
pub trait RobotDriver: Send + 'static {
    fn info(&self) -> RobotInfo;
    fn read(&mut self) -> Result<Sensors, RobotError>;
    fn write_torque(&mut self, u: [f64; 2]) -> Result<(), RobotError>;
    fn disable(&mut self);
    /// Re-enables the power stage after `disable`, when the client arms.
    fn enable(&mut self) -> Result<(), RobotError> {
        Ok(())
    }
    fn estop_engaged(&mut self) -> bool {
        false
    }
    /// A virtual push on the end effector; only a simulated robot applies it (and then says so
    /// with `info().virtual_push`). A real robot is pushed by a hand.
    fn set_push(&mut self, _f: [f64; 2]) {}
    /// One period of wall-clock time has passed. A simulated robot integrates its physics over
    /// it with the torque last written; for hardware, time passes by itself.
    fn advance(&mut self, _h: f64) {}
}

#[derive(Debug, Clone, PartialEq)]
pub struct RobotInfo {
    pub name: String,
    pub arm: ArmParams,
    pub virtual_push: bool,
}

/// How the driver runs.
#[derive(Debug, Clone)]
pub struct DriverConfig {
    /// Address to bind (127.0.0.1:0 picks a free loopback port).
    pub bind: SocketAddr,
    pub period: Duration,
    /// No valid command for this long while armed: zero torque, [`Fault::Watchdog`] latched.
    pub watchdog: Duration,
    pub limits: Limits,
    /// Ask for SCHED_FIFO; without the privilege the loop runs at normal priority.
    pub realtime: bool,
    /// Keep every applied command in the snapshot's log (tests), up to this many.
    pub record_applied: usize,
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig {
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            period: Duration::from_millis(1),
            watchdog: Duration::from_millis(50),
            limits: Limits::default(),
            realtime: true,
            record_applied: 0,
        }
    }
}

/// One applied command, as the driver's log keeps it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    pub seq: u32,
    pub for_tick: u64,
    /// The tick during whose period it was read.
    pub tick: u64,
    /// As commanded, and as written after the limits.
    pub u_cmd: [f64; 2],
    pub u: [f64; 2],
    pub f_ext: [f64; 2],
}

/// What the driver exposes to its own process (the CLI, in-process tests) each tick.
#[derive(Debug, Clone, Default)]
pub struct Snapshot {
    pub state: DriverState,
    pub fault: Fault,
    pub counters: Counters,
    pub tick: u64,
    /// The tick at which the last fault latched, and the tick of the last applied command.
    pub fault_tick: u64,
    pub last_applied_tick: u64,
    /// Torque written to the robot now.
    pub torque: [f64; 2],
    pub last: Measurement,
    /// SCHED_FIFO was granted.
    pub realtime: bool,
    /// Wake-up lateness of each tick after its deadline (ns), when `lateness` capture is on.
    pub lateness_ns: Vec<u64>,
    pub applied: Vec<Applied>,
    /// The loop ended with this error.
    pub error: Option<String>,
}

/// A running driver (its own thread); dropping it stops the loop and zeroes the torque.
pub struct DriverHandle {
    addr: SocketAddr,
    shared: Arc<Mutex<Snapshot>>,
    stop: Arc<AtomicBool>,
    capture: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl DriverHandle {
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
    pub fn snapshot(&self) -> Snapshot {
        self.shared
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
    /// Starts or stops recording each tick's wake-up lateness (for the bench).
    pub fn capture_lateness(&self, on: bool) {
        self.capture.store(on, Ordering::Relaxed);
    }
    /// Clears the recorded lateness and applied-command log.
    pub fn clear_logs(&self) {
        let mut s = self.shared.lock().unwrap_or_else(|e| e.into_inner());
        s.lateness_ns.clear();
        s.applied.clear();
    }
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }
    /// Stops the loop (zero torque) and waits for it.
    pub fn stop(mut self) -> Snapshot {
        self.halt();
        self.snapshot()
    }
    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for DriverHandle {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Binds the socket and starts the loop on its own thread.
pub fn spawn<R: RobotDriver>(cfg: DriverConfig, robot: R) -> io::Result<DriverHandle> {
    let mut lp = DriverLoop::new(cfg, robot)?;
    let addr = lp.socket.local_addr()?;
    let shared = Arc::new(Mutex::new(Snapshot::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let capture = Arc::new(AtomicBool::new(false));
    let (s2, st2, c2) = (shared.clone(), stop.clone(), capture.clone());
    let thread = std::thread::Builder::new()
        .name("hil-driver".into())
        .spawn(move || {
            let r = lp.run(&st2, &s2, &c2);
            let mut s = s2.lock().unwrap_or_else(|e| e.into_inner());
            if let Err(e) = r {
                s.error = Some(e.to_string());
            }
        })?;
    Ok(DriverHandle {
        addr,
        shared,
        stop,
        capture,
        thread: Some(thread),
    })
}

/// Runs the loop on the calling thread until `stop` is set (the CLI).
pub fn run_blocking<R: RobotDriver>(
    cfg: DriverConfig,
    robot: R,
    stop: &AtomicBool,
    shared: &Mutex<Snapshot>,
    on_bound: impl FnOnce(SocketAddr),
) -> io::Result<()> {
    let mut lp = DriverLoop::new(cfg, robot)?;
    on_bound(lp.socket.local_addr()?);
    lp.run(stop, shared, &AtomicBool::new(false))
}

/// The client of the current session.
struct Session {
    id: u32,
    peer: SocketAddr,
    rx: SeqWindow,
    tx_seq: u32,
    last_peer_ns: u64,
}

struct DriverLoop<R: RobotDriver> {
    cfg: DriverConfig,
    robot: R,
    info: RobotInfo,
    socket: UdpSocket,
    period_ns: u64,
    watchdog_ns: u64,
    h: f64,
    session: Option<Session>,
    state: DriverState,
    fault: Fault,
    estop_latched: bool,
    counters: Counters,
    tick: u64,
    /// Torque of the period that ended at the last tick: the base of the rate limit.
    u_prev: [f64; 2],
    /// Torque written in the current period.
    u_now: [f64; 2],
    period_flags: u16,
    fresh_this_period: bool,
    applied_seq: u32,
    last_valid_ns: u64,
    last: Measurement,
    sessions_opened: u32,
    realtime: bool,
    pending_applied: Vec<Applied>,
    fault_tick: u64,
    last_applied_tick: u64,
}

impl<R: RobotDriver> DriverLoop<R> {
    fn new(cfg: DriverConfig, robot: R) -> io::Result<Self> {
        let socket = UdpSocket::bind(cfg.bind)?;
        socket.set_nonblocking(true)?;
        let period_ns = cfg.period.as_nanos() as u64;
        if !(10_000..=1_000_000_000).contains(&period_ns) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "driver period must be between 10 µs and 1 s",
            ));
        }
        let watchdog_ns = cfg.watchdog.as_nanos() as u64;
        if watchdog_ns < period_ns || watchdog_ns > u32::MAX as u64 {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "watchdog must be at least one period and below 4.29 s",
            ));
        }
        let l = &cfg.limits;
        let positive = |v: &[f64; 2]| v.iter().all(|x| x.is_finite() && *x > 0.0);
        if !positive(&l.u_max) || !positive(&l.du_max) || !positive(&l.deflection_max) {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "limits must be finite and positive",
            ));
        }
        let info = robot.info();
        Ok(DriverLoop {
            h: period_ns as f64 * 1e-9,
            period_ns,
            watchdog_ns,
            cfg,
            robot,
            info,
            socket,
            session: None,
            state: DriverState::Idle,
            fault: Fault::None,
            estop_latched: false,
            counters: Counters::default(),
            tick: 0,
            u_prev: [0.0; 2],
            u_now: [0.0; 2],
            period_flags: 0,
            fresh_this_period: false,
            applied_seq: 0,
            last_valid_ns: 0,
            last: Measurement::default(),
            sessions_opened: 0,
            realtime: false,
            pending_applied: Vec::new(),
            fault_tick: 0,
            last_applied_tick: 0,
        })
    }

    fn run(
        &mut self,
        stop: &AtomicBool,
        shared: &Mutex<Snapshot>,
        capture: &AtomicBool,
    ) -> io::Result<()> {
        if self.cfg.realtime {
            self.realtime = os::try_realtime(50);
        }
        self.zero_torque();
        let start = protocol::monotonic_ns();
        let timer = os::Timer::new(start + self.period_ns, self.period_ns)?;
        let mut lateness = Vec::new();
        let result = loop {
            if stop.load(Ordering::Relaxed) {
                break Ok(());
            }
            // The timer fires every period, so the 100 ms bound only matters if it broke.
            let [datagrams, expired] =
                match os::poll_two(self.socket.as_raw_fd(), timer.as_raw_fd(), 100) {
                    Ok(r) => r,
                    Err(e) => break Err(e),
                };
            // Datagrams first: those read before the tick belong to the period that is ending.
            if datagrams {
                self.drain_socket();
            }
            if expired {
                let n = match timer.expirations() {
                    Ok(n) => n,
                    Err(e) => break Err(e),
                };
                let now = protocol::monotonic_ns();
                let deadline = start + (self.tick + n) * self.period_ns;
                self.counters.missed_deadlines += n.saturating_sub(1);
                self.run_tick(n);
                if capture.load(Ordering::Relaxed) {
                    lateness.push(now.saturating_sub(deadline));
                }
                self.publish(shared, &mut lateness);
            }
        };
        self.zero_torque();
        self.robot.disable();
        self.publish(shared, &mut lateness);
        result
    }

    fn publish(&mut self, shared: &Mutex<Snapshot>, lateness: &mut Vec<u64>) {
        let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
        s.state = self.state;
        s.fault = self.fault;
        s.counters = self.counters;
        s.tick = self.tick;
        s.fault_tick = self.fault_tick;
        s.last_applied_tick = self.last_applied_tick;
        s.torque = self.u_now;
        s.last = self.last;
        s.realtime = self.realtime;
        s.lateness_ns.append(lateness);
        let room = self.cfg.record_applied.saturating_sub(s.applied.len());
        let n = self.pending_applied.len().min(room);
        s.applied.extend(self.pending_applied.drain(..n));
        self.pending_applied.clear();
    }

    fn zero_torque(&mut self) {
        self.u_now = [0.0; 2];
        self.robot.set_push([0.0; 2]);
        if self.robot.write_torque([0.0; 2]).is_err() {
            self.robot.disable();
        }
    }

    fn latch(&mut self, fault: Fault) {
        if self.state != DriverState::Faulted {
            self.counters.faults += 1;
        }
        self.state = DriverState::Faulted;
        self.fault = fault;
        self.fault_tick = self.tick;
        self.zero_torque();
        self.robot.disable();
    }

    fn run_tick(&mut self, expirations: u64) {
        // Wall-clock time passed over every expired period, even the overslept ones.
        for _ in 0..expirations {
            self.robot.advance(self.h);
        }
        self.tick += expirations;
        self.counters.ticks += expirations;
        let now = protocol::monotonic_ns();
        if self.state == DriverState::Armed {
            // Overslept periods never had a chance at a command of their own.
            let held = expirations - 1 + u64::from(!self.fresh_this_period);
            if held > 0 {
                self.period_flags |= flags::HELD;
                self.counters.held += held;
            }
        }
        let applied_torque = self.u_now;
        let period_flags = self.period_flags;
        if period_flags & flags::TORQUE_LIMITED != 0 {
            self.counters.torque_limited += 1;
        }
        if period_flags & flags::RATE_LIMITED != 0 {
            self.counters.rate_limited += 1;
        }
        self.u_prev = self.u_now;
        self.period_flags = 0;
        self.fresh_this_period = false;

        let reading = self.robot.read();
        if self.robot.estop_engaged() {
            self.estop_latched = true;
        }
        let sensors = match reading {
            Ok(s) if s.is_finite() => s,
            _ => {
                // Nothing trustworthy to report: latch, and send the last good reading's
                // positions with the fault, so the client sees why.
                if self.state != DriverState::Faulted || self.fault != Fault::Sensor {
                    self.latch(Fault::Sensor);
                }
                self.send_measurement(None, applied_torque, period_flags, now);
                return;
            }
        };
        if self.estop_latched && self.fault != Fault::EStop {
            self.latch(Fault::EStop);
        }
        if self.state == DriverState::Armed {
            if now.saturating_sub(self.last_valid_ns) > self.watchdog_ns {
                self.latch(Fault::Watchdog);
            } else if self.deflection_exceeded(&sensors) {
                self.latch(Fault::Deflection);
            }
        }
        if self.state != DriverState::Armed && self.u_now != [0.0; 2] {
            self.zero_torque();
        }
        self.send_measurement(Some(sensors), applied_torque, period_flags, now);
    }

    fn deflection_exceeded(&self, s: &Sensors) -> bool {
        (0..2).any(|i| (s.theta_m[i] - s.q[i]).abs() > self.cfg.limits.deflection_max[i])
    }

    fn send_measurement(
        &mut self,
        sensors: Option<Sensors>,
        u_applied: [f64; 2],
        period_flags: u16,
        now: u64,
    ) {
        let mut m = Measurement {
            tick: self.tick,
            sample_ns: now,
            applied_seq: self.applied_seq,
            state: self.state,
            fault: self.fault,
            flags: period_flags,
            u_applied,
            ..self.last
        };
        if let Some(s) = sensors {
            m.theta = s.q;
            m.dtheta = s.qd;
            m.theta_m = s.theta_m;
            m.dtheta_m = s.dtheta_m;
            m.force = s.force;
            m.p = self.info.arm.tip(&Vec2(s.q)).0;
        }
        self.last = m;
        if self.session.is_some() {
            self.send(Body::Measurement(m));
        }
    }

    fn send(&mut self, body: Body) {
        let Some(s) = self.session.as_mut() else {
            return;
        };
        s.tx_seq += 1;
        let header = Header {
            session: s.id,
            seq: s.tx_seq,
            send_ns: protocol::monotonic_ns(),
            echo_ns: s.last_peer_ns,
        };
        let peer = s.peer;
        self.send_to(&header, &body, peer);
    }

    fn send_to(&self, header: &Header, body: &Body, to: SocketAddr) {
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = protocol::encode(header, body, &mut buf);
        // A full socket buffer or an unreachable peer must not stop the loop: the client's
        // timeout and the driver's watchdog handle a link that does not deliver.
        let _ = self.socket.send_to(&buf[..n], to);
    }

    fn drain_socket(&mut self) {
        let mut buf = [0u8; MAX_DATAGRAM + 1];
        // Bounded, so that a flood cannot starve the tick.
        for _ in 0..256 {
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => {
                    self.counters.received += 1;
                    match protocol::decode(&buf[..n]) {
                        Ok(d) => self.handle(d, from),
                        Err(DecodeError::BadVersion(_)) => self.counters.bad_version += 1,
                        Err(_) => self.counters.corrupt += 1,
                    }
                }
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                // ICMP port-unreachable from a vanished client surfaces here on Linux; it is
                // not ours to act on.
                Err(_) => continue,
            }
        }
    }

    fn status_body(&self) -> Body {
        Body::Status {
            state: self.state,
            fault: self.fault,
            counters: self.counters,
        }
    }

    fn handle(&mut self, d: Datagram, from: SocketAddr) {
        if let Body::Hello { nonce } = d.body {
            self.hello(nonce, d.header, from);
            return;
        }
        let Some(s) = self.session.as_mut() else {
            self.counters.foreign += 1;
            return;
        };
        if d.header.session != s.id || from != s.peer {
            self.counters.foreign += 1;
            return;
        }
        match s.rx.classify(d.header.seq) {
            SeqClass::New => {}
            SeqClass::Duplicate => {
                self.counters.duplicate += 1;
                return;
            }
            SeqClass::Reordered => {
                self.counters.reordered += 1;
                return;
            }
            SeqClass::Stale => {
                self.counters.late += 1;
                return;
            }
        }
        s.last_peer_ns = d.header.send_ns;
        match d.body {
            Body::Arm => self.arm(),
            Body::Disarm => {
                if self.state == DriverState::Armed {
                    self.state = DriverState::Ready;
                    self.zero_torque();
                }
                self.send(self.status_body());
            }
            Body::EStop => {
                self.estop_latched = true;
                self.latch(Fault::EStop);
                self.send(self.status_body());
            }
            Body::Release => {
                self.estop_latched = false;
                self.send(self.status_body());
            }
            Body::StatusRequest => self.send(self.status_body()),
            Body::Ping => self.send(Body::Pong),
            Body::Command { for_tick, u, f_ext } => self.command(d.header.seq, for_tick, u, f_ext),
            // Driver-to-client kinds from a client: well-formed but meaningless here.
            _ => self.counters.rejected += 1,
        }
    }

    fn hello(&mut self, nonce: u64, header: Header, from: SocketAddr) {
        let busy = self
            .session
            .as_ref()
            .is_some_and(|s| s.peer != from && self.state == DriverState::Armed);
        if busy {
            let h = Header {
                session: 0,
                seq: 0,
                send_ns: protocol::monotonic_ns(),
                echo_ns: header.send_ns,
            };
            self.send_to(
                &h,
                &Body::Refused {
                    request: Kind::Hello as u8,
                    reason: Fault::Busy,
                },
                from,
            );
            return;
        }
        // A new session disarms: whoever armed the robot before is no longer the one talking.
        if self.state == DriverState::Armed {
            self.state = DriverState::Ready;
            self.zero_torque();
        }
        if self.state == DriverState::Idle {
            self.state = DriverState::Ready;
        }
        self.sessions_opened += 1;
        let id = session_id(nonce, self.sessions_opened);
        self.session = Some(Session {
            id,
            peer: from,
            rx: SeqWindow::default(),
            tx_seq: 0,
            last_peer_ns: header.send_ns,
        });
        self.applied_seq = 0;
        let welcome = Body::Welcome {
            nonce,
            period_ns: self.period_ns as u32,
            watchdog_ns: self.watchdog_ns as u32,
            limits: self.cfg.limits,
            state: self.state,
            fault: self.fault,
            capabilities: if self.info.virtual_push {
                capabilities::VIRTUAL_PUSH
            } else {
                0
            },
        };
        self.send(welcome);
    }

    fn arm(&mut self) {
        let refuse = if self.estop_latched || self.robot.estop_engaged() {
            Some(Fault::EStop)
        } else {
            match self.robot.read() {
                Ok(s) if s.is_finite() => self.deflection_exceeded(&s).then_some(Fault::Deflection),
                _ => Some(Fault::Sensor),
            }
        };
        let refuse = refuse.or_else(|| self.robot.enable().err().map(|_| Fault::Sensor));
        if let Some(reason) = refuse {
            self.send(Body::Refused {
                request: Kind::Arm as u8,
                reason,
            });
            return;
        }
        self.state = DriverState::Armed;
        self.fault = Fault::None;
        // Torque restarts from zero, and the rate limit slews away from it; the zero written
        // now is this period's torque.
        self.zero_torque();
        self.u_prev = [0.0; 2];
        self.fresh_this_period = true;
        self.last_valid_ns = protocol::monotonic_ns();
        self.send(self.status_body());
    }

    fn command(&mut self, seq: u32, for_tick: u64, u_cmd: [f64; 2], f_ext: [f64; 2]) {
        if self.state != DriverState::Armed
            || !u_cmd.iter().chain(f_ext.iter()).all(|v| v.is_finite())
            || for_tick > self.tick
        {
            self.counters.rejected += 1;
            return;
        }
        if for_tick < self.tick {
            self.counters.late += 1;
            return;
        }
        let l = self.cfg.limits;
        let mut u = [0.0; 2];
        for i in 0..2 {
            let clipped = u_cmd[i].clamp(-l.u_max[i], l.u_max[i]);
            if clipped != u_cmd[i] {
                self.period_flags |= flags::TORQUE_LIMITED;
            }
            let step = l.du_max[i] * self.h;
            u[i] = clipped.clamp(self.u_prev[i] - step, self.u_prev[i] + step);
            if u[i] != clipped {
                self.period_flags |= flags::RATE_LIMITED;
            }
        }
        if self.robot.write_torque(u).is_err() {
            self.latch(Fault::Sensor);
            return;
        }
        self.robot.set_push(f_ext);
        self.u_now = u;
        self.fresh_this_period = true;
        self.applied_seq = seq;
        self.last_valid_ns = protocol::monotonic_ns();
        self.counters.applied += 1;
        self.last_applied_tick = self.tick;
        if self.pending_applied.len() < self.cfg.record_applied {
            self.pending_applied.push(Applied {
                seq,
                for_tick,
                tick: self.tick,
                u_cmd,
                u,
                f_ext,
            });
        }
    }
}

/// A session id that differs between sessions and between driver runs, never 0 (the Hello's).
fn session_id(nonce: u64, n: u32) -> u32 {
    let x = nonce ^ protocol::monotonic_ns() ^ ((std::process::id() as u64) << 32) ^ n as u64;
    // splitmix64 finaliser: spreads every input bit over the 32 bits kept.
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z as u32).max(1)
}
