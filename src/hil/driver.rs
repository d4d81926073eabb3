//! The robot-side driver: a 1 kHz loop that owns the robot's I/O through [`RobotDriver`], speaks
//! the HIL protocol to the one client that holds its session, and owns safety, because the
//! network between it and the controller can fail at any time, and anyone on it may be hostile.
//!
//! The loop keeps absolute deadlines `start + k·period`, so that lateness in one period never
//! shifts the next. It waits for each with a hybrid wait ([`os::Pacer`]): asleep on a timerfd
//! and the UDP socket until a margin before the deadline, then spinning on the clock, so that the
//! timer's wake-up latency does not make the tick late. Datagrams are handled the moment they are
//! read, asleep or spinning; the tick (integrate a simulated robot, read sensors, check safety,
//! send the measurement) runs at the deadline.
//!
//! Every datagram is authenticated before anything in it is read (docs/hil-protocol.md,
//! "Authentication"); a session belongs to its client until it says Bye or is silent past the
//! lease, and e-stops are released only by who may (docs/hil-protocol.md, "E-stop").

use super::auth::{self, Auth, KeyPair};
use super::os;
use super::protocol::{
    self, capabilities, estop, flags, Body, CommandTally, Counters, Datagram, DriverState,
    DriverStatus, Fault, Header, HostInfo, Kind, Limits, Measurement, Nonce, SeqClass, SeqWindow,
    MAX_DATAGRAM,
};
use crate::model::{ArmParams, Vec2};
use std::collections::VecDeque;
use std::io;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

mod bare;
pub mod chatter;
mod link;
mod stepper;

pub use bare::{bare_loop, BareLoop, BareLoopResult};
pub use os::{MissPhase, MissTrace};
pub use stepper::DriverStepper;

/// One reading of the robot's sensors, in the conventions that [`RobotDriver::read`] states.
pub type Sensors = crate::model::Signals;

/// A failure of the robot's I/O, in the backend's words; the driver latches [`Fault::Sensor`]
/// on one from `read` or `write_torque`, [`Fault::Hardware`] on one from `heartbeat`, and keeps
/// the last message in its snapshot (`robot_error`) for its log.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("robot I/O: {0}")]
pub struct RobotError(pub String);

/// The seam between the driver loop and a robot: the physical arm or a simulation.
///
/// What a hardware backend must provide:
/// - `read` returns, within a small fraction of the period (the loop calls it once per tick, on
///   the loop's thread), the link angles and motor angles in the conventions of
///   docs/control-law.md (q2 relative to link 1, motor angles after the gear, the encoders set
///   at start-up to the angles of the pose the arm is in), velocities (a tachometer, or differences of encoder counts filtered by the
///   backend: the law differentiates nothing), and the force sensor's reading transformed to the
///   workspace frame as the force acting on the robot (without a virtual push), with the
///   sensor's offset removed at start-up; `df` is 0, since nothing measures a force rate and the
///   driver reports none. It returns `Err` on any bus or device failure rather than stale values.
/// - `write_torque` sets the motor torques (after the gear, N·m), converting to amplifier
///   current through the motor constants and gear ratios, and holds them until the next call.
///   The driver has already applied its limits; the backend applies the amplifier's own.
/// - `disable` zeroes the torque by the most direct means the hardware has (amplifier enable
///   line, brake); the driver calls it on every fault, disarm, closed session and exit, and it
///   must not fail silently.
/// - `enable` undoes `disable` when a client arms, and fails if the hardware cannot.
/// - `estop_engaged` reads the hardware e-stop chain, if there is one.
/// - `info` gives the arm's geometry, used for the end-effector position the driver reports.
/// - `heartbeat`, once per tick before `read`, reloads a hardware watchdog (an I/O card's), so
///   that the hardware stops the motors by itself when the driver stops.
///
/// `src/hil/quanser/` is a backend for a physical arm, and docs/robot-setup.md its guide.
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
    /// Called when arming finds the readings unusable (not finite, an I/O error) or a deflection
    /// beyond its limit: a simulated robot whose state overflowed (left the finite numbers, or
    /// any motion an arm can make) starts again at its initial pose; hardware has nothing to do
    /// here (its sensors tell the truth, its springs relax by themselves, and a failing bus is
    /// fixed by a person).
    fn recover(&mut self) -> Result<(), RobotError> {
        Ok(())
    }
    /// A virtual push on the end effector; only a simulated robot applies it (and then says so
    /// with `info().virtual_push`). A real robot is pushed by a hand.
    fn set_push(&mut self, _f: [f64; 2]) {}
    /// One period of wall-clock time has passed. A simulated robot integrates its physics over
    /// it with the torque last written; for hardware, time passes by itself.
    fn advance(&mut self, _h: f64) {}
    /// Once per tick, before `read`: a backend with a hardware watchdog reloads it here (the
    /// first call starts it). An error (the watchdog had expired, the card failed) latches
    /// [`Fault::Hardware`].
    fn heartbeat(&mut self) -> Result<(), RobotError> {
        Ok(())
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct RobotInfo {
    pub name: String,
    pub arm: ArmParams,
    pub virtual_push: bool,
}

/// The spin margin of the hybrid wait by default (µs): on the 2-core KVM guests this project
/// runs on (PREEMPT_DYNAMIC, SCHED_FIFO granted), a timer wakes a sleeping thread 57 µs late at
/// p50 and 0.4 ms at p99; sleeping to 250 µs before the deadline and spinning the rest leaves
/// the p99 at the machine's own descheduling (docs/benchmarks.md, "HIL timing"). It costs a quarter of a CPU
/// at 1 kHz; 0 turns spinning off (a shared laptop).
pub const DEFAULT_SPIN_US: u64 = 250;

/// The lease by default: a session whose client sent no authentic datagram for this long is
/// closed, and the robot is free for another client.
pub const DEFAULT_LEASE: Duration = Duration::from_secs(2);

/// At most this many handshakes wait for their client's first datagram at once.
const MAX_OFFERS: usize = 4;

/// The largest command delay (periods) a driver agrees to by default (`--max-delay`): 10 ms at
/// 1 kHz, a link of about 9 ms round trip. The controller's stability check
/// (`loop_delay_steps`) goes to 16 periods of delay in all, and a longer delay is seldom stable
/// with the paper's gains.
pub const DEFAULT_MAX_DELAY: u16 = 10;

/// No driver agrees to more than this many periods of command delay (it fits the Status's byte,
/// and the queue below holds every command a client sends over it).
pub const MAX_DELAY_LIMIT: u16 = 64;

/// Commands waiting for their tick at most; one more is rejected. A client sends one command per
/// step, so it has at most `delay + 1` in the queue; the rest of the room is for a key holder's
/// bursts, which are bounded here rather than allocated for.
const MAX_QUEUED: usize = 2 * MAX_DELAY_LIMIT as usize + 2;

/// How the driver runs.
#[derive(Debug, Clone)]
pub struct DriverConfig {
    /// Address to bind (127.0.0.1:0 picks a free loopback port).
    pub bind: SocketAddr,
    pub period: Duration,
    /// No valid command for this long while armed: zero torque, [`Fault::Watchdog`] latched.
    pub watchdog: Duration,
    /// A session closes when its client sends no authentic datagram for this long; until then
    /// it is the client's in every state, and every other Hello is refused. Longer than the
    /// watchdog, so that a silent client's robot has stopped long before its session ends.
    pub lease: Duration,
    pub limits: Limits,
    /// The pre-shared key, or [`Auth::Insecure`] (a simulated robot only).
    pub auth: Auth,
    /// Ask for SCHED_FIFO; without the privilege the loop runs at normal priority.
    pub realtime: bool,
    /// The hybrid wait's margin: sleep to this long before each deadline, spin the rest (zero:
    /// sleep to the deadline).
    pub spin: Duration,
    /// Pin the loop's thread to this CPU.
    pub cpu: Option<usize>,
    /// Lock the process's memory (mlockall), where that is safe ([`os::lock_memory`]).
    pub lock_memory: bool,
    /// Keep every applied command in the snapshot's log (tests), up to this many.
    pub record_applied: usize,
    /// When a joint's torque chatters at its limit: [`Fault::Chatter`] (`chatter.rs`).
    pub chatter: chatter::ChatterLimits,
    /// The largest command delay (periods) agreed at arming; an Arm asking for more is refused
    /// ([`Fault::Latency`]). `(max_delay + 1) · period` must be shorter than the watchdog.
    pub max_delay: u16,
}

impl Default for DriverConfig {
    /// A driver with a fresh random key: give [`DriverHandle::auth`] to an in-process client.
    fn default() -> Self {
        DriverConfig {
            bind: SocketAddr::from(([127, 0, 0, 1], 0)),
            period: Duration::from_millis(1),
            watchdog: Duration::from_millis(50),
            lease: DEFAULT_LEASE,
            limits: Limits::default(),
            auth: Auth::generate().expect("the system's random source"),
            realtime: true,
            spin: Duration::from_micros(DEFAULT_SPIN_US),
            cpu: None,
            lock_memory: true,
            record_applied: 0,
            chatter: chatter::ChatterLimits::default(),
            max_delay: DEFAULT_MAX_DELAY,
        }
    }
}

/// One applied command, as the driver's log keeps it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Applied {
    pub seq: u32,
    pub for_tick: u64,
    /// The tick at which it was applied (the start of the period it drove): `for_tick` plus the
    /// session's command delay.
    pub tick: u64,
    /// As commanded, and as written after the limits.
    pub u_cmd: [f64; 2],
    pub u: [f64; 2],
    pub f_ext: [f64; 2],
    /// How long after its tick it was applied (ns): when it came, for a command applied at once;
    /// the tick's own work, for a delayed one.
    pub after_tick_ns: u64,
}

/// What the operator at the driver may do (the CLI reads them from its stdin): never the
/// network's to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Operator {
    /// Engage the operator's e-stop: torque zero, latched until the operator releases it.
    EStop,
    /// Release the operator's e-stop and a session's, never the hardware's.
    Release,
    /// Close the session now (its client gets NoSession), so that another client may connect.
    Close,
}

/// What the driver exposes to its own process (the CLI, in-process tests) each tick.
#[derive(Debug, Clone, Default)]
pub struct Snapshot {
    pub state: DriverState,
    pub fault: Fault,
    /// [`estop`] bits of the e-stops engaged.
    pub estop: u8,
    pub counters: Counters,
    pub tick: u64,
    /// The tick at which the last fault latched, and the tick of the last applied command.
    pub fault_tick: u64,
    pub last_applied_tick: u64,
    /// Torque written to the robot now.
    pub torque: [f64; 2],
    pub last: Measurement,
    /// The session's id and client, when one holds the robot.
    pub session: Option<(u32, SocketAddr)>,
    /// The loop has set itself up (scheduling, pinning, memory) and runs.
    pub started: bool,
    /// How the loop runs: SCHED_FIFO, memory locked, pinned CPU, spin margin.
    pub host: HostInfo,
    /// Why memory locking or CPU pinning, when asked for, did not happen.
    pub host_notes: Vec<String>,
    /// SCHED_FIFO was granted.
    pub realtime: bool,
    /// Wake-up lateness of each tick after its deadline (ns), when `lateness` capture is on.
    pub lateness_ns: Vec<u64>,
    /// How long each of those ticks took, from the wake-up to the measurement sent and the
    /// snapshot about to be published (ns): the loop's own work, a simulated robot's included.
    pub tick_ns: Vec<u64>,
    /// Each missed deadline's [`MissTrace`], while capture is on.
    pub misses: Vec<MissTrace>,
    pub applied: Vec<Applied>,
    /// The command delay of the current arming (periods), and the round trip its client
    /// measured (µs).
    pub delay: u16,
    pub client_rtt_us: u32,
    /// The fate of the session's commands since it last armed.
    pub commands: CommandTally,
    /// The loop ended with this error.
    pub error: Option<String>,
    /// The robot's last I/O error, in its backend's words (the card's own message), and the
    /// tick it came at.
    pub robot_error: Option<(u64, String)>,
}

/// What the loop recorded since it last published, while capture is on.
#[derive(Default)]
struct Captured {
    lateness: Vec<u64>,
    tick: Vec<u64>,
    misses: Vec<MissTrace>,
}

/// A running driver (its own thread); dropping it stops the loop and zeroes the torque.
pub struct DriverHandle {
    addr: SocketAddr,
    auth: Auth,
    shared: Arc<Mutex<Snapshot>>,
    stop: Arc<AtomicBool>,
    capture: Arc<AtomicBool>,
    operator: Arc<Mutex<VecDeque<Operator>>>,
    thread: Option<JoinHandle<()>>,
}

impl DriverHandle {
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }
    /// The driver's key (its process holds it anyway), for an in-process client.
    pub fn auth(&self) -> &Auth {
        &self.auth
    }
    pub fn snapshot(&self) -> Snapshot {
        self.shared
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .clone()
    }
    /// Starts or stops recording each tick's wake-up lateness and duration (for the bench).
    pub fn capture_lateness(&self, on: bool) {
        self.capture.store(on, Ordering::Relaxed);
    }
    /// Clears the recorded lateness and applied-command log.
    pub fn clear_logs(&self) {
        let mut s = self.shared.lock().unwrap_or_else(|e| e.into_inner());
        s.lateness_ns.clear();
        s.tick_ns.clear();
        s.misses.clear();
        s.applied.clear();
    }
    /// A command of the operator at the driver, carried out before the next tick.
    pub fn operator(&self, cmd: Operator) {
        self.operator
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .push_back(cmd);
    }
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }
    /// Waits, at most `limit`, until the loop has set itself up; its snapshot then.
    pub fn wait_started(&self, limit: Duration) -> Snapshot {
        let t0 = std::time::Instant::now();
        loop {
            let s = self.snapshot();
            if s.started || s.error.is_some() || t0.elapsed() > limit || !self.is_running() {
                return s;
            }
            std::thread::sleep(Duration::from_millis(1));
        }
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
    let auth = cfg.auth.clone();
    let mut lp = DriverLoop::new(cfg, robot)?;
    let addr = lp.socket.local_addr()?;
    let shared = Arc::new(Mutex::new(Snapshot::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let capture = Arc::new(AtomicBool::new(false));
    let operator = Arc::new(Mutex::new(VecDeque::new()));
    let (s2, st2, c2, o2) = (
        shared.clone(),
        stop.clone(),
        capture.clone(),
        operator.clone(),
    );
    let thread = std::thread::Builder::new()
        .name("hil-driver".into())
        .spawn(move || {
            let r = lp.run(&st2, &s2, &c2, &o2);
            let mut s = s2.lock().unwrap_or_else(|e| e.into_inner());
            if let Err(e) = r {
                s.error = Some(e.to_string());
            }
        })?;
    Ok(DriverHandle {
        addr,
        auth,
        shared,
        stop,
        capture,
        operator,
        thread: Some(thread),
    })
}

/// One session, offered (a Welcome sent, the client's first datagram awaited), held, or
/// just closed (kept to tell its client so).
struct Session {
    id: u32,
    peer: SocketAddr,
    keys: KeyPair,
    rx: SeqWindow,
    tx_seq: u32,
    last_peer_ns: u64,
    /// When its client was last heard (an authentic, new datagram), or the offer made: the
    /// lease runs from here.
    heard_ns: u64,
}

/// Which session a datagram's id names, and so which key verifies it.
#[derive(Debug, Clone, Copy)]
enum Slot {
    Hello,
    Owner,
    Offer(usize),
    Closed,
}

struct DriverLoop<R: RobotDriver> {
    cfg: DriverConfig,
    chatter: chatter::ChatterDetector,
    robot: R,
    info: RobotInfo,
    socket: UdpSocket,
    period_ns: u64,
    watchdog_ns: u64,
    lease_ns: u64,
    h: f64,
    hello_keys: KeyPair,
    /// The handshake's cookies: only a fresh Hello counts (docs/hil-protocol.md, "The handshake").
    cookies: auth::CookieJar,
    /// The session that holds the robot.
    owner: Option<Session>,
    /// Handshakes waiting for their client's first datagram.
    offers: Vec<Session>,
    /// The session closed last, so that its client hears NoSession rather than silence.
    closed: Option<Session>,
    state: DriverState,
    fault: Fault,
    /// [`estop`] bits engaged.
    estop: u8,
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
    /// The command delay of this arming (periods) and the round trip the client measured (µs).
    delay: u64,
    client_rtt_us: u32,
    /// Commands received for a later tick (`for_tick + delay`), oldest first.
    queue: VecDeque<Queued>,
    /// The fate of the commands since the session last armed (in each Measurement).
    tally: CommandTally,
    /// Held periods and missed deadlines since the session last armed (in each Measurement).
    held_since_arm: u32,
    missed_since_arm: u32,
    host: HostInfo,
    host_notes: Vec<String>,
    pending_applied: Vec<Applied>,
    fault_tick: u64,
    last_applied_tick: u64,
    robot_error: Option<(u64, String)>,
}

/// A valid command waiting for its tick.
#[derive(Debug, Clone, Copy)]
struct Queued {
    seq: u32,
    for_tick: u64,
    /// `for_tick + delay`: the tick it is applied at, never earlier or later.
    at_tick: u64,
    u: [f64; 2],
    f_ext: [f64; 2],
}

fn invalid(msg: &str) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidInput, msg.to_owned())
}

impl<R: RobotDriver> DriverLoop<R> {
    fn new(cfg: DriverConfig, robot: R) -> io::Result<Self> {
        let period_ns = cfg.period.as_nanos() as u64;
        if !(10_000..=1_000_000_000).contains(&period_ns) {
            return Err(invalid("driver period must be between 10 µs and 1 s"));
        }
        let watchdog_ns = cfg.watchdog.as_nanos() as u64;
        if watchdog_ns < period_ns || watchdog_ns > u32::MAX as u64 {
            return Err(invalid(
                "watchdog must be at least one period and below 4.29 s",
            ));
        }
        let lease_ns = cfg.lease.as_nanos() as u64;
        if lease_ns <= watchdog_ns || cfg.lease.as_millis() > u32::MAX as u128 {
            return Err(invalid(
                "the lease must be longer than the watchdog (a silent client's robot stops \
                 before its session closes)",
            ));
        }
        if cfg.max_delay > MAX_DELAY_LIMIT {
            return Err(invalid(&format!(
                "the largest command delay is {MAX_DELAY_LIMIT} periods"
            )));
        }
        if (u64::from(cfg.max_delay) + 1) * period_ns >= watchdog_ns {
            return Err(invalid(
                "the largest command delay plus one period must be shorter than the watchdog (a \
                 delayed command must feed it before it trips)",
            ));
        }
        if cfg.spin.as_nanos() as u64 >= period_ns {
            return Err(invalid("the spin margin must be shorter than the period"));
        }
        if let Some(cpu) = cfg.cpu {
            if cpu >= os::online_cpus() {
                return Err(invalid(&format!(
                    "--cpu {cpu}: this machine has CPUs 0 to {}",
                    os::online_cpus() - 1
                )));
            }
        }
        let l = &cfg.limits;
        let positive = |v: &[f64; 2]| v.iter().all(|x| x.is_finite() && *x > 0.0);
        if !positive(&l.u_max)
            || !positive(&l.du_max)
            || !positive(&l.deflection_max)
            || !positive(&l.f_ext_max)
        {
            return Err(invalid("limits must be finite and positive"));
        }
        let info = robot.info();
        if !cfg.auth.is_secure() && !info.virtual_push {
            return Err(invalid(
                "an insecure link (no key) is only for a simulated robot: give the driver a key",
            ));
        }
        let cookies = auth::CookieJar::new().map_err(|e| invalid(&e.0))?;
        let chatter = chatter::ChatterDetector::new(cfg.chatter, period_ns as f64 * 1e-9)
            .map_err(|e| invalid(&e))?;
        let socket = UdpSocket::bind(cfg.bind)?;
        socket.set_nonblocking(true)?;
        Ok(DriverLoop {
            cookies,
            chatter,
            h: period_ns as f64 * 1e-9,
            period_ns,
            watchdog_ns,
            lease_ns,
            hello_keys: cfg.auth.hello_keys(),
            cfg,
            robot,
            info,
            socket,
            owner: None,
            offers: Vec::new(),
            closed: None,
            state: DriverState::Idle,
            fault: Fault::None,
            estop: 0,
            counters: Counters::default(),
            tick: 0,
            u_prev: [0.0; 2],
            u_now: [0.0; 2],
            period_flags: 0,
            fresh_this_period: false,
            applied_seq: 0,
            last_valid_ns: 0,
            last: Measurement::default(),
            delay: 0,
            client_rtt_us: 0,
            queue: VecDeque::with_capacity(MAX_QUEUED),
            tally: CommandTally::default(),
            held_since_arm: 0,
            missed_since_arm: 0,
            host: HostInfo::default(),
            host_notes: Vec::new(),
            pending_applied: Vec::new(),
            fault_tick: 0,
            last_applied_tick: 0,
            robot_error: None,
        })
    }

    /// Scheduling, pinning and memory, each as asked and as granted.
    fn set_up_host(&mut self) {
        if self.cfg.realtime {
            self.host.realtime = os::try_realtime(50);
        }
        if let Some(cpu) = self.cfg.cpu {
            match os::pin_to_cpu(cpu) {
                Ok(()) => self.host.cpu = Some(cpu as u16),
                Err(e) => self
                    .host_notes
                    .push(format!("not pinned to CPU {cpu}: {e}")),
            }
        }
        if self.cfg.lock_memory {
            match os::lock_memory() {
                Ok(()) => self.host.memory_locked = true,
                Err(e) => self.host_notes.push(format!("memory {e}")),
            }
        }
        self.host.spin_ns = self.cfg.spin.as_nanos() as u32;
    }

    fn run(
        &mut self,
        stop: &AtomicBool,
        shared: &Mutex<Snapshot>,
        capture: &AtomicBool,
        operator: &Mutex<VecDeque<Operator>>,
    ) -> io::Result<()> {
        self.set_up_host();
        self.zero_torque();
        let mut pacer = os::Pacer::new(self.cfg.spin.as_nanos() as u64)?;
        let fd = self.socket.as_raw_fd();
        let mut captured = Captured::default();
        self.publish(shared, &mut captured);
        let start = protocol::monotonic_ns();
        let result = loop {
            if stop.load(Ordering::Relaxed) {
                break Ok(());
            }
            let deadline = start + (self.tick + 1) * self.period_ns;
            let wait_from = protocol::monotonic_ns();
            let woke = match pacer.wait_until(
                deadline,
                fd,
                || self.drain_socket(),
                || stop.load(Ordering::Relaxed),
            ) {
                Ok(w) => w,
                Err(e) => break Err(e),
            };
            if woke.stopped {
                break Ok(());
            }
            let now = woke.now_ns;
            // The clock says how many deadlines passed: more than one when the OS kept the loop
            // from running (each overslept one counted as missed).
            let passed = (now - start) / self.period_ns;
            let n = passed - self.tick;
            self.counters.missed_deadlines += n - 1;
            let cmds: Vec<Operator> = operator
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .drain(..)
                .collect();
            for c in cmds {
                self.operator_command(c);
            }
            self.run_tick(n);
            if capture.load(Ordering::Relaxed) {
                captured
                    .lateness
                    .push(now - (start + passed * self.period_ns));
                captured.tick.push(protocol::monotonic_ns() - now);
                if n > 1 {
                    captured
                        .misses
                        .push(MissTrace::of(deadline, wait_from, &woke));
                }
            }
            self.publish(shared, &mut captured);
        };
        self.zero_torque();
        self.robot.disable();
        self.publish(shared, &mut captured);
        result
    }

    fn publish(&mut self, shared: &Mutex<Snapshot>, captured: &mut Captured) {
        let mut s = shared.lock().unwrap_or_else(|e| e.into_inner());
        s.state = self.state;
        s.fault = self.fault;
        s.estop = self.estop;
        s.counters = self.counters;
        s.counters.queued = self.queue.len() as u64;
        s.delay = self.delay as u16;
        s.client_rtt_us = self.client_rtt_us;
        s.commands = self.tally;
        s.tick = self.tick;
        s.fault_tick = self.fault_tick;
        s.last_applied_tick = self.last_applied_tick;
        if s.robot_error != self.robot_error {
            s.robot_error = self.robot_error.clone();
        }
        s.torque = self.u_now;
        s.last = self.last;
        s.session = self.owner.as_ref().map(|o| (o.id, o.peer));
        s.started = true;
        s.host = self.host;
        if s.host_notes.len() != self.host_notes.len() {
            s.host_notes = self.host_notes.clone();
        }
        s.realtime = self.host.realtime;
        s.lateness_ns.append(&mut captured.lateness);
        s.tick_ns.append(&mut captured.tick);
        s.misses.append(&mut captured.misses);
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

    /// Keeps a robot I/O error's message for the snapshot.
    fn robot_failed(&mut self, e: &RobotError) {
        self.robot_error = Some((self.tick, e.0.clone()));
    }

    fn latch(&mut self, fault: Fault) {
        if self.state != DriverState::Faulted {
            self.counters.faults += 1;
        }
        self.drop_queue();
        self.state = DriverState::Faulted;
        self.fault = fault;
        self.fault_tick = self.tick;
        self.zero_torque();
        self.robot.disable();
    }

    fn operator_command(&mut self, c: Operator) {
        match c {
            Operator::EStop => {
                self.estop |= estop::OPERATOR;
                self.latch(Fault::EStop);
            }
            Operator::Release => self.estop &= !(estop::OPERATOR | estop::NETWORK),
            Operator::Close => self.close_session(),
        }
    }

    /// Ends the session that holds the robot: torque zero and the power stage disabled, the
    /// robot free for another client. A latched fault and the e-stops stay as they are (the
    /// next session sees them).
    fn close_session(&mut self) {
        let Some(s) = self.owner.take() else {
            return;
        };
        if self.state != DriverState::Faulted {
            self.state = DriverState::Idle;
        }
        // An e-stop whose session is gone is orphaned: the next key holder cannot know why it
        // was pressed, so it becomes the operator's, released at the driver by a person
        // (docs/hil-protocol.md, "E-stop").
        if self.estop & estop::NETWORK != 0 {
            self.estop = (self.estop & !estop::NETWORK) | estop::OPERATOR;
        }
        self.drop_queue();
        self.zero_torque();
        self.robot.disable();
        self.closed = Some(s);
    }

    /// The queued commands will find the robot not armed at their tick: rejected, as a command
    /// that arrives while not armed is.
    pub(super) fn drop_queue(&mut self) {
        let n = self.queue.len() as u64;
        self.queue.clear();
        self.counters.rejected += n;
        self.counters.commands_rejected += n;
        self.tally.rejected = self.tally.rejected.saturating_add(n as u32);
    }

    /// At the start of the period after tick `self.tick`: the queued commands of this tick are
    /// applied, in the order they came; those of a tick the loop overslept missed it, and are
    /// late (never applied later than their tick).
    pub(super) fn apply_due(&mut self) {
        while let Some(q) = self.queue.front().copied() {
            if q.at_tick > self.tick {
                break;
            }
            self.queue.pop_front();
            if q.at_tick < self.tick {
                self.count_late_command();
            } else {
                self.apply(q);
            }
        }
    }

    pub(super) fn count_late_command(&mut self) {
        self.counters.late += 1;
        self.counters.commands_late += 1;
        self.tally.late = self.tally.late.saturating_add(1);
    }

    fn run_tick(&mut self, expirations: u64) {
        self.tick_body(expirations);
        // The measurement of this tick is out: the commands of this tick drive its period.
        if self.state == DriverState::Armed {
            self.apply_due();
        }
    }

    fn tick_body(&mut self, expirations: u64) {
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
                self.held_since_arm = self.held_since_arm.saturating_add(held as u32);
            }
            self.missed_since_arm = self
                .missed_since_arm
                .saturating_add((expirations - 1) as u32);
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

        // The lease: a client silent for that long has left; the robot is free again.
        if self
            .owner
            .as_ref()
            .is_some_and(|o| now.saturating_sub(o.heard_ns) > self.lease_ns)
        {
            self.counters.expired += 1;
            self.close_session();
        }
        let lease_ns = self.lease_ns;
        self.offers
            .retain(|o| now.saturating_sub(o.heard_ns) <= lease_ns);

        // The hardware's watchdog first: a card whose watchdog expired has cut its outputs.
        if let Err(e) = self.robot.heartbeat() {
            self.robot_failed(&e);
            self.latch(Fault::Hardware);
        }
        let reading = self.robot.read();
        if let Err(e) = &reading {
            self.robot_failed(e);
        }
        // The hardware e-stop is the hardware's: engaged while its input says so, released
        // only when the input clears.
        if self.robot.estop_engaged() {
            self.estop |= estop::HARDWARE;
        } else {
            self.estop &= !estop::HARDWARE;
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
        if self.estop != 0 && !(self.state == DriverState::Faulted && self.fault == Fault::EStop) {
            self.latch(Fault::EStop);
        }
        let armed = self.state == DriverState::Armed;
        let t = self.tick as f64 * self.h;
        let chatter = self
            .chatter
            .update(armed, t, applied_torque, self.cfg.limits.u_max);
        if armed {
            if now.saturating_sub(self.last_valid_ns) > self.watchdog_ns {
                self.latch(Fault::Watchdog);
            } else if self.deflection_exceeded(&sensors) {
                self.latch(Fault::Deflection);
            } else if chatter.is_some() {
                self.latch(Fault::Chatter);
            }
        }
        if self.state != DriverState::Armed && self.u_now != [0.0; 2] {
            self.zero_torque();
        }
        self.send_measurement(Some(sensors), applied_torque, period_flags, now);
    }

    fn deflection_exceeded(&self, s: &Sensors) -> bool {
        (0..2).any(|i| (s.theta_m[i] - s.theta[i]).abs() > self.cfg.limits.deflection_max[i])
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
            held: self.held_since_arm,
            missed: self.missed_since_arm,
            delay: self.delay as u16,
            commands: self.tally,
            u_applied,
            ..self.last
        };
        if let Some(s) = sensors {
            m.theta = s.theta;
            m.dtheta = s.dtheta;
            m.theta_m = s.theta_m;
            m.dtheta_m = s.dtheta_m;
            m.force = s.f;
            m.p = self.info.arm.tip(&Vec2(s.theta)).0;
        }
        self.last = m;
        self.send(Slot::Owner, Body::Measurement(m));
    }
}
