//! The co-simulation side of the HIL link: the model object behind the FlexibleJointArmHIL FMU.
//! It holds the plant's inputs and outputs; each step sends `u` to the driver and waits, never
//! longer than its timeout, for the measurement of the tick that ends the step.
//!
//! Every datagram it sends carries the tag of the session's key, and it drops every datagram
//! whose tag does not verify (docs/hil-protocol.md, "Authentication").

use super::auth::{self, Auth, KeyPair, Nonce};
use super::os;
pub use super::protocol::DriverStatus;
use super::protocol::{
    self, capabilities, Body, CommandTally, DriverState, Fault, Header, HostInfo, Kind, Limits,
    LinkCounters, Measurement, SeqWindow, MAX_DATAGRAM,
};
use crate::model::Signals;
use std::collections::VecDeque;
use std::io;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::os::fd::AsRawFd;
use std::time::Duration;

mod link;

/// The adapter's parameters (the FMU's `driver_host`, `driver_port`, `timeout`, `realtime`,
/// `key_file` or `insecure`).
#[derive(Debug, Clone, PartialEq)]
pub struct AdapterConfig {
    pub host: String,
    pub port: u16,
    /// The longest any call waits for the driver, a whole doStep included (pacing too).
    pub timeout: Duration,
    /// doStep keeps the robot's pace: it ends when the driver's measurement of the tick of
    /// t + h is in, so that the driver's ticks pace the co-simulation (never a wall clock
    /// anchored once). The robot cannot be outrun, so `false` paces the same way; it is kept
    /// for the masters that set it.
    pub realtime: bool,
    /// The driver's pre-shared key, or [`Auth::Insecure`] (a simulated robot only).
    pub auth: Auth,
    /// Agree on at least this command delay (periods), whatever the round trip asks for: a
    /// loop delay that is the same on every link, for repeatable experiments.
    pub min_delay: u16,
}

impl AdapterConfig {
    /// The defaults (127.0.0.1:47000, 100 ms, real-time pacing) with the driver's key.
    pub fn new(auth: Auth) -> Self {
        AdapterConfig {
            host: "127.0.0.1".into(),
            port: 47_000,
            timeout: Duration::from_millis(100),
            realtime: true,
            auth,
            min_delay: 0,
        }
    }
}

/// What went wrong, worded for the log line a co-simulation user reads.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HilError {
    #[error("bad parameter: {0}")]
    Param(String),
    #[error("network: {0}")]
    Io(String),
    #[error(
        "no answer from the driver at {addr} to {what} within {timeout_ms} ms (is it running, \
         and does it have the same key file? a driver drops every datagram whose key differs)"
    )]
    Timeout {
        addr: SocketAddr,
        what: &'static str,
        timeout_ms: u128,
    },
    #[error("the driver refused {what}: {reason}")]
    Refused { what: &'static str, reason: Fault },
    #[error("the driver at {0} is gone (connection refused: no process on that port)")]
    DriverGone(SocketAddr),
    #[error(
        "the link's round trip is {rtt_ms:.3} ms (the longest of {probes} probes at arming): a \
         command needs a delay of {need} driver periods to arrive before its tick, beyond the \
         driver's budget of {max} (its --max-delay){by}; not armed, rather than left to trip \
         the watchdog"
    )]
    Latency {
        rtt_ms: f64,
        probes: usize,
        need: u64,
        max: u16,
        /// Who refused: the adapter, from the Welcome's budget, or the driver.
        by: &'static str,
    },
}

/// The outcome of a step, mapped by the FMU to fmi2OK, fmi2Discard, fmi2Error.
#[derive(Debug, Clone, PartialEq)]
pub enum StepStatus {
    Ok,
    /// The step completed with the measurement of t + h, and the link did something the user
    /// may want to know: the command was not applied in time and the driver held the previous
    /// torque, or the co-simulation ran behind the robot. Expected events of normal operation
    /// (counted in [`LinkStats`]), not failures.
    Noted(String),
    /// No measurement within the timeout; outputs keep the last measurement. A retry is
    /// possible.
    Discard(String),
    /// The driver faulted, closed the session or is gone; the session is over until it is
    /// re-armed.
    Error(String),
}

/// The adapter's own counters of what it received and did not use.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AdapterCounters {
    /// Counted as the driver counts them.
    pub link: LinkCounters,
    /// Measurements of ticks before the one a step waited for (intermediate ticks of a long
    /// step, or ones that arrived after the step gave up on them).
    pub superseded: u64,
    pub timeouts: u64,
    /// Steps whose command the driver did not apply in time.
    pub not_applied: u64,
    /// Steps that ended on a later tick than t + h (the co-simulation behind the robot).
    pub overruns: u64,
}

/// The link's diagnostics since arming (the FMU's outputs `commands_sent`, `commands_applied`,
/// `late_commands`, `lost_commands`, `rejected_commands`, `pending_commands`, `command_delay`,
/// `arming_rtt`, `held_periods`, `missed_deadlines`, `overruns`, `link_rtt`).
///
/// They add up: `commands_sent = commands_applied + late_commands + lost_commands +
/// rejected_commands + pending_commands`, the applied, late and rejected ones as the driver
/// counts them in its newest measurement.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkStats {
    /// Commands sent since arming, one per step.
    pub commands_sent: u64,
    /// Applied by the driver at their tick (the driver's count).
    pub commands_applied: u64,
    /// Dropped by the driver because their tick had passed when they came, or a newer command
    /// had overtaken them (the driver's count).
    pub late_commands: u64,
    /// Sent, due (the driver has reported their tick), and never received by the driver: lost
    /// on the link (or still on it: such a command, when it comes, is late).
    pub lost_commands: u64,
    /// Dropped by the driver as invalid or while not armed (the driver's count).
    pub rejected_commands: u64,
    /// Sent and not yet due: their tick, `for_tick + command_delay`, is still to come in the
    /// measurements (at most about `command_delay / n + 1` for a step of n periods).
    pub pending_commands: u64,
    /// The command delay agreed at arming (driver periods).
    pub command_delay: u64,
    /// The longest round trip of the probes at arming (s), from which the delay was agreed.
    pub arming_rtt: f64,
    /// Driver periods run on a held torque (the driver's count, from its measurements).
    pub held_periods: u32,
    /// Deadlines the driver's loop missed (the driver's count).
    pub missed_deadlines: u32,
    /// Steps that ended on a later driver tick than t + h.
    pub overruns: u64,
    /// From sending a recent command to receiving the newest measurement, which echoes it (s):
    /// the link's round trip plus the wait for the driver's tick. 0 until known.
    pub link_rtt: f64,
}

/// The plant's outputs (docs/interface.md, FlexibleJointArm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlantOutputs {
    /// The arm's signals. The driver measures no force rate: `df` is 0, which the controller
    /// reads as unknown.
    pub signals: Signals,
    /// End-effector position from the encoders (m).
    pub p: [f64; 2],
}

/// What the Welcome told about the driver.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverInfo {
    pub period: Duration,
    pub watchdog: Duration,
    pub lease: Duration,
    pub limits: Limits,
    pub virtual_push: bool,
    pub host: HostInfo,
    /// The largest command delay (periods) the driver agrees to.
    pub max_delay: u16,
}

/// Latency probes (Ping) at arming: the longest round trip of these sets the command delay.
/// Sixteen make the longest of a link with 2 ms ± 1 ms each way at least 5 ms 7 times in 8.
pub const RTT_PROBES: usize = 16;

/// The command delay (driver periods) for a link whose longest measured round trip is `rtt_ns`:
/// a command answering tick k leaves the client a round trip after the driver sent tick k, plus
/// the master's step, and must reach the driver before it runs tick k + d + 1. The margin over
/// the measured round trip (a fifth of it, plus 0.2 ms for the master's step and the hosts'
/// scheduling) covers the jitter that the probes did not see.
pub fn command_delay_for(rtt_ns: u64, period_ns: u64) -> u64 {
    let need = rtt_ns + rtt_ns / 5 + 200_000;
    need.div_ceil(period_ns.max(1)).saturating_sub(1)
}

/// A connected, possibly armed, session with a driver.
pub struct HilAdapter {
    cfg: AdapterConfig,
    sock: UdpSocket,
    peer: SocketAddr,
    hello_keys: KeyPair,
    /// The nonce of the Hello in flight, while no session is open.
    hello_nonce: Nonce,
    /// The session's keys, from the Welcome; the session id and its keys are adopted together.
    keys: Option<KeyPair>,
    session: u32,
    /// The keys of a Welcome that answered the Hello in flight, not yet adopted.
    offered: Option<(u32, KeyPair)>,
    tx_seq: u32,
    rx: SeqWindow,
    last_peer_ns: u64,
    info: DriverInfo,
    last: Option<Measurement>,
    armed: bool,
    /// The command delay agreed at arming (periods).
    delay: u64,
    /// The `for_tick` and `send_ns` of each command sent that is not yet due, oldest first (see
    /// [`LinkStats::pending_commands`]).
    undue: VecDeque<(u64, u64)>,
    /// The driver tick of the first armed measurement, at co-simulation time `t_start`.
    k0: u64,
    t_start: f64,
    f_ext: [f64; 2],
    counters: AdapterCounters,
    stats: LinkStats,
}

// A datagram lives on the stack for the moment it is handled; boxing it would allocate for each.
#[allow(clippy::large_enum_variant)]
enum Event {
    Datagram(protocol::Datagram),
    Timeout,
}

impl HilAdapter {
    /// Opens a session: Hello → Welcome → the first datagram in the session, retried within the
    /// timeout against loss.
    pub fn connect(cfg: AdapterConfig) -> Result<Self, HilError> {
        if cfg.timeout.is_zero() || cfg.timeout > Duration::from_secs(3600) {
            return Err(HilError::Param(
                "timeout must be above 0 and at most 3600 s".into(),
            ));
        }
        let peer = (cfg.host.as_str(), cfg.port)
            .to_socket_addrs()
            .map_err(|e| HilError::Param(format!("driver_host {:?}: {e}", cfg.host)))?
            .next()
            .ok_or_else(|| {
                HilError::Param(format!("driver_host {:?} resolves to nothing", cfg.host))
            })?;
        let local: SocketAddr = if peer.is_ipv4() {
            ([0, 0, 0, 0], 0).into()
        } else {
            (std::net::Ipv6Addr::UNSPECIFIED, 0).into()
        };
        let io = |e: io::Error| HilError::Io(e.to_string());
        let sock = UdpSocket::bind(local).map_err(io)?;
        // Connected: the kernel drops datagrams from any other source, and reports a vanished
        // driver (ICMP port unreachable) as ECONNREFUSED.
        sock.connect(peer).map_err(io)?;
        sock.set_nonblocking(true).map_err(io)?;
        let mut a = HilAdapter {
            hello_keys: cfg.auth.hello_keys(),
            cfg,
            sock,
            peer,
            hello_nonce: [0; auth::NONCE_LEN],
            keys: None,
            session: 0,
            offered: None,
            tx_seq: 0,
            rx: SeqWindow::default(),
            last_peer_ns: 0,
            info: DriverInfo {
                period: Duration::ZERO,
                watchdog: Duration::ZERO,
                lease: Duration::ZERO,
                limits: Limits::default(),
                virtual_push: false,
                host: HostInfo::default(),
                max_delay: 0,
            },
            last: None,
            armed: false,
            delay: 0,
            undue: VecDeque::new(),
            k0: 0,
            t_start: 0.0,
            f_ext: [0.0; 2],
            counters: AdapterCounters::default(),
            stats: LinkStats::default(),
        };
        a.handshake()?;
        Ok(a)
    }

    /// Arms the robot (or re-arms it after a fault) and takes its first armed measurement as
    /// the outputs at co-simulation time `t_start`. A session that the driver closed meanwhile
    /// (its lease ran out while the co-simulation was idle) is opened anew first.
    ///
    /// Before the Arm, [`RTT_PROBES`] pings measure the link's round trip, and the Arm asks for
    /// the command delay it needs ([`command_delay_for`]); a link beyond the driver's budget is
    /// refused here, with its round trip ([`HilError::Latency`]).
    pub fn arm(&mut self, t_start: f64) -> Result<(), HilError> {
        self.armed = false;
        let mut reopened = false;
        'session: loop {
            let rtt_ns = match self.probe_rtt() {
                Ok(r) => r,
                Err(HilError::Refused {
                    reason: Fault::NoSession,
                    ..
                }) if !reopened => {
                    reopened = true;
                    self.handshake()?;
                    continue 'session;
                }
                Err(e) => return Err(e),
            };
            let period_ns = self.info.period.as_nanos() as u64;
            let need = command_delay_for(rtt_ns, period_ns).max(self.cfg.min_delay.into());
            let max = self.info.max_delay;
            let latency = |by| HilError::Latency {
                rtt_ms: rtt_ns as f64 * 1e-6,
                probes: RTT_PROBES,
                need,
                max,
                by,
            };
            if need > u64::from(self.info.max_delay) {
                return Err(latency(""));
            }
            let deadline = protocol::monotonic_ns() + self.timeout_ns();
            let retry = (self.timeout_ns() / 5).max(1_000_000);
            let mut armed = false;
            loop {
                if !armed {
                    self.send(Body::Arm {
                        delay: need as u16,
                        rtt_us: u32::try_from(rtt_ns / 1000).unwrap_or(u32::MAX),
                    });
                }
                let until = (protocol::monotonic_ns() + retry).min(deadline);
                while let Event::Datagram(d) = self.next(until)? {
                    match d.body {
                        Body::Status(DriverStatus {
                            state: DriverState::Armed,
                            ..
                        }) => armed = true,
                        Body::Refused {
                            reason: Fault::NoSession,
                            ..
                        } if !reopened => {
                            reopened = true;
                            self.handshake()?;
                            continue 'session;
                        }
                        Body::Refused {
                            request,
                            reason: Fault::Latency,
                            ..
                        } if request == Kind::Arm as u8 => {
                            return Err(latency(" (the driver refused the Arm)"))
                        }
                        Body::Refused {
                            request, reason, ..
                        } if request == Kind::Arm as u8 => {
                            return Err(HilError::Refused {
                                what: "to arm",
                                reason,
                            })
                        }
                        // The first armed measurement says which delay the driver agreed to:
                        // the one asked for, or this is not the arming we asked for.
                        Body::Measurement(m) if m.state == DriverState::Armed => {
                            if u64::from(m.delay) != need {
                                return Err(HilError::Io(format!(
                                    "the driver armed with a command delay of {} periods, not \
                                     the {need} asked for",
                                    m.delay
                                )));
                            }
                            self.last = Some(m);
                            self.armed = true;
                            self.delay = need;
                            self.undue.clear();
                            self.k0 = m.tick;
                            self.t_start = t_start;
                            self.stats = LinkStats {
                                command_delay: need,
                                arming_rtt: rtt_ns as f64 * 1e-9,
                                ..LinkStats::default()
                            };
                            return Ok(());
                        }
                        _ => {}
                    }
                }
                if protocol::monotonic_ns() >= deadline {
                    return Err(self.timeout_error("arming"));
                }
            }
        }
    }

    /// The longest round trip of [`RTT_PROBES`] pings (ns). They go out a quarter of a
    /// millisecond apart rather than one after another's answer, so that arming takes about one
    /// round trip however slow the link; a lost one is sent again. The timeout runs from the
    /// last answer, as it would for probes one after another: a lossy link takes longer, a dead
    /// one fails within the timeout.
    fn probe_rtt(&mut self) -> Result<u64, HilError> {
        const SPACING_NS: u64 = 250_000;
        let mut deadline = protocol::monotonic_ns() + self.timeout_ns();
        let retry = (self.timeout_ns() / 5).max(1_000_000);
        // The send time of each probe in flight, and how many have been answered.
        let mut in_flight: Vec<u64> = Vec::with_capacity(RTT_PROBES);
        let (mut answered, mut started, mut longest) = (0, 0, 0);
        let mut next_send = protocol::monotonic_ns();
        while answered < RTT_PROBES {
            let now = protocol::monotonic_ns();
            if now >= deadline {
                return Err(self.timeout_error("the round-trip probes of arming (Ping)"));
            }
            // Probes unanswered for the retry interval are lost: their places go out again.
            let before = in_flight.len();
            in_flight.retain(|&sent| now - sent < retry);
            started -= before - in_flight.len();
            if started < RTT_PROBES && now >= next_send {
                in_flight.push(self.send(Body::Ping));
                started += 1;
                next_send = now + SPACING_NS;
            }
            let until = if started < RTT_PROBES {
                next_send
            } else {
                (now + retry).min(deadline)
            };
            while let Event::Datagram(d) = self.next(until)? {
                match d.body {
                    Body::Pong => {
                        if let Some(i) = in_flight.iter().position(|&s| s == d.header.echo_ns) {
                            let sent = in_flight.swap_remove(i);
                            let now = protocol::monotonic_ns();
                            longest = longest.max(now - sent);
                            answered += 1;
                            deadline = now + self.timeout_ns();
                        }
                    }
                    Body::Refused {
                        reason: Fault::NoSession,
                        ..
                    } => {
                        return Err(HilError::Refused {
                            what: "a ping",
                            reason: Fault::NoSession,
                        })
                    }
                    _ => {}
                }
                if answered == RTT_PROBES {
                    break;
                }
            }
        }
        Ok(longest)
    }

    /// Takes the driver's next measurement, armed or not (outputs before arming).
    pub fn refresh(&mut self) -> Result<(), HilError> {
        let deadline = protocol::monotonic_ns() + self.timeout_ns();
        while let Event::Datagram(d) = self.next(deadline)? {
            if let Body::Measurement(m) = d.body {
                self.last = Some(m);
                return Ok(());
            }
        }
        Err(self.timeout_error("a measurement"))
    }

    /// Disarms (zero torque); the session stays open for a later `arm`.
    pub fn disarm(&mut self) {
        self.armed = false;
        self.send(Body::Disarm);
    }

    /// Latches the driver's software e-stop.
    pub fn estop(&mut self) {
        self.armed = false;
        self.send(Body::EStop);
    }

    /// Releases the e-stop this session engaged; the robot stays disarmed until `arm`. The
    /// operator's and the hardware's e-stops are theirs to release: the driver answers
    /// Refused(EStop) while one is engaged.
    pub fn release(&mut self) {
        self.send(Body::Release);
    }

    /// Closes the session (Bye): torque zero, the robot free for another client. Waits for the
    /// driver's answer within the timeout, retrying against loss.
    pub fn close(&mut self) -> Result<(), HilError> {
        if self.session == 0 {
            return Ok(());
        }
        self.settle();
        self.armed = false;
        let deadline = protocol::monotonic_ns() + self.timeout_ns();
        let retry = (self.timeout_ns() / 5).max(1_000_000);
        let result = loop {
            self.send(Body::Bye);
            let until = (protocol::monotonic_ns() + retry).min(deadline);
            let mut answered = false;
            while let Event::Datagram(d) = self.next(until)? {
                if matches!(
                    d.body,
                    Body::Status(_)
                        | Body::Refused {
                            reason: Fault::NoSession,
                            ..
                        }
                ) {
                    answered = true;
                    break;
                }
            }
            if answered {
                break Ok(());
            }
            if protocol::monotonic_ns() >= deadline {
                break Err(self.timeout_error("Bye"));
            }
        };
        self.session = 0;
        self.keys = None;
        result
    }

    /// With a command delay, the last steps' commands are still to be applied when the
    /// co-simulation ends: they answered the robot's measurements, so the robot runs them, and
    /// the session closes after their ticks (within the timeout), with every command counted.
    fn settle(&mut self) {
        let Some(&(last_for_tick, _)) = self.undue.back().filter(|_| self.armed) else {
            return;
        };
        let due = last_for_tick + self.delay;
        let deadline = protocol::monotonic_ns() + self.timeout_ns();
        while self
            .last
            .is_some_and(|m| m.tick <= due && m.state == DriverState::Armed)
        {
            match self.next(deadline) {
                Ok(Event::Datagram(protocol::Datagram {
                    body: Body::Measurement(m),
                    ..
                })) => {
                    self.last = Some(m);
                    self.account(&m);
                }
                Ok(Event::Datagram(_)) => {}
                Ok(Event::Timeout) | Err(_) => return,
            }
        }
    }

    /// The driver's state, e-stops, host and counters.
    pub fn driver_status(&mut self) -> Result<DriverStatus, HilError> {
        let deadline = protocol::monotonic_ns() + self.timeout_ns();
        let retry = (self.timeout_ns() / 5).max(1_000_000);
        loop {
            self.send(Body::StatusRequest);
            let until = (protocol::monotonic_ns() + retry).min(deadline);
            while let Event::Datagram(d) = self.next(until)? {
                match d.body {
                    Body::Status(status) => return Ok(status),
                    Body::Refused {
                        reason: Fault::NoSession,
                        ..
                    } => {
                        return Err(HilError::Refused {
                            what: "a status request",
                            reason: Fault::NoSession,
                        })
                    }
                    _ => {}
                }
            }
            if protocol::monotonic_ns() >= deadline {
                return Err(self.timeout_error("a status request"));
            }
        }
    }

    /// One latency probe: the round trip of a Ping through the driver's loop.
    pub fn ping(&mut self) -> Result<Duration, HilError> {
        let sent = self.send(Body::Ping);
        let deadline = protocol::monotonic_ns() + self.timeout_ns();
        while let Event::Datagram(d) = self.next(deadline)? {
            if d.body == Body::Pong && d.header.echo_ns == sent {
                return Ok(Duration::from_nanos(protocol::monotonic_ns() - sent));
            }
        }
        Err(self.timeout_error("a ping"))
    }

    /// Sets the virtual push (the FMU's `F_ext`).
    pub fn set_push(&mut self, f: [f64; 2]) {
        self.f_ext = f;
    }

    /// Sends `u` for the step [t, t + h] and waits for the measurement of the driver tick at
    /// t + h, robot time counted from arming; returns at once when the robot is already past it
    /// (the co-simulation catching up after a stall or a lost measurement).
    pub fn do_step(&mut self, t: f64, h: f64, u: [f64; 2]) -> StepStatus {
        let status = self.step(t, h, u);
        // The counters add up after every step, one that failed too: its command is pending
        // until the measurements report its tick.
        if let Some(m) = self.last {
            self.account(&m);
        }
        status
    }

    fn step(&mut self, t: f64, h: f64, u: [f64; 2]) -> StepStatus {
        let start = protocol::monotonic_ns();
        let deadline = start + self.timeout_ns();
        let Some(last) = self.last.filter(|_| self.armed) else {
            return StepStatus::Error(
                "the robot is not armed (a fault ended the session, or it was never armed)".into(),
            );
        };
        let period_ns = self.info.period.as_nanos() as f64;
        let ticks = (h * 1e9 / period_ns).round();
        if !(h.is_finite()
            && ticks >= 1.0
            && (ticks * period_ns - h * 1e9).abs() < 1e-3 * period_ns)
        {
            return StepStatus::Error(format!(
                "step size {h} s is not a positive multiple of the driver period {} s",
                period_ns * 1e-9
            ));
        }
        if ticks * period_ns >= self.timeout_ns() as f64 {
            return StepStatus::Error(format!(
                "step size {h} s needs a timeout longer than the step (timeout {} s)",
                self.cfg.timeout.as_secs_f64()
            ));
        }
        if !u.iter().chain(self.f_ext.iter()).all(|v| v.is_finite()) {
            return StepStatus::Error(format!(
                "non-finite input u = {u:?}, F_ext = {:?}",
                self.f_ext
            ));
        }
        let f_max = self.info.limits.f_ext_max;
        if (0..2).any(|i| self.f_ext[i].abs() > f_max[i]) {
            return StepStatus::Error(format!(
                "F_ext = {:?} N is beyond the driver's push limit f_ext_max = {f_max:?} N (it \
                 would reject the command); keep the push within it, or start the driver with a \
                 larger --f-ext-max",
                self.f_ext
            ));
        }
        // Co-simulation time is robot time since arming: a step waits for the tick of t + h,
        // so a lost measurement or a stalled master never shifts the one against the other.
        let since = t + h - self.t_start;
        if !(since.is_finite() && since > 0.0) {
            return StepStatus::Error(format!(
                "t = {t} s is before the arming time {} s",
                self.t_start
            ));
        }
        let target = self.k0 + (since * 1e9 / period_ns).round() as u64;
        let sent_ns = self.send(Body::Command {
            for_tick: last.tick,
            u,
            f_ext: self.f_ext,
        });
        self.stats.commands_sent += 1;
        self.undue.push_back((last.tick, sent_ns));
        let mut m = last;
        let mut m_echo = 0;
        while m.tick < target {
            let d = match self.next(deadline) {
                Ok(Event::Datagram(d)) => d,
                Ok(Event::Timeout) => {
                    self.counters.timeouts += 1;
                    return StepStatus::Discard(format!(
                        "t = {t:.6} s: no measurement of driver tick {target} from {} within the {} ms timeout (driver stopped, unreachable, or the link drops datagrams); outputs keep tick {}",
                        self.peer,
                        self.cfg.timeout.as_millis(),
                        last.tick
                    ));
                }
                Err(e) => return self.lost(t, e),
            };
            match d.body {
                Body::Measurement(newer) => {
                    if newer.tick < target && newer.state == DriverState::Armed {
                        self.counters.superseded += 1;
                    }
                    m = newer;
                    m_echo = d.header.echo_ns;
                    if m.state != DriverState::Armed {
                        return self.faulted(t, m);
                    }
                }
                Body::Refused {
                    reason: Fault::NoSession,
                    ..
                } => return self.closed_by_driver(t),
                _ => {}
            }
        }
        // After a stall of the master, newer measurements may be queued behind this one: the
        // outputs must be the robot's newest state, and its newest state may be a fault.
        loop {
            match self.next(0) {
                Ok(Event::Datagram(protocol::Datagram {
                    body: Body::Measurement(newer),
                    header,
                })) => {
                    self.counters.superseded += 1;
                    m = newer;
                    m_echo = header.echo_ns;
                }
                Ok(Event::Datagram(protocol::Datagram {
                    body:
                        Body::Refused {
                            reason: Fault::NoSession,
                            ..
                        },
                    ..
                })) => return self.closed_by_driver(t),
                Ok(Event::Datagram(_)) => {}
                Ok(Event::Timeout) => break,
                Err(e) => return self.lost(t, e),
            }
        }
        if m.state != DriverState::Armed {
            return self.faulted(t, m);
        }
        self.last = Some(m);
        self.stats.held_periods = m.held;
        self.stats.missed_deadlines = m.missed;
        // The newest measurement echoes the newest datagram the driver had: with a command
        // delay, one of the commands still pending (this step's on a fast link).
        if m_echo != 0 && self.undue.iter().any(|&(_, sent)| sent == m_echo) {
            self.stats.link_rtt = protocol::monotonic_ns().saturating_sub(m_echo) as f64 * 1e-9;
        }
        let before = self.stats;
        self.account(&m);
        let mut notes = Vec::new();
        let dropped = |now: u64, was: u64| now.saturating_sub(was);
        let late = dropped(self.stats.late_commands, before.late_commands);
        let lost = dropped(self.stats.lost_commands, before.lost_commands);
        let rejected = dropped(self.stats.rejected_commands, before.rejected_commands);
        if late + lost + rejected > 0 {
            self.counters.not_applied += late + lost + rejected;
            notes.push(format!(
                "{late} command(s) came after their tick (late), {lost} never reached the driver \
                 (lost), {rejected} were rejected: the driver held the previous torque"
            ));
        }
        if m.tick > target {
            self.counters.overruns += 1;
            self.stats.overruns += 1;
            let behind = m.tick - target;
            notes.push(format!(
                "the co-simulation is {behind} driver period{} behind the robot (outputs are of tick {}, t + h is tick {target}); the next steps catch up",
                if behind == 1 { "" } else { "s" },
                m.tick
            ));
        }
        // No sleep here: the step ended when the measurement of its tick came, so the driver's
        // ticks are the pace. A measurement taken late costs that step alone: the next one sends
        // its command at once and waits for its own tick.
        if notes.is_empty() {
            StepStatus::Ok
        } else {
            StepStatus::Noted(format!("t = {t:.6} s: {}", notes.join("; ")))
        }
    }

    /// The command counters from the driver's tally in `m` and the commands sent: those not
    /// yet due are pending, the due ones the driver never received are lost.
    fn account(&mut self, m: &Measurement) {
        while self
            .undue
            .front()
            .is_some_and(|&(for_tick, _)| for_tick + self.delay < m.tick)
        {
            self.undue.pop_front();
        }
        let CommandTally {
            applied,
            late,
            rejected,
            ..
        } = m.commands;
        let s = &mut self.stats;
        s.commands_applied = applied.into();
        s.late_commands = late.into();
        s.rejected_commands = rejected.into();
        let decided = s.commands_applied + s.late_commands + s.rejected_commands;
        let due = s.commands_sent - self.undue.len() as u64;
        s.lost_commands = due.saturating_sub(decided);
        s.pending_commands = s.commands_sent - decided - s.lost_commands;
    }

    fn lost(&mut self, t: f64, e: HilError) -> StepStatus {
        self.armed = false;
        StepStatus::Error(format!("t = {t:.6} s: {e}"))
    }

    fn closed_by_driver(&mut self, t: f64) -> StepStatus {
        self.armed = false;
        StepStatus::Error(format!(
            "t = {t:.6} s: the driver closed the session (its client was silent for longer than \
             the {} ms lease, or the operator closed it); torque is zero",
            self.info.lease.as_millis()
        ))
    }

    fn faulted(&mut self, t: f64, m: Measurement) -> StepStatus {
        self.armed = false;
        self.last = Some(m);
        StepStatus::Error(format!(
            "t = {t:.6} s: the driver is {:?} at tick {}: {}; torque is zero until re-armed",
            m.state, m.tick, m.fault
        ))
    }

    /// The plant outputs: the latest measurement, with the push being applied now added to the
    /// force when the robot is simulated (as the plant FMU's `F` includes `F_ext` at t).
    pub fn outputs(&self) -> PlantOutputs {
        let Some(m) = self.last else {
            // Nothing measured yet: every output is 0.
            return PlantOutputs {
                signals: Signals::from_array([0.0; 12]),
                p: [0.0; 2],
            };
        };
        let push = if self.info.virtual_push {
            self.f_ext
        } else {
            [0.0; 2]
        };
        PlantOutputs {
            signals: Signals {
                theta: m.theta,
                dtheta: m.dtheta,
                theta_m: m.theta_m,
                dtheta_m: m.dtheta_m,
                f: [m.force[0] + push[0], m.force[1] + push[1]],
                df: [0.0; 2],
            },
            p: m.p,
        }
    }

    pub fn last_measurement(&self) -> Option<&Measurement> {
        self.last.as_ref()
    }
    pub fn counters(&self) -> AdapterCounters {
        self.counters
    }
    /// The link's diagnostics since arming.
    pub fn link_stats(&self) -> LinkStats {
        self.stats
    }
    pub fn driver_info(&self) -> DriverInfo {
        self.info
    }
    pub fn is_armed(&self) -> bool {
        self.armed
    }
    /// The id of the open session (0: none).
    pub fn session(&self) -> u32 {
        self.session
    }
    pub fn config(&self) -> &AdapterConfig {
        &self.cfg
    }

    fn timeout_ns(&self) -> u64 {
        self.cfg.timeout.as_nanos() as u64
    }

    fn timeout_error(&self, what: &'static str) -> HilError {
        HilError::Timeout {
            addr: self.peer,
            what,
            timeout_ms: self.cfg.timeout.as_millis(),
        }
    }
}

impl Drop for HilAdapter {
    /// Leaves the robot disarmed and free (Bye) rather than waiting for the watchdog and the
    /// lease.
    fn drop(&mut self) {
        if self.session != 0 {
            self.send(Body::Bye);
        }
    }
}
