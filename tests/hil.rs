//! The HIL link on loopback: the closed loop through the adapter and the simulated driver against
//! the closed loop on the plant, faults injected by a UDP proxy, the driver's safety (watchdog,
//! limits, e-stop, re-arming), a dead driver, a killed adapter process, arbitrary bytes, and
//! strangers: processes without the key (bound to 127.0.0.2) that try to open, hold, arm,
//! command, release or disarm in every state, replay what the client sent, or forge tags.
//!
//! Every network wait is bounded; ports are chosen by the OS (bind to port 0). Timing is never
//! asserted tightly: what the driver guarantees is checked on its own tick count, and wall-clock
//! bounds carry generous slack for a loaded machine.

mod common;
use common::TempDir;

use flexjoint::closed_loop::{self, LoopConfig, Push};
use flexjoint::control::{Controller, ControllerParams, Inputs};
use flexjoint::hil::adapter::AdapterCounters;
use flexjoint::hil::auth::{Auth, KeyPair, Nonce, Psk};
use flexjoint::hil::driver::{
    self, DriverConfig, DriverHandle, Operator, RobotDriver, RobotError, RobotInfo, Sensors,
    Snapshot,
};
use flexjoint::hil::os::try_realtime;
use flexjoint::hil::protocol::{
    self, estop, Body, Datagram, DriverState, DriverStatus, Fault, Header, Kind, Limits,
    Measurement, MAX_DATAGRAM,
};
use flexjoint::hil::sim::SimRobot;
use flexjoint::hil::{AdapterConfig, HilAdapter, HilError, StepStatus};
use flexjoint::plant::{PlantParams, RapierPlant, ReferencePlant};
use proptest::prelude::*;
use std::collections::HashMap;
use std::net::{SocketAddr, UdpSocket};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const H: f64 = 1e-3;

/// Limits that the paper's experiment never reaches, so that the link is compared with the plant
/// alone (the default limits are the physical arm's, which the push of 3 N comes close to).
/// An Arm with no command delay, as a client on a fast link asks.
const ARM: Body = Body::Arm {
    delay: 0,
    rtt_us: 0,
};

fn wide_limits() -> Limits {
    Limits {
        u_max: [25.0, 25.0],
        du_max: [1e4, 1e4],
        deflection_max: [1.0, 1.0],
        ..Limits::default()
    }
}

/// The in-process drivers of these tests: the defaults, but at normal priority, sleeping to each
/// deadline (no spin) and leaving the test process's memory unlocked: many drivers and test
/// threads share 2 cores, and SCHED_FIFO drivers of tests that do not measure timing would make
/// the paced closed loops, which ask for SCHED_FIFO themselves ([`paced_driver`]), miss their
/// periods. The driver processes of the CLI tests run with the defaults, and the bench measures
/// the spin.
fn quiet() -> DriverConfig {
    DriverConfig {
        realtime: false,
        spin: Duration::ZERO,
        lock_memory: false,
        ..DriverConfig::default()
    }
}

/// The driver of a paced closed loop: SCHED_FIFO, wide limits, a long watchdog, the applied log.
fn paced_driver() -> DriverConfig {
    DriverConfig {
        limits: wide_limits(),
        watchdog: Duration::from_millis(500),
        record_applied: 10_000,
        realtime: true,
        ..quiet()
    }
}

/// The simulated robot of a rehearsal: the Rapier plant (the FlexibleJointArm FMU's).
fn sim_driver(cfg: DriverConfig) -> DriverHandle {
    let robot = SimRobot::new(RapierPlant::new(PlantParams::default()).unwrap());
    driver::spawn(cfg, robot).expect("driver starts")
}

/// The same with the exact reference plant, to compare with the project's oracle loop.
fn reference_driver(cfg: DriverConfig) -> DriverHandle {
    let robot = SimRobot::new(ReferencePlant::new(PlantParams::default()).unwrap());
    driver::spawn(cfg, robot).expect("driver starts")
}

/// The controller against the Rapier plant directly, as `closed_loop::run` does with the
/// reference plant: the tip at every sample.
fn direct_rapier_loop(push: &Push, steps: usize) -> Vec<[f64; 2]> {
    let controller = Controller::new(paper_numbers()).unwrap();
    let mut plant = RapierPlant::new(PlantParams::default()).unwrap();
    (0..steps)
        .map(|k| {
            let t = k as f64 * H;
            let f_ext = push.at(t).0;
            let s = plant.state();
            let x = Inputs {
                theta: s.q,
                dtheta: s.qd,
                theta_m: s.theta_m,
                dtheta_m: s.dtheta_m,
                f: plant.sensor_force(f_ext),
                df: [0.0; 2],
            };
            let tip = plant.tip();
            let u = controller.evaluate(t, &x).unwrap().u;
            plant.step(u, f_ext, H);
            tip
        })
        .collect()
}

fn max_distance(a: &[[f64; 2]], b: &[[f64; 2]]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .fold(0.0, f64::max)
}

fn adapter_config(addr: SocketAddr, auth: &Auth, timeout_ms: u64) -> AdapterConfig {
    AdapterConfig {
        host: addr.ip().to_string(),
        port: addr.port(),
        timeout: Duration::from_millis(timeout_ms),
        realtime: false,
        auth: auth.clone(),
        min_delay: 0,
    }
}

fn adapter_to(addr: SocketAddr, auth: &Auth, timeout_ms: u64) -> HilAdapter {
    HilAdapter::connect(adapter_config(addr, auth, timeout_ms)).expect("handshake")
}

/// An adapter connected to an in-process driver with the driver's key.
fn adapter_of(d: &DriverHandle, timeout_ms: u64) -> HilAdapter {
    adapter_to(d.addr(), d.auth(), timeout_ms)
}

/// Polls the driver until `pred` holds, at most `limit`.
fn wait_for(d: &DriverHandle, limit: Duration, pred: impl Fn(&Snapshot) -> bool) -> Snapshot {
    let start = Instant::now();
    loop {
        let s = d.snapshot();
        if pred(&s) || start.elapsed() > limit {
            return s;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[derive(Default, Debug)]
struct LoopStats {
    ok: usize,
    notes: usize,
    discards: usize,
    errors: usize,
}

/// The controller against the adapter for `steps` steps; returns the tip at every step start
/// (the adapter's outputs) and the step outcomes.
fn run_through_link(
    adapter: &mut HilAdapter,
    push: &Push,
    steps: usize,
    after_step: impl FnMut(&HilAdapter),
) -> (Vec<[f64; 2]>, LoopStats) {
    run_through_link_with(paper_numbers(), adapter, push, steps, after_step)
}

/// [`run_through_link`] with a controller of these parameters.
fn run_through_link_with(
    params: ControllerParams,
    adapter: &mut HilAdapter,
    push: &Push,
    steps: usize,
    mut after_step: impl FnMut(&HilAdapter),
) -> (Vec<[f64; 2]>, LoopStats) {
    let controller = Controller::new(params).unwrap();
    let mut tips = Vec::with_capacity(steps);
    let mut stats = LoopStats::default();
    for k in 0..steps {
        let t = k as f64 * H;
        adapter.set_push(push.at(t).0);
        let y = adapter.outputs();
        tips.push(y.p);
        let u = controller
            .evaluate(t, &y.signals)
            .expect("finite measurements")
            .u;
        match adapter.do_step(t, H, u) {
            StepStatus::Ok => stats.ok += 1,
            StepStatus::Noted(_) => stats.notes += 1,
            StepStatus::Discard(_) => stats.discards += 1,
            StepStatus::Error(e) => {
                stats.errors += 1;
                // A fault (a watchdog trip under heavy load): re-arming is the documented way on.
                eprintln!("step {k}: {e}; re-arming");
                adapter.arm(t + H).expect("re-arm after a fault");
            }
        }
        after_step(adapter);
    }
    (tips, stats)
}

/// Tolerance of the link against the plant. With every command applied in its own period (no
/// held period, nothing late, no deadline missed) the simulated robot integrates the same plant
/// with the same torques as the loop on the plant, and the two agree to rounding. A period the
/// driver had to hold the torque over is a one-step delay in the loop; a loaded machine makes a
/// few dozen of them in 5 s, which move the tip by up to about 2 mm (measured with the tests
/// running side by side on 2 cores). 5 mm is 6 % of the tip's 86 mm yield to the 3 N push, so it
/// still tells a faithful link from a wrong one.
const LINK_TOLERANCE_M: f64 = 5e-3;
const ROUNDING_M: f64 = 1e-9;

/// The paced closed loops run one at a time: side by side on a small machine, they would make
/// each other miss the 1 ms periods they measure.
fn paced() -> std::sync::MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The longest run of driver periods without a command of their own, and the tick it ended at.
fn longest_hold(s: &Snapshot) -> (u64, u64) {
    s.applied
        .windows(2)
        .map(|w| (w[1].tick.saturating_sub(w[0].tick + 1), w[1].tick))
        .max()
        .unwrap_or((0, 0))
}

/// Whether each of the `n` periods of a run got its own command, and no deadline was missed.
fn on_time(s: &Snapshot, n: usize) -> bool {
    let ticks: std::collections::BTreeSet<u64> = s.applied.iter().map(|a| a.tick).collect();
    let span = ticks.last().zip(ticks.first()).map(|(l, f)| l - f + 1);
    s.applied.len() == n
        && ticks.len() == n
        && span == Some(n as u64)
        && s.counters.missed_deadlines == 0
}

/// The controller through the adapter and the driver's simulated Rapier robot, against the
/// controller on the Rapier plant directly (same scenario: the paper's pushes, 5 s at 1 ms).
#[test]
fn closed_loop_through_the_link_reproduces_the_loop_on_the_plant() {
    let _serial = paced();
    try_realtime(40);
    let d = sim_driver(paced_driver());
    let mut a = adapter_of(&d, 1000);
    a.arm(0.0).expect("arm");
    let push = Push::paper();
    let (tips, stats) = run_through_link(&mut a, &push, 5000, |_| {});
    let snap = d.snapshot();
    let direct = direct_rapier_loop(&push, tips.len());
    let worst = max_distance(&tips, &direct);
    eprintln!(
        "link (Rapier robot) vs Rapier plant: max tip difference {worst:.3e} m over 5 s; {stats:?}; driver applied {}, held {}, late {}, missed deadlines {}, longest hold {:?}",
        snap.counters.applied, snap.counters.held, snap.counters.late, snap.counters.missed_deadlines, longest_hold(&snap)
    );
    assert_eq!(stats.errors, 0, "no fault in a clean run");
    assert_eq!(snap.counters.torque_limited, 0);
    if on_time(&snap, tips.len()) {
        assert!(
            worst < ROUNDING_M,
            "every command on time, yet {worst} m apart"
        );
    }
    assert!(
        worst < LINK_TOLERANCE_M,
        "tip differs by {worst} m from the loop on the plant ({stats:?}, {:?})",
        snap.counters
    );
}

#[test]
fn closed_loop_through_the_link_with_the_reference_robot_reproduces_the_oracle_loop() {
    let _serial = paced();
    let realtime = try_realtime(40);
    let d = reference_driver(paced_driver());
    let mut a = adapter_of(&d, 1000);
    assert!(a.driver_info().virtual_push);
    a.arm(0.0).expect("arm");
    let push = Push::paper();
    let (tips, stats) = run_through_link(&mut a, &push, 5000, |_| {});
    let snap = d.snapshot();

    let reference = closed_loop::run(&LoopConfig {
        push: push.clone(),
        ..LoopConfig::default()
    })
    .unwrap();
    assert_eq!(reference.len(), tips.len());
    let mut worst = 0.0f64;
    for (s, p) in reference.iter().zip(&tips) {
        let e = (s.outputs.p[0] - p[0]).hypot(s.outputs.p[1] - p[1]);
        worst = worst.max(e);
    }
    eprintln!(
        "link (reference robot) vs closed_loop::run: max tip difference {:.3e} m over 5 s; steps ok {}, noted {}, discards {}, errors {}; driver applied {}, held {}, late {}, missed deadlines {}; SCHED_FIFO test {realtime}, driver {}",
        worst, stats.ok, stats.notes, stats.discards, stats.errors, snap.counters.applied,
        snap.counters.held,
        snap.counters.late, snap.counters.missed_deadlines, snap.realtime
    );
    assert_eq!(stats.errors, 0, "no fault in a clean run");
    assert_eq!(
        snap.counters.torque_limited, 0,
        "the limits stay out of the way"
    );
    if on_time(&snap, tips.len()) {
        assert!(
            worst < ROUNDING_M,
            "every command on time, yet {worst} m apart"
        );
    }
    assert!(
        worst < LINK_TOLERANCE_M,
        "tip differs by {worst} m from the loop on the plant ({stats:?}, {:?})",
        snap.counters
    );
    // The push went through F_ext: the tip yields toward +x by about 3/35 m while pushed.
    let pushed = tips[2400][0] - reference[2400].outputs.p_d[0];
    assert!(
        (0.06..0.1).contains(&pushed),
        "pushed tip offset {pushed} m"
    );
}

/// A raw protocol client, for what the adapter never sends. It holds the key (or a wrong one),
/// and keeps every datagram it sent, for replays.
struct RawClient {
    sock: UdpSocket,
    auth: Auth,
    hello_keys: KeyPair,
    session: u32,
    seq: u32,
    keys: Option<KeyPair>,
    /// The Hello that opened the session, as sent: the one with the Challenge's cookie.
    hello: Vec<u8>,
    /// Its first Hello, without a cookie, as sent.
    hello_first: Vec<u8>,
    /// Every datagram sent in the session, as sent.
    sent: Vec<Vec<u8>>,
}

impl RawClient {
    /// A client socket on `local` (127.0.0.1:0, or 127.0.0.2:0 for a stranger) toward `addr`.
    fn bind(local: &str, addr: SocketAddr, auth: &Auth) -> RawClient {
        let sock = UdpSocket::bind(local).unwrap();
        sock.connect(addr).unwrap();
        sock.set_read_timeout(Some(Duration::from_millis(20)))
            .unwrap();
        RawClient {
            sock,
            hello_keys: auth.hello_keys(),
            auth: auth.clone(),
            session: 0,
            seq: 0,
            keys: None,
            hello: Vec::new(),
            hello_first: Vec::new(),
            sent: Vec::new(),
        }
    }

    /// A client with a session (handshake complete: the driver is Ready).
    fn connect(addr: SocketAddr, auth: &Auth) -> RawClient {
        let mut c = RawClient::bind("127.0.0.1:0", addr, auth);
        c.open().unwrap_or_else(|e| panic!("no session: {e:?}"));
        c
    }

    fn encode_hello(&self, nonce: Nonce, cookie: protocol::Cookie) -> Vec<u8> {
        let h = Header {
            session: 0,
            seq: 0,
            send_ns: protocol::monotonic_ns(),
            echo_ns: 0,
        };
        let mut buf = [0u8; MAX_DATAGRAM];
        let body = Body::Hello { nonce, cookie };
        let n = protocol::encode(&h, &body, &self.hello_keys.c2d, &mut buf);
        buf[..n].to_vec()
    }

    /// Hello → Challenge → Hello with its cookie → Welcome: the session offered, its keys
    /// adopted, not yet taken up. Returns the driver's answer to the second Hello (Welcome or
    /// Refused), or None.
    fn hello(&mut self) -> Option<Datagram> {
        let nonce = flexjoint::hil::auth::nonce().unwrap();
        self.hello_first = self.encode_hello(nonce, [0; protocol::COOKIE_LEN]);
        self.hello.clear();
        self.sock.send(&self.hello_first).unwrap();
        let start = Instant::now();
        let mut b = [0u8; 512];
        while start.elapsed() < Duration::from_millis(200) {
            let Ok(n) = self.sock.recv(&mut b) else {
                continue;
            };
            let bytes = &b[..n];
            let Ok(d) = protocol::decode(bytes) else {
                continue;
            };
            match d.body {
                Body::Challenge {
                    client_nonce,
                    cookie,
                } if client_nonce == nonce && self.hello.is_empty() => {
                    assert!(protocol::verify(bytes, &self.hello_keys.d2c));
                    self.hello = self.encode_hello(nonce, cookie);
                    self.sock.send(&self.hello).unwrap();
                }
                Body::Welcome {
                    client_nonce,
                    driver_nonce,
                    ..
                } if client_nonce == nonce => {
                    let keys =
                        self.auth
                            .session_keys(&client_nonce, &driver_nonce, d.header.session);
                    assert!(
                        protocol::verify(bytes, &keys.d2c),
                        "the Welcome verifies with the session's keys"
                    );
                    self.session = d.header.session;
                    self.keys = Some(keys);
                    self.seq = 0;
                    self.sent.clear();
                    return Some(d);
                }
                Body::Refused { nonce: n, .. } if n == nonce => {
                    assert!(protocol::verify(bytes, &self.hello_keys.d2c));
                    return Some(d);
                }
                _ => {}
            }
        }
        None
    }

    /// Takes up the offered session with its first datagram (StatusRequest); the driver's answer.
    fn confirm(&mut self) -> Option<Datagram> {
        self.send(Body::StatusRequest);
        self.recv_until(Duration::from_millis(300), |d| {
            matches!(d.body, Body::Status(_) | Body::Refused { .. })
        })
    }

    fn open(&mut self) -> Result<(), Option<Fault>> {
        for _ in 0..20 {
            match self.hello().map(|d| d.body) {
                Some(Body::Welcome { .. }) => {}
                Some(Body::Refused { reason, .. }) => return Err(Some(reason)),
                _ => continue,
            }
            match self.confirm().map(|d| d.body) {
                Some(Body::Status(_)) => return Ok(()),
                Some(Body::Refused { reason, .. }) => return Err(Some(reason)),
                _ => continue,
            }
        }
        Err(None)
    }

    fn encode(&mut self, body: Body) -> Vec<u8> {
        self.seq += 1;
        let h = Header {
            session: self.session,
            seq: self.seq,
            send_ns: protocol::monotonic_ns(),
            echo_ns: 0,
        };
        let mut buf = [0u8; MAX_DATAGRAM];
        let key = &self.keys.as_ref().expect("a session").c2d;
        let n = protocol::encode(&h, &body, key, &mut buf);
        let b = buf[..n].to_vec();
        self.sent.push(b.clone());
        b
    }

    fn send(&mut self, body: Body) -> u32 {
        let b = self.encode(body);
        self.sock.send(&b).unwrap();
        self.seq
    }

    /// The next authentic datagram of the session that `pred` accepts.
    fn recv_until(&self, limit: Duration, pred: impl Fn(&Datagram) -> bool) -> Option<Datagram> {
        let start = Instant::now();
        let mut buf = [0u8; 512];
        while start.elapsed() < limit {
            if let Ok(n) = self.sock.recv(&mut buf) {
                let key = match protocol::peek_session(&buf[..n]) {
                    Some(0) => &self.hello_keys.d2c,
                    Some(id) if id == self.session => &self.keys.as_ref().unwrap().d2c,
                    _ => continue,
                };
                if let Ok(d) = protocol::open(&buf[..n], key) {
                    if pred(&d) {
                        return Some(d);
                    }
                }
            }
        }
        None
    }

    /// The newest measurement: the queued ones drained, or the next one.
    fn measurement(&self) -> Measurement {
        self.sock.set_nonblocking(true).unwrap();
        let mut buf = [0u8; 512];
        let mut newest = None;
        for _ in 0..100_000 {
            let Ok(n) = self.sock.recv(&mut buf) else {
                break;
            };
            if let Ok(Datagram {
                body: Body::Measurement(m),
                ..
            }) = protocol::open(&buf[..n], &self.keys.as_ref().unwrap().d2c)
            {
                newest = Some(m);
            }
        }
        self.sock.set_nonblocking(false).unwrap();
        newest.unwrap_or_else(|| self.next_measurement())
    }

    fn next_measurement(&self) -> Measurement {
        match self
            .recv_until(Duration::from_secs(2), |d| {
                matches!(d.body, Body::Measurement(_))
            })
            .expect("a measurement")
            .body
        {
            Body::Measurement(m) => m,
            _ => unreachable!(),
        }
    }

    /// Drops what is queued (the measurements of a silent stretch, which may fill the socket's
    /// buffer and crowd out an answer).
    fn drain(&self) {
        self.sock.set_nonblocking(true).unwrap();
        let mut buf = [0u8; 512];
        while self.sock.recv(&mut buf).is_ok() {}
        self.sock.set_nonblocking(false).unwrap();
    }

    /// Sends `body` and waits for the driver's Status or Refused.
    fn request(&mut self, body: Body) -> Option<Body> {
        self.drain();
        self.send(body);
        self.recv_until(Duration::from_secs(2), |d| {
            matches!(d.body, Body::Status(_) | Body::Refused { .. })
        })
        .map(|d| d.body)
    }

    fn arm(&mut self) {
        match self.request(ARM) {
            Some(Body::Status(DriverStatus {
                state: DriverState::Armed,
                ..
            })) => {}
            other => panic!("not armed: {other:?}"),
        }
    }

    /// Sends `u` for the newest measurement, until the driver applies it (a loaded machine may
    /// make an attempt miss its period); returns the sequence number applied.
    fn apply(&mut self, d: &DriverHandle, u: [f64; 2]) -> u32 {
        self.apply_with_push(d, u, [0.0; 2])
    }

    fn apply_with_push(&mut self, d: &DriverHandle, u: [f64; 2], f_ext: [f64; 2]) -> u32 {
        // Sequence numbers restart in every session: look only at what is applied from now.
        let from = d.snapshot().applied.len();
        let applied = |s: &Snapshot, seq: u32| {
            s.applied[from.min(s.applied.len())..]
                .iter()
                .any(|a| a.seq == seq)
        };
        for _ in 0..50 {
            let m = self.measurement();
            let seq = self.send(Body::Command {
                for_tick: m.tick,
                u,
                f_ext,
            });
            let s = wait_for(d, Duration::from_millis(20), |s| applied(s, seq));
            if applied(&s, seq) {
                return seq;
            }
        }
        panic!("command never applied");
    }
}

#[test]
fn driver_applies_only_fresh_finite_commands_of_the_session_within_its_limits() {
    let limits = Limits {
        u_max: [1.0, 0.5],
        du_max: [100.0, 50.0],
        deflection_max: [1.0, 1.0],
        ..Limits::default()
    };
    let d = sim_driver(DriverConfig {
        limits,
        watchdog: Duration::from_millis(500),
        record_applied: 10_000,
        ..quiet()
    });
    let mut c = RawClient::connect(d.addr(), d.auth());

    // Not armed: rejected.
    let m = c.measurement();
    c.send(Body::Command {
        for_tick: m.tick,
        u: [0.1, 0.1],
        f_ext: [0.0; 2],
    });
    let s = wait_for(&d, Duration::from_secs(2), |s| s.counters.rejected >= 1);
    assert_eq!(s.counters.rejected, 1);
    assert_eq!(s.counters.applied, 0);

    c.arm();
    let base = c.apply(&d, [0.2, 0.01]);
    // Attempts of `apply` that missed their period count as late; count from here.
    std::thread::sleep(Duration::from_millis(20));
    let c0 = d.snapshot().counters;

    // Late: answers a tick that is no longer current.
    let m = c.measurement();
    c.next_measurement();
    c.send(Body::Command {
        for_tick: m.tick,
        u: [0.3, 0.3],
        f_ext: [0.0; 2],
    });
    // From the future, and non-finite: rejected.
    let m = c.measurement();
    c.send(Body::Command {
        for_tick: m.tick + 1000,
        u: [0.3, 0.3],
        f_ext: [0.0; 2],
    });
    let m = c.measurement();
    c.send(Body::Command {
        for_tick: m.tick,
        u: [f64::NAN, 0.0],
        f_ext: [0.0; 2],
    });
    c.send(Body::Command {
        for_tick: m.tick,
        u: [0.0, 0.0],
        f_ext: [f64::INFINITY, 0.0],
    });
    // Another session's id: unauthenticated (no key for it).
    let mut alien = c.encode(Body::Command {
        for_tick: m.tick,
        u: [0.3, 0.3],
        f_ext: [0.0; 2],
    });
    alien[8] ^= 0x55;
    c.sock.send(&alien).unwrap();
    // A duplicate: the same datagram twice, the second dropped.
    let m = c.measurement();
    let dup = c.encode(Body::Command {
        for_tick: m.tick,
        u: [0.25, 0.02],
        f_ext: [0.0; 2],
    });
    let dup_seq = c.seq;
    c.sock.send(&dup).unwrap();
    c.sock.send(&dup).unwrap();

    wait_for(&d, Duration::from_secs(2), |s| {
        s.counters.late >= 1
            && s.counters.rejected >= 4
            && s.counters.link.unauthenticated >= 1
            && s.counters.link.duplicate >= 1
    });
    std::thread::sleep(Duration::from_millis(20));
    let s = d.snapshot();
    let cn = s.counters;
    assert_eq!(
        (cn.rejected, cn.link.unauthenticated, cn.link.duplicate),
        (4, 1, 1),
        "{cn:?}"
    );
    // The first copy of the duplicate is applied, or late if a tick passed before it arrived.
    let dup_applied = s.applied.iter().filter(|a| a.seq == dup_seq).count() as u64;
    assert_eq!(cn.late - c0.late + dup_applied, 2, "{cn:?}");
    assert_eq!(cn.applied - c0.applied, dup_applied);
    for a in &s.applied {
        assert!(
            a.seq == base || a.seq == dup_seq,
            "only valid commands applied: {a:?}"
        );
        assert_eq!(a.tick, a.for_tick, "applied in the period it answers");
    }

    // Beyond the limits: clipped to u_max and slewed at du_max from the previous torque.
    let before = d.snapshot();
    let mut last = 0;
    for _ in 0..30 {
        last = c.apply(&d, [10.0, -10.0]);
    }
    let s = wait_for(&d, Duration::from_secs(1), |s| {
        s.counters.rate_limited > before.counters.rate_limited
    });
    // Between applied commands the torque is held, so consecutive ones are one slew apart.
    let mut prev = before.torque;
    for a in &s.applied[before.applied.len()..] {
        for i in 0..2 {
            assert!(a.u[i].abs() <= limits.u_max[i] + 1e-12, "{a:?}");
            assert!(
                (a.u[i] - prev[i]).abs() <= limits.du_max[i] * H * (1.0 + 1e-9),
                "rate limit: {prev:?} → {:?}",
                a.u
            );
        }
        prev = a.u;
    }
    assert_eq!(s.applied.last().map(|a| a.seq), Some(last));
    assert!(s.counters.rate_limited > before.counters.rate_limited);
    assert!(s.counters.torque_limited > before.counters.torque_limited);
    assert_eq!(prev, [1.0, -0.5], "held at the torque limit after slewing");
}

#[test]
fn watchdog_zeroes_the_torque_and_latches_until_rearmed() {
    let watchdog = Duration::from_millis(30);
    let d = sim_driver(DriverConfig {
        watchdog,
        record_applied: 100_000,
        ..quiet()
    });
    let mut a = adapter_of(&d, 500);
    a.arm(0.0).unwrap();
    let (_, stats) = run_through_link(&mut a, &Push::none(), 300, |_| {});
    assert_eq!(stats.errors, 0);
    let s = d.snapshot();
    assert_eq!(s.state, DriverState::Armed);
    assert_ne!(
        s.torque, [0.0; 2],
        "the controller holds the arm with some torque"
    );

    // The commands stop: nothing more is sent (a stalled master).
    let s = wait_for(&d, Duration::from_secs(3), |s| {
        s.state == DriverState::Faulted
    });
    assert_eq!((s.state, s.fault), (DriverState::Faulted, Fault::Watchdog));
    assert_eq!(s.torque, [0.0; 2]);
    let period = 1e-3;
    // Driver time: the watchdog plus the tick that sees it expire, plus whatever time the OS
    // kept the driver from running (overslept periods).
    let after = (s.fault_tick - s.last_applied_tick) as f64 * period;
    let overslept = s.counters.missed_deadlines as f64 * period;
    assert!(
        after <= watchdog.as_secs_f64() + 2.0 * period + overslept,
        "torque zero {after} s after the last command, watchdog {watchdog:?}"
    );
    // Latched: a step now fails rather than driving the arm.
    match a.do_step(0.3, H, [0.1, 0.1]) {
        StepStatus::Error(msg) => assert!(msg.contains("watchdog"), "{msg}"),
        other => panic!("a step on a faulted driver: {other:?}"),
    }
    std::thread::sleep(Duration::from_millis(50));
    let s = d.snapshot();
    assert_eq!((s.state, s.torque), (DriverState::Faulted, [0.0; 2]));

    // Re-arming is explicit, and works.
    let applied = s.counters.applied;
    a.arm(0.0).expect("re-arm");
    let (_, stats) = run_through_link(&mut a, &Push::none(), 200, |_| {});
    assert_eq!(stats.errors, 0);
    let s = d.snapshot();
    assert_eq!(s.state, DriverState::Armed);
    assert!(s.counters.applied >= applied + 150, "{:?}", s.counters);
}

#[test]
fn estop_latches_refuses_arming_until_released() {
    let d = sim_driver(DriverConfig {
        watchdog: Duration::from_millis(500),
        ..quiet()
    });
    let mut a = adapter_of(&d, 500);
    a.arm(0.0).unwrap();
    run_through_link(&mut a, &Push::none(), 100, |_| {});
    a.estop();
    let s = wait_for(&d, Duration::from_secs(2), |s| s.fault == Fault::EStop);
    assert_eq!(
        (s.state, s.fault, s.torque),
        (DriverState::Faulted, Fault::EStop, [0.0; 2])
    );
    match a.arm(0.1) {
        Err(HilError::Refused { reason, .. }) => assert_eq!(reason, Fault::EStop),
        other => panic!("arming under e-stop: {other:?}"),
    }
    a.release();
    a.arm(0.0).expect("armed after release");
    let (_, stats) = run_through_link(&mut a, &Push::none(), 100, |_| {});
    assert_eq!(stats.errors, 0);
    assert_eq!(d.snapshot().state, DriverState::Armed);

    // While the session is held, a second client, even with the key, is refused.
    match HilAdapter::connect(adapter_config(d.addr(), d.auth(), 500)) {
        Err(HilError::Refused { reason, .. }) => assert_eq!(reason, Fault::Busy),
        Ok(_) => panic!("a second client took the armed robot"),
        Err(e) => panic!("{e}"),
    }
}

#[test]
fn deflection_beyond_its_limit_faults_the_driver() {
    let d = sim_driver(DriverConfig {
        limits: Limits {
            deflection_max: [0.02, 0.02],
            ..Limits::default()
        },
        watchdog: Duration::from_millis(500),
        ..quiet()
    });
    let mut a = adapter_of(&d, 500);
    a.arm(0.0).unwrap();
    let mut outcome = None;
    for k in 0..2000 {
        match a.do_step(k as f64 * H, H, [0.0, 0.8]) {
            StepStatus::Error(msg) => {
                outcome = Some(msg);
                break;
            }
            StepStatus::Discard(msg) => panic!("{msg}"),
            _ => {}
        }
    }
    let msg = outcome.expect("the spring deflects beyond 0.02 rad under 0.8 N.m");
    assert!(msg.contains("deflection"), "{msg}");
    // The measurement may arrive before the driver has published the same tick.
    let s = wait_for(&d, Duration::from_secs(1), |s| {
        s.state == DriverState::Faulted
    });
    assert_eq!(
        (s.state, s.fault, s.torque),
        (DriverState::Faulted, Fault::Deflection, [0.0; 2])
    );
}

/// Faults a proxy injects, per datagram, in both directions.
#[derive(Debug, Default, Clone, Copy)]
struct Injected {
    dropped: u64,
    duplicated: u64,
    reordered: u64,
    corrupted: u64,
    delayed_short: u64,
    delayed_long: u64,
    forwarded: u64,
}

#[derive(Default)]
struct ProxyLog {
    /// The client's commands as sent, by sequence number (before any fault).
    commands: HashMap<u32, (u64, [f64; 2], [f64; 2])>,
    /// The driver's measurements as sent, by tick.
    measurements: HashMap<u64, Measurement>,
    to_driver: Injected,
    to_client: Injected,
    /// Handshake datagrams (Hello, Welcome, and the first datagrams of offered sessions) seen:
    /// a delayed or duplicated one may name a session that the other end has already left
    /// behind, and is then unauthenticated there without being damaged.
    handshake: u64,
}

/// A UDP proxy between one client and the driver that loses 10 %, duplicates, reorders,
/// corrupts and delays datagrams (shortly, and beyond the adapter's timeout).
struct Proxy {
    addr: SocketAddr,
    log: Arc<Mutex<ProxyLog>>,
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Proxy {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

struct XorShift(u64);
impl XorShift {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
}

fn start_proxy(driver: SocketAddr, seed: u64, long_delay: Duration) -> Proxy {
    let front = UdpSocket::bind("127.0.0.1:0").unwrap();
    let back = UdpSocket::bind("127.0.0.1:0").unwrap();
    back.connect(driver).unwrap();
    front.set_nonblocking(true).unwrap();
    back.set_nonblocking(true).unwrap();
    let addr = front.local_addr().unwrap();
    let log = Arc::new(Mutex::new(ProxyLog::default()));
    let stop = Arc::new(AtomicBool::new(false));
    let (log2, stop2) = (log.clone(), stop.clone());
    let thread = std::thread::spawn(move || {
        let mut rng = XorShift(seed);
        let mut client: Option<SocketAddr> = None;
        // (due, to_driver, bytes)
        let mut queue: Vec<(Instant, bool, Vec<u8>)> = Vec::new();
        let mut held: [Option<Vec<u8>>; 2] = [None, None];
        let mut buf = [0u8; 2048];
        let started = Instant::now();
        while !stop2.load(Ordering::Relaxed) && started.elapsed() < Duration::from_secs(120) {
            let mut fds = [
                libc::pollfd {
                    fd: front.as_raw_fd(),
                    events: libc::POLLIN,
                    revents: 0,
                },
                libc::pollfd {
                    fd: back.as_raw_fd(),
                    events: libc::POLLIN,
                    revents: 0,
                },
            ];
            // SAFETY: two valid pollfd for the duration of the call.
            unsafe { libc::poll(fds.as_mut_ptr(), 2, 1) };
            let mut incoming = Vec::new();
            while let Ok((n, from)) = front.recv_from(&mut buf) {
                client = Some(from);
                incoming.push((true, buf[..n].to_vec()));
            }
            while let Ok(n) = back.recv(&mut buf) {
                incoming.push((false, buf[..n].to_vec()));
            }
            let send = |to_driver: bool, b: &[u8], client: Option<SocketAddr>| {
                if to_driver {
                    let _ = back.send(b);
                } else if let Some(c) = client {
                    let _ = front.send_to(b, c);
                }
            };
            for (to_driver, bytes) in incoming {
                let mut lg = log2.lock().unwrap();
                if let Ok(d) = protocol::decode(&bytes) {
                    if matches!(d.body, Body::Hello { .. } | Body::Welcome { .. })
                        || (to_driver && lg.measurements.is_empty())
                    {
                        lg.handshake += 1;
                    }
                    match d.body {
                        Body::Command { for_tick, u, f_ext } => {
                            lg.commands.insert(d.header.seq, (for_tick, u, f_ext));
                        }
                        Body::Measurement(m) => {
                            lg.measurements.insert(m.tick, m);
                        }
                        _ => {}
                    }
                }
                let dir = if to_driver {
                    &mut lg.to_driver
                } else {
                    &mut lg.to_client
                };
                let r = rng.unit();
                let side = to_driver as usize;
                if r < 0.10 {
                    dir.dropped += 1;
                    continue;
                }
                if r < 0.13 {
                    dir.duplicated += 1;
                    send(to_driver, &bytes, client);
                    send(to_driver, &bytes, client);
                } else if r < 0.16 && held[side].is_none() {
                    dir.reordered += 1;
                    held[side] = Some(bytes);
                    continue;
                } else if r < 0.19 {
                    dir.corrupted += 1;
                    let mut b = bytes.clone();
                    if rng.next().is_multiple_of(4) {
                        b.truncate((rng.next() as usize) % b.len());
                    } else {
                        let i = (rng.next() as usize) % b.len();
                        b[i] ^= 1 << (rng.next() % 8);
                    }
                    send(to_driver, &b, client);
                } else if r < 0.21 {
                    dir.delayed_short += 1;
                    queue.push((Instant::now() + Duration::from_millis(3), to_driver, bytes));
                    continue;
                } else if r < 0.23 {
                    dir.delayed_long += 1;
                    queue.push((Instant::now() + long_delay, to_driver, bytes));
                    continue;
                } else {
                    dir.forwarded += 1;
                    send(to_driver, &bytes, client);
                }
                // A held datagram goes after the one just sent: overtaken.
                if let Some(h) = held[side].take() {
                    send(to_driver, &h, client);
                }
            }
            let now = Instant::now();
            queue.retain(|(due, to_driver, b)| {
                if *due <= now {
                    send(*to_driver, b, client);
                    false
                } else {
                    true
                }
            });
        }
    });
    Proxy {
        addr,
        log,
        stop,
        thread: Some(thread),
    }
}

#[test]
fn through_a_faulty_link_nothing_stale_or_corrupt_is_ever_applied() {
    let _serial = paced();
    try_realtime(40);
    let d = sim_driver(DriverConfig {
        watchdog: Duration::from_millis(200),
        record_applied: 100_000,
        ..paced_driver()
    });
    let timeout_ms = 100;
    let proxy = start_proxy(d.addr(), 0x9E37_79B9_7F4A_7C15, Duration::from_millis(250));
    let mut a = adapter_to(proxy.addr, d.auth(), timeout_ms);
    a.arm(0.0).expect("arm through the faulty link");
    let mut seen: Vec<Measurement> = Vec::new();
    // A lossy link holds torques over periods: one-step delays, behind which the paper's
    // K_theta[2] = 4.5 diverges (docs/control-law.md (24)), and then how far the tip strays
    // depends on how the delays happen to fall. The shipped gains are stable behind them, so the
    // tip's bound below tests the link, not the sampled-data margin.
    let shipped = ControllerParams {
        gains: flexjoint::control::Gains::shipped(),
        ..paper_numbers()
    };
    let (tips, stats) = run_through_link_with(shipped, &mut a, &Push::paper(), 2000, |a| {
        if let Some(m) = a.last_measurement() {
            seen.push(*m);
        }
    });
    // Let the long-delayed datagrams arrive and be counted before looking, the adapter reading
    // all the while (a socket left unread would overflow and drop datagrams uncounted).
    let settle = Instant::now();
    while settle.elapsed() < Duration::from_millis(400) {
        let _ = a.refresh();
    }
    let log = proxy.log.clone();
    drop(proxy);
    // Count what is still queued at the adapter: each refresh reads up to a measurement, the
    // last one times out on the silent socket.
    for _ in 0..10_000 {
        if a.refresh().is_err() {
            break;
        }
    }
    std::thread::sleep(Duration::from_millis(20));
    let snap = d.snapshot();
    // A probe the proxy delayed (3 ms, or beyond the timeout: lost and sent again) makes the
    // session agree on a command delay: the commands are then applied that much later.
    let delay = a.link_stats().command_delay;
    check_against_proxy(&log.lock().unwrap(), &snap, &a.counters(), &seen, delay);
    assert!(d.is_running());
    eprintln!("faulty link: {stats:?}, command delay {delay}");
    // The loop stays sound: the tip keeps near its path (it yields to the push by ≈ 86 mm).
    let controller = Controller::new(paper_numbers()).unwrap();
    for (k, p) in tips.iter().enumerate().take(900) {
        let pd = controller.params().path.eval(k as f64 * H)[0].0;
        let e = (p[0] - pd[0]).hypot(p[1] - pd[1]);
        assert!(
            e < 0.01,
            "tip {e} m off its path at step {k} before the push"
        );
    }
}

/// Checks the proxy's record against what both ends counted and used.
fn check_against_proxy(
    lg: &ProxyLog,
    snap: &Snapshot,
    ac: &AdapterCounters,
    seen: &[Measurement],
    delay: u64,
) {
    let c = snap.counters;
    eprintln!(
        "injected toward the driver {:?}\ninjected toward the adapter {:?}\ndriver counters {c:?}\nadapter counters {ac:?}",
        lg.to_driver, lg.to_client
    );
    // Every corrupted datagram was caught, on both sides (too short, or a tag that does not
    // verify), and nothing else was, but for handshake datagrams of a superseded attempt.
    // A flipped version byte is told apart as another version's datagram.
    let caught = c.link.corrupt + c.link.unauthenticated + c.link.bad_version;
    assert!(
        (lg.to_driver.corrupted..=lg.to_driver.corrupted + lg.handshake).contains(&caught),
        "driver caught {caught} of {} corrupted ({} handshake datagrams)",
        lg.to_driver.corrupted,
        lg.handshake
    );
    let caught = ac.link.corrupt + ac.link.unauthenticated + ac.link.bad_version;
    assert!(
        (lg.to_client.corrupted..=lg.to_client.corrupted + lg.handshake).contains(&caught),
        "adapter caught {caught} of {} corrupted ({} handshake datagrams)",
        lg.to_client.corrupted,
        lg.handshake
    );
    assert!(
        c.link.duplicate >= 1 && c.link.reordered >= 1 && c.late >= 1,
        "{c:?}"
    );
    assert!(ac.link.duplicate >= 1 && ac.link.reordered >= 1, "{ac:?}");
    // Every applied command is one the client sent, bit for bit, applied in the period of the
    // measurement it answered (plus the agreed delay), in increasing sequence order.
    assert!(snap.applied.len() > 1000, "{} applied", snap.applied.len());
    let mut last_seq = 0;
    for a in &snap.applied {
        let (for_tick, u, f_ext) = lg.commands.get(&a.seq).copied().expect("a sent command");
        assert_eq!(
            (
                a.for_tick,
                a.u_cmd.map(f64::to_bits),
                a.f_ext.map(f64::to_bits)
            ),
            (for_tick, u.map(f64::to_bits), f_ext.map(f64::to_bits)),
            "applied command {} differs from the one sent",
            a.seq
        );
        assert_eq!(
            a.tick,
            a.for_tick + delay,
            "command {} applied at another tick than its own plus the delay {delay}",
            a.seq
        );
        assert!(a.seq > last_seq, "command {} applied out of order", a.seq);
        last_seq = a.seq;
    }
    // Every measurement the adapter used is one the driver sent, unaltered, and never older
    // than the one before it.
    let mut last_tick = 0;
    for m in seen {
        let sent = lg.measurements.get(&m.tick).expect("a sent measurement");
        assert_eq!(m, sent, "used measurement differs from the one sent");
        assert!(
            m.tick >= last_tick,
            "measurement {} used after {}",
            m.tick,
            last_tick
        );
        last_tick = m.tick;
    }
}

/// `flexjoint keygen` into `dir`: the key file's path and its key.
fn keygen(dir: &TempDir) -> (std::path::PathBuf, Auth) {
    let path = dir.0.join("hil.key");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .args(["keygen"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(out.status.success(), "{out:?}");
    (path.clone(), Auth::Key(Psk::from_file(&path).unwrap()))
}

/// `flexjoint driver` as a process, stdin piped (the operator's), and its address from its
/// first start-up line.
fn driver_process(args: &[&str]) -> (std::process::Child, SocketAddr, Vec<String>) {
    let mut child = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .arg("driver")
        .args(args)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("driver process");
    let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut banner = Vec::new();
    // The start-up lines end with the operator's.
    while banner
        .last()
        .is_none_or(|l: &String| !l.contains("operator commands"))
    {
        let mut line = String::new();
        if std::io::BufRead::read_line(&mut out, &mut line).unwrap() == 0 {
            panic!("the driver ended during start-up: {banner:?}");
        }
        banner.push(line);
    }
    let addr: SocketAddr = banner[0]
        .split("udp://")
        .nth(1)
        .and_then(|s| s.split(',').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("driver banner: {banner:?}"));
    // Keep reading its output, so that a full pipe never blocks it.
    std::thread::spawn(move || for _ in std::io::BufRead::lines(out) {});
    (child, addr, banner)
}

#[test]
fn a_dead_driver_fails_the_step_within_the_timeout() {
    let dir = TempDir::new("dead");
    let (key, auth) = keygen(&dir);
    let key = key.to_str().unwrap();
    let (mut child, addr, banner) = driver_process(&[
        "--sim",
        "--key-file",
        key,
        "--port",
        "0",
        "--status-every",
        "0",
    ]);
    // The start-up lines say how the loop runs: the key's fingerprint, the hybrid wait's
    // margin, and whether memory is locked (as root it is; else the line says why not).
    let text = banner.concat();
    let Auth::Key(k) = &auth else { unreachable!() };
    assert!(text.contains(&k.fingerprint()), "{text}");
    assert!(text.contains("spin 250 µs"), "{text}");
    assert!(
        text.contains("memory locked") || text.contains("RLIMIT_MEMLOCK"),
        "{text}"
    );
    let timeout = Duration::from_millis(200);
    let mut a = adapter_to(addr, &auth, timeout.as_millis() as u64);
    a.arm(0.0).unwrap();
    let (_, stats) = run_through_link(&mut a, &Push::none(), 200, |_| {});
    assert_eq!(stats.errors + stats.discards, 0);

    child.kill().unwrap();
    child.wait().unwrap();
    let controller = Controller::new(paper_numbers()).unwrap();
    for k in 200..205 {
        let t = k as f64 * H;
        let u = controller.evaluate(t, &a.outputs().signals).unwrap().u;
        let start = Instant::now();
        let r = a.do_step(t, H, u);
        let took = start.elapsed();
        // The adapter's own bound is the timeout; the slack only covers a loaded scheduler.
        assert!(
            took < timeout + Duration::from_millis(300),
            "step took {took:?}"
        );
        match r {
            StepStatus::Error(msg) | StepStatus::Discard(msg) => {
                assert!(
                    msg.contains("gone") || msg.contains("not armed") || msg.contains("timeout"),
                    "{msg}"
                );
            }
            other => panic!("a step without a driver: {other:?}"),
        }
    }
}

/// Runs an adapter loop against the driver named by FLEXJOINT_HIL_CHILD (as a separate process
/// for `a_killed_adapter_process_leaves_zero_torque`); without it, the same loop against an
/// in-process driver.
#[test]
fn child_adapter() {
    let (addr, auth, steps, _d) = match std::env::var("FLEXJOINT_HIL_CHILD") {
        Ok(a) => {
            let key = std::env::var("FLEXJOINT_HIL_CHILD_KEY").unwrap();
            let auth = Auth::Key(Psk::from_file(std::path::Path::new(&key)).unwrap());
            (a.parse().unwrap(), auth, 20_000, None)
        }
        Err(_) => {
            let d = sim_driver(DriverConfig {
                watchdog: Duration::from_millis(500),
                ..quiet()
            });
            (d.addr(), d.auth().clone(), 100, Some(d))
        }
    };
    let mut a = adapter_to(addr, &auth, 500);
    a.arm(0.0).unwrap();
    let (_, stats) = run_through_link(&mut a, &Push::none(), steps, |_| {});
    assert_eq!(stats.errors, 0);
}

#[test]
fn a_killed_adapter_process_leaves_zero_torque_within_the_watchdog() {
    let watchdog = Duration::from_millis(40);
    let d = sim_driver(DriverConfig {
        watchdog,
        ..quiet()
    });
    let dir = TempDir::new("child");
    let key = dir.0.join("hil.key");
    match d.auth() {
        Auth::Key(k) => k.write_new(&key).unwrap(),
        Auth::Insecure => unreachable!("the default is a key"),
    }
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "child_adapter",
            "--exact",
            "--nocapture",
            "--test-threads=1",
        ])
        .env("FLEXJOINT_HIL_CHILD", d.addr().to_string())
        .env("FLEXJOINT_HIL_CHILD_KEY", &key)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("adapter process");
    let s = wait_for(&d, Duration::from_secs(20), |s| {
        s.state == DriverState::Armed && s.counters.applied >= 300
    });
    let alive = child.try_wait().unwrap().is_none();
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(alive, "the adapter process ended early");
    assert!(s.counters.applied >= 300, "{:?}", s.counters);
    let s = wait_for(&d, Duration::from_secs(3), |s| {
        s.state == DriverState::Faulted
    });
    assert_eq!(
        (s.state, s.fault, s.torque),
        (DriverState::Faulted, Fault::Watchdog, [0.0; 2])
    );
    let after = (s.fault_tick - s.last_applied_tick) as f64 * 1e-3;
    let overslept = s.counters.missed_deadlines as f64 * 1e-3;
    assert!(
        after <= watchdog.as_secs_f64() + 2e-3 + overslept,
        "torque zero {after} s after the last command"
    );
}

fn driver_for_fuzz() -> &'static DriverHandle {
    static D: std::sync::OnceLock<DriverHandle> = std::sync::OnceLock::new();
    D.get_or_init(|| {
        sim_driver(DriverConfig {
            realtime: false,
            ..quiet()
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn arbitrary_bytes_never_crash_the_decoder(bytes in proptest::collection::vec(any::<u8>(), 0..400)) {
        let _ = protocol::decode(&bytes);
    }

    /// Authentic datagrams (tagged with the driver's handshake key, so that they pass
    /// authentication) with arbitrary kind, version and payload reach the driver's decoding and
    /// handling, and arbitrary tags do not; whatever they say, the driver keeps running and
    /// applies nothing without a session.
    #[test]
    fn arbitrary_datagrams_never_crash_the_driver(
        kind in 0u8..16,
        version in prop_oneof![Just(protocol::VERSION), any::<u8>()],
        header in proptest::collection::vec(any::<u8>(), 24),
        payload in proptest::collection::vec(any::<u8>(), 0..200),
        tag in proptest::collection::vec(any::<u8>(), 16),
        raw in proptest::collection::vec(any::<u8>(), 0..300),
    ) {
        let d = driver_for_fuzz();
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut b = Vec::new();
        b.extend_from_slice(&protocol::MAGIC);
        b.push(version);
        b.push(kind);
        b.extend_from_slice(&(payload.len() as u16).to_le_bytes());
        b.extend_from_slice(&[0; 4]);
        b.extend_from_slice(&header[4..]);
        b.extend_from_slice(&payload);
        let mut forged = b.clone();
        b.extend_from_slice(&d.auth().hello_keys().c2d.tag(&b));
        forged[8..12].copy_from_slice(&header[..4]);
        forged.extend_from_slice(&tag);
        sock.send_to(&b, d.addr()).unwrap();
        sock.send_to(&forged, d.addr()).unwrap();
        sock.send_to(&raw, d.addr()).unwrap();
        prop_assert!(d.is_running());
        prop_assert_eq!(d.snapshot().counters.applied, 0);
    }
}

#[test]
fn after_a_fuzz_storm_the_driver_still_serves_a_session() {
    let d = sim_driver(DriverConfig {
        watchdog: Duration::from_millis(500),
        ..quiet()
    });
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let mut rng = XorShift(12345);
    let hello_key = d.auth().hello_keys().c2d;
    for _ in 0..5000 {
        let n = (rng.next() % 300) as usize;
        let mut b: Vec<u8> = (0..n).map(|_| rng.next() as u8).collect();
        if n >= 8 && rng.next().is_multiple_of(2) {
            b[..4].copy_from_slice(&protocol::MAGIC);
            b[4] = protocol::VERSION;
        }
        // A quarter authentic (the handshake key, session 0), to reach the decoder.
        if n >= 48 && rng.next().is_multiple_of(4) {
            b[8..12].copy_from_slice(&[0; 4]);
            let tag = hello_key.tag(&b[..n - 16]);
            b[n - 16..].copy_from_slice(&tag);
        }
        sock.send_to(&b, d.addr()).unwrap();
    }
    let s = wait_for(&d, Duration::from_secs(3), |s| {
        s.counters.link.received >= 4000
    });
    assert!(d.is_running());
    assert_eq!(s.counters.applied, 0);
    assert_eq!(s.counters.sessions, 0);
    assert_eq!(
        s.state,
        DriverState::Idle,
        "nothing opened a session: {:?}",
        s.counters
    );
    let mut a = adapter_of(&d, 500);
    a.arm(0.0).unwrap();
    let (_, stats) = run_through_link(&mut a, &Push::none(), 100, |_| {});
    assert_eq!(stats.errors, 0);
}

/// A co-simulation master's loop over the controller FMU and a plant-like FMU (the plant or the
/// adapter: the same inputs and outputs), direct feedthrough as `runner::cosim` runs it; the tip
/// at every communication point.
fn cosim_tips(
    ctl: &mut flexjoint::runner::cosim::Slave,
    plant: &mut flexjoint::runner::cosim::Slave,
    push: &Push,
    n: usize,
) -> Vec<[f64; 2]> {
    use flexjoint::runner::cosim::{CONTROLLER_IN, PLANT_OUT_TO_CONTROLLER};
    let mut plant_out: Vec<&str> = PLANT_OUT_TO_CONTROLLER.to_vec();
    plant_out.extend(["p[1]", "p[2]"]);
    let plant_out = plant.vrs(&plant_out).unwrap();
    let plant_in = plant
        .vrs(&["u[1]", "u[2]", "F_ext[1]", "F_ext[2]"])
        .unwrap();
    let ctl_in = ctl.vrs(CONTROLLER_IN).unwrap();
    let ctl_u = ctl.vrs(&["u[1]", "u[2]"]).unwrap();
    let mut tips = Vec::with_capacity(n);
    let (mut y, mut u) = ([0.0; 12], [0.0; 2]);
    for k in 0..n {
        let t = k as f64 * H;
        plant.put(&plant_in[2..], &push.at(t).0, t).unwrap();
        plant.get(&plant_out, &mut y, t).unwrap();
        tips.push([y[10], y[11]]);
        ctl.put(&ctl_in, &y[..10], t).unwrap();
        ctl.get(&ctl_u, &mut u, t).unwrap();
        plant.put(&plant_in[..2], &u, t).unwrap();
        ctl.step(t, H).unwrap();
        plant.step(t, H).unwrap_or_else(|e| panic!("step {k}: {e}"));
    }
    plant.terminate();
    ctl.terminate();
    tips
}

/// As a co-simulation tool runs a session: the ImpedanceController FMU with the
/// FlexibleJointArmHIL FMU (the simulated Rapier robot behind it), against the ImpedanceController
/// FMU with the FlexibleJointArm FMU, same scenario, all loaded from their packaged .fmu files
/// through the FMI 2.0 C ABI.
#[test]
fn controller_fmu_with_the_adapter_fmu_reproduces_the_loop_with_the_plant_fmu() {
    use flexjoint::fmi::package;
    use flexjoint::runner::cosim::{Slave, Value};
    let _serial = paced();
    try_realtime(40);
    let dir = std::env::temp_dir().join(format!("flexjoint-hil-fmu-{}", std::process::id()));
    let lib = package::built_library().expect("the cdylib beside the test binary");
    let ctl_path = package::write_fmu(&flexjoint::fmus::controller::ENTRY, &lib, &dir).unwrap();
    let hil_path = package::write_fmu(&flexjoint::fmus::plant_hil::ENTRY, &lib, &dir).unwrap();
    let plant_path = package::write_fmu(&flexjoint::fmus::plant::ENTRY, &lib, &dir).unwrap();
    let push = Push::paper();
    let duration = 5.0;
    let n = (duration / H).round() as usize;

    let mut ctl = Slave::load(&ctl_path, "controller").unwrap();
    let mut plant = Slave::load(&plant_path, "plant").unwrap();
    ctl.setup(&[], duration).unwrap();
    plant.setup(&[], duration).unwrap();
    ctl.exit_init().unwrap();
    plant.exit_init().unwrap();
    let with_plant = cosim_tips(&mut ctl, &mut plant, &push, n);

    // The importer of this test sets no String parameter (key_file): the point here is the
    // loop, so the driver and the FMU run insecure; python/tests/test_hil_fmu.py drives the FMU
    // with its key file.
    let d = sim_driver(DriverConfig {
        auth: Auth::Insecure,
        ..paced_driver()
    });
    {
        // The default is the secure path: without key_file and without insecure, initialization
        // fails and says what to set.
        let mut hil = Slave::load(&hil_path, "robot").unwrap();
        hil.setup(
            &[("driver_port".into(), Value::Integer(d.addr().port() as i32))],
            duration,
        )
        .unwrap();
        let e = hil.exit_init().unwrap_err().to_string();
        assert!(e.contains("Error"), "{e}");
    }
    let mut ctl = Slave::load(&ctl_path, "controller").unwrap();
    let mut hil = Slave::load(&hil_path, "robot").unwrap();
    assert!(
        Slave::load(&hil_path, "second robot").is_err(),
        "FlexibleJointArmHIL is instantiated once per process"
    );
    ctl.setup(&[], duration).unwrap();
    hil.setup(
        &[
            ("driver_port".into(), Value::Integer(d.addr().port() as i32)),
            ("insecure".into(), Value::Boolean(true)),
            ("timeout".into(), Value::Real(1.0)),
            ("realtime".into(), Value::Boolean(false)),
        ],
        duration,
    )
    .unwrap();
    ctl.exit_init().unwrap();
    hil.exit_init().unwrap();
    let with_robot = cosim_tips(&mut ctl, &mut hil, &push, n);
    let snap = d.snapshot();
    let _ = std::fs::remove_dir_all(&dir);

    let worst = max_distance(&with_robot, &with_plant);
    let c = snap.counters;
    eprintln!(
        "FMUs: adapter + Rapier robot vs plant FMU: max tip difference {worst:.3e} m; driver applied {} of {n}, held {}, late {}, missed deadlines {}, longest hold {:?}",
        c.applied, c.held, c.late, c.missed_deadlines, longest_hold(&snap)
    );
    if on_time(&snap, n) {
        assert!(
            worst < ROUNDING_M,
            "every command on time, yet {worst} m apart"
        );
    }
    assert!(
        worst < LINK_TOLERANCE_M,
        "tip differs by {worst} m from the loop with the plant FMU ({c:?})"
    );
}

/// The driver's default rate and deflection limits stay out of the way of the paper's experiment
/// (with its pushes) by a factor of two, so that they only catch what is wrong; its torque limits
/// are the physical drives' and are not part of this claim.
#[test]
fn default_rate_and_deflection_limits_leave_the_paper_experiment_alone() {
    let r = closed_loop::run(&LoopConfig {
        push: Push::paper(),
        ..LoopConfig::default()
    })
    .unwrap();
    let l = Limits::default();
    // Arming starts the torque from zero, so the first command is a step too.
    let mut previous = [0.0; 2];
    for s in &r {
        let rate = [0, 1].map(|i| (s.applied[i] - previous[i]).abs() / H);
        let deflection = [0, 1].map(|i| (s.inputs.theta_m[i] - s.inputs.theta[i]).abs());
        assert!(
            rate[0] < 0.5 * l.du_max[0] && rate[1] < 0.5 * l.du_max[1],
            "t = {}: du/dt = {rate:?}",
            s.t
        );
        assert!(
            deflection[0] < 0.5 * l.deflection_max[0] && deflection[1] < 0.5 * l.deflection_max[1],
            "t = {}: deflection {deflection:?}",
            s.t
        );
        previous = s.applied;
    }
}

/// The law with the paper's torque limits (25 N.m), as before the drives' limits became the
/// controller's default: these experiments are about the plant and the link, not the drives.
fn paper_numbers() -> ControllerParams {
    ControllerParams {
        u_max: flexjoint::control::PAPER_U_MAX,
        ..ControllerParams::default()
    }
}

// ---------------------------------------------------------------------------------------------
// Strangers: processes without the key, on 127.0.0.2, that know everything but the key (the
// session id, the tick, what the client sent). None of them may open, hold, arm, command,
// release or disarm anything, in any state of the driver; the client keeps its robot.

/// A process without the key.
struct Stranger {
    sock: UdpSocket,
    to: SocketAddr,
    /// Datagrams sent that the driver must find unauthenticated.
    forged: u64,
    /// Replays of the client's own datagrams (authentic, from the wrong address).
    replayed: u64,
}

impl Stranger {
    fn new(to: SocketAddr) -> Stranger {
        let sock = UdpSocket::bind("127.0.0.2:0").expect("127.0.0.2 is loopback on Linux");
        sock.set_nonblocking(true).unwrap();
        Stranger {
            sock,
            to,
            forged: 0,
            replayed: 0,
        }
    }

    fn send(&self, b: &[u8]) {
        let _ = self.sock.send_to(b, self.to);
    }

    /// Every request there is (Hello included), as a stranger can make it for session
    /// `session` at driver tick `tick`: tagged with a key of its own, with the insecure link's
    /// CRC, with a zero tag, and with the session's id but a fresh key; each request twice,
    /// with a small and a huge sequence number.
    fn attack(&mut self, session: u32, tick: u64) {
        let own = Auth::generate().unwrap();
        let keys = [
            own.session_keys(&[1; 16], &[2; 16], session).c2d,
            own.hello_keys().c2d,
            protocol::MacKey::Crc,
        ];
        let bodies = [
            Body::Hello {
                nonce: [7; 16],
                cookie: [0; 16],
            },
            ARM,
            Body::Command {
                for_tick: tick,
                u: [0.2, 0.1],
                f_ext: [0.0; 2],
            },
            Body::Command {
                for_tick: tick + 1,
                u: [0.2, 0.1],
                f_ext: [0.0; 2],
            },
            Body::Release,
            Body::Disarm,
            Body::EStop,
            Body::Bye,
            Body::StatusRequest,
            Body::Ping,
        ];
        let mut buf = [0u8; MAX_DATAGRAM];
        for body in bodies {
            let id = if matches!(body, Body::Hello { .. }) {
                0
            } else {
                session
            };
            for seq in [1, 1_000_000] {
                let h = Header {
                    session: id,
                    seq,
                    send_ns: protocol::monotonic_ns(),
                    echo_ns: 0,
                };
                for key in &keys {
                    let n = protocol::encode(&h, &body, key, &mut buf);
                    self.send(&buf[..n]);
                    buf[n - 16..n].fill(0);
                    self.send(&buf[..n]);
                    self.forged += 2;
                }
            }
        }
    }

    /// The client's datagrams, replayed from the stranger's address.
    fn replay(&mut self, datagrams: &[Vec<u8>]) {
        for b in datagrams {
            self.send(b);
            self.replayed += 1;
        }
    }

    /// Datagrams the stranger received.
    fn answers(&self) -> usize {
        let mut buf = [0u8; 512];
        let mut n = 0;
        while self.sock.recv(&mut buf).is_ok() {
            n += 1;
        }
        n
    }
}

/// The driver of the stranger tests: the Rapier robot, a short watchdog, the applied log.
fn guarded_driver(lease: Duration) -> DriverHandle {
    guarded_driver_with(lease, Duration::from_millis(100))
}

fn guarded_driver_with(lease: Duration, watchdog: Duration) -> DriverHandle {
    sim_driver(DriverConfig {
        watchdog,
        lease,
        record_applied: 100_000,
        ..quiet()
    })
}

/// Waits until the driver has counted every stranger datagram, then checks that nothing but
/// counters moved: state, fault, e-stops, session, torque and the applied log as `before`, and
/// the stranger answered never.
fn nothing_moved(d: &DriverHandle, x: &Stranger, before: &Snapshot, what: &str) -> Snapshot {
    let c0 = before.counters;
    wait_for(d, Duration::from_secs(3), |s| {
        s.counters.link.unauthenticated >= c0.link.unauthenticated + x.forged
            && s.counters.link.foreign >= c0.link.foreign + x.replayed
    });
    std::thread::sleep(Duration::from_millis(5));
    let s = d.snapshot();
    let c = s.counters;
    assert_eq!(
        (
            c.link.unauthenticated - c0.link.unauthenticated,
            c.link.foreign - c0.link.foreign
        ),
        (x.forged, x.replayed),
        "{what}: every forged datagram unauthenticated, every replay foreign: {c:?}"
    );
    assert_eq!(
        (s.state, s.fault, s.estop, s.session, s.torque),
        (
            before.state,
            before.fault,
            before.estop,
            before.session,
            before.torque
        ),
        "{what}: a stranger moved something"
    );
    assert_eq!(s.applied.len(), before.applied.len(), "{what}: applied");
    assert_eq!(
        (c.sessions, c.applied, c.refused),
        (c0.sessions, c0.applied, c0.refused),
        "{what}"
    );
    assert_eq!(x.answers(), 0, "{what}: a stranger was answered");
    eprintln!(
        "{what}: {} forged and {} replayed datagrams from a stranger, 0 answered, 0 applied",
        x.forged, x.replayed
    );
    s
}

#[test]
fn a_stranger_cannot_take_or_move_a_ready_session() {
    let d = guarded_driver(Duration::from_secs(5));
    let mut c = RawClient::connect(d.addr(), d.auth());
    let before = wait_for(&d, Duration::from_secs(2), |s| {
        s.state == DriverState::Ready
    });
    assert_eq!(before.state, DriverState::Ready);
    let mut x = Stranger::new(d.addr());
    x.attack(c.session, before.tick);
    x.replay(&c.sent);
    nothing_moved(&d, &x, &before, "Ready");
    // The client's next request is still its own: it arms and commands.
    c.arm();
    let seq = c.apply(&d, [0.2, 0.1]);
    assert!(d.snapshot().applied.iter().any(|a| a.seq == seq));
}

#[test]
fn a_stranger_cannot_take_a_session_after_its_watchdog_tripped() {
    let d = guarded_driver(Duration::from_secs(5));
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    c.apply(&d, [0.2, 0.1]);
    // The client goes silent: the watchdog zeroes the torque.
    let before = wait_for(&d, Duration::from_secs(2), |s| {
        s.state == DriverState::Faulted
    });
    assert_eq!((before.fault, before.torque), (Fault::Watchdog, [0.0; 2]));
    let mut x = Stranger::new(d.addr());
    x.attack(c.session, before.tick);
    x.replay(&c.sent);
    nothing_moved(&d, &x, &before, "Faulted after the watchdog");
    // Within the lease, the robot is the client's to take back.
    c.arm();
    c.apply(&d, [0.2, 0.1]);
    assert_eq!(d.snapshot().state, DriverState::Armed);
}

#[test]
fn a_stranger_cannot_release_or_take_a_session_after_its_estop() {
    let d = guarded_driver(Duration::from_secs(5));
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    c.apply(&d, [0.2, 0.1]);
    assert!(matches!(c.request(Body::EStop), Some(Body::Status(_))));
    let before = wait_for(&d, Duration::from_secs(2), |s| s.fault == Fault::EStop);
    assert_eq!(
        (before.state, before.estop, before.torque),
        (DriverState::Faulted, estop::NETWORK, [0.0; 2])
    );
    let mut x = Stranger::new(d.addr());
    x.attack(c.session, before.tick);
    x.replay(&c.sent);
    nothing_moved(&d, &x, &before, "Faulted after the e-stop");
    // The client itself must release before arming.
    assert!(matches!(
        c.request(ARM),
        Some(Body::Refused {
            reason: Fault::EStop,
            ..
        })
    ));
    assert!(matches!(
        c.request(Body::Release),
        Some(Body::Status(DriverStatus { estop: 0, .. }))
    ));
    c.arm();
    c.apply(&d, [0.2, 0.1]);
}

#[test]
fn the_handshake_race_is_never_won_by_a_stranger_or_a_replayed_hello() {
    let d = guarded_driver(Duration::from_secs(5));
    let mut earlier = RawClient::bind("127.0.0.1:0", d.addr(), d.auth());
    earlier.hello().expect("a Welcome");
    let mut x = Stranger::new(d.addr());
    let others: Vec<Stranger> = (0..5).map(|_| Stranger::new(d.addr())).collect();
    let mut won = 0;
    for attempt in 0..5 {
        let mut c = RawClient::bind("127.0.0.1:0", d.addr(), d.auth());
        assert!(matches!(
            c.hello().map(|w| w.body),
            Some(Body::Welcome { .. })
        ));
        // Right after the client's Welcome, before its first datagram: a stranger's Hellos, the
        // client's own Hellos replayed from five other addresses (more than the driver keeps
        // offers for), and an earlier client's.
        x.attack(0, 0);
        for _ in 0..5 {
            x.send(&c.hello);
            x.send(&c.hello_first);
            x.send(&earlier.hello);
        }
        for y in &others {
            y.send(&c.hello);
            y.send(&c.hello_first);
        }
        match c.confirm().map(|d| d.body) {
            Some(Body::Status(_)) => {}
            other => panic!("attempt {attempt}: the client lost its handshake: {other:?}"),
        }
        c.arm();
        c.apply(&d, [0.1, 0.1]);
        let mine = Some((c.session, c.sock.local_addr().unwrap()));
        let s = wait_for(&d, Duration::from_secs(1), |s| s.session == mine);
        assert_eq!(s.session, mine, "attempt {attempt}");
        won += 1;
        assert!(matches!(c.request(Body::Bye), Some(Body::Status(_))));
        let _ = x.answers();
    }
    assert_eq!(won, 5);
    eprintln!(
        "handshake race: the client won {won} of 5, against {} forged datagrams (Hellos and requests) and 125 replayed Hellos from 6 addresses",
        x.forged
    );
}

/// The kinds of the datagrams a stranger received.
fn kinds_heard(x: &Stranger) -> Vec<Kind> {
    let mut buf = [0u8; 512];
    let mut kinds = Vec::new();
    let deadline = Instant::now() + Duration::from_millis(300);
    while Instant::now() < deadline {
        match x.sock.recv(&mut buf) {
            Ok(n) => kinds.push(protocol::decode(&buf[..n]).unwrap().body.kind()),
            Err(_) => std::thread::sleep(Duration::from_millis(5)),
        }
    }
    kinds
}

#[test]
fn a_replayed_hello_is_worthless_and_tells_nothing() {
    let d = guarded_driver_with(Duration::from_secs(5), Duration::from_secs(3));
    // The robot free: replays of a client's Hellos (with and without its cookie) from another
    // address are answered with a Challenge only, never a Welcome, and open no offer.
    let mut gone = RawClient::connect(d.addr(), d.auth());
    assert!(matches!(gone.request(Body::Bye), Some(Body::Status(_))));
    let x = Stranger::new(d.addr());
    let free = wait_for(&d, Duration::from_secs(2), |s| {
        s.session.is_none() && s.counters.sessions == 1
    });
    for _ in 0..5 {
        x.send(&gone.hello);
        x.send(&gone.hello_first);
    }
    let heard_free = kinds_heard(&x);
    assert_eq!(heard_free, vec![Kind::Challenge; 10], "robot free");
    let s = d.snapshot();
    assert_eq!(
        (s.counters.sessions, s.counters.refused),
        (free.counters.sessions, free.counters.refused)
    );

    // A session holds the robot: the same replays hear the same, not Busy; from the client's
    // own address its counted Hello is a duplicate and its first one gets a Challenge; the
    // session stays armed and its own.
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    c.apply(&d, [0.2, 0.1]);
    let before = d.snapshot();
    for _ in 0..5 {
        x.send(&c.hello);
        x.send(&c.hello_first);
        x.send(&gone.hello);
        c.sock.send(&c.hello).unwrap();
    }
    let heard_held = kinds_heard(&x);
    assert_eq!(heard_held, vec![Kind::Challenge; 15], "robot held");
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.counters.link.duplicate >= before.counters.link.duplicate + 5
    });
    assert_eq!(
        s.counters.link.duplicate - before.counters.link.duplicate,
        5
    );
    assert_eq!(
        (s.counters.refused, s.counters.sessions),
        (before.counters.refused, before.counters.sessions)
    );
    assert_eq!((s.state, s.session), (DriverState::Armed, before.session));
    // Still the client's: its commands are applied.
    c.apply(&d, [0.25, 0.1]);
    assert_eq!(d.snapshot().state, DriverState::Armed);
    // A key holder's fresh Hello is what hears Busy.
    let mut other = RawClient::bind("127.0.0.1:0", d.addr(), d.auth());
    assert!(matches!(
        other.hello().map(|d| d.body),
        Some(Body::Refused {
            reason: Fault::Busy,
            ..
        })
    ));
    eprintln!(
        "replayed Hello: 10 replays with the robot free and 15 with it held, from a stranger's address, all answered Challenge (no Welcome, no Busy); 5 from the client's own address dropped as duplicates; no session opened, the running session armed throughout"
    );
}

#[test]
fn forged_tags_and_datagrams_of_an_earlier_session_move_only_counters() {
    let d = guarded_driver_with(Duration::from_secs(5), Duration::from_secs(3));
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    c.apply(&d, [0.2, 0.1]);
    let first = c.sent.clone();
    assert!(matches!(c.request(Body::Bye), Some(Body::Status(_))));
    c.open().unwrap();
    let second = c.sent.clone();
    assert!(matches!(c.request(Body::Bye), Some(Body::Status(_))));
    // The third session: the first is two sessions back (no key kept), the second the one
    // closed last (its keys kept to answer NoSession).
    c.open().unwrap();
    c.arm();
    c.apply(&d, [0.2, 0.1]);
    let before = wait_for(&d, Duration::from_millis(100), |_| false);

    let m = c.measurement();
    let mut x = Stranger::new(d.addr());
    // Forged: a command of the session with one bit flipped, in the tag or in the torque,
    // sent from the client's own address.
    let valid = c.encode(Body::Command {
        for_tick: m.tick,
        u: [0.3, 0.1],
        f_ext: [0.0; 2],
    });
    for i in [valid.len() - 1, valid.len() - 16, 40, 8] {
        let mut b = valid.clone();
        b[i] ^= 1;
        c.sock.send(&b).unwrap();
        x.forged += 1;
    }
    // The first session's datagrams, from the client's address and the stranger's: no key is
    // kept for it.
    for b in &first {
        c.sock.send(b).unwrap();
        x.send(b);
        x.forged += 2;
    }
    let s = nothing_moved(
        &d,
        &x,
        &before,
        "forged tags, the first session's datagrams",
    );
    // The second session's (closed last), from the client's address: authentic, each one seen
    // before there, so dropped as duplicates; none is answered or applied.
    for b in &second {
        c.sock.send(b).unwrap();
    }
    let s2 = wait_for(&d, Duration::from_secs(2), |t| {
        t.counters.link.duplicate >= s.counters.link.duplicate + second.len() as u64
    });
    assert_eq!(
        s2.counters.link.duplicate - s.counters.link.duplicate,
        second.len() as u64
    );
    assert_eq!(
        (s2.counters.applied, s2.state, s2.session),
        (s.counters.applied, s.state, s.session)
    );
    // The session goes on.
    c.apply(&d, [0.25, 0.1]);
}

#[test]
fn the_lease_keeps_a_silent_client_its_robot_and_then_frees_it() {
    let lease = Duration::from_millis(400);
    let d = guarded_driver(lease);
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    c.apply(&d, [0.2, 0.1]);
    // Silent for half the lease: the watchdog has stopped the robot, the session is still
    // the client's, and a second holder of the key is refused.
    std::thread::sleep(lease / 2);
    let s = d.snapshot();
    assert_eq!((s.state, s.fault), (DriverState::Faulted, Fault::Watchdog));
    assert_eq!(s.session.map(|x| x.0), Some(c.session));
    let mut other = RawClient::bind("127.0.0.1:0", d.addr(), d.auth());
    assert_eq!(other.open(), Err(Some(Fault::Busy)));
    c.arm();
    c.apply(&d, [0.2, 0.1]);
    // Silent for twice the lease: the session is closed, the robot free.
    let s = wait_for(&d, lease * 4, |s| s.session.is_none());
    assert_eq!(s.session, None, "the lease ran out");
    assert_eq!(s.counters.expired, 1);
    assert_eq!(
        (s.state, s.fault, s.torque),
        (DriverState::Faulted, Fault::Watchdog, [0.0; 2]),
        "the fault outlives the session"
    );
    assert!(matches!(
        c.request(Body::StatusRequest),
        Some(Body::Refused {
            reason: Fault::NoSession,
            ..
        })
    ));
    other.open().expect("the robot is free");
    other.arm();
    other.apply(&d, [0.1, 0.1]);
    assert!(matches!(other.request(Body::Bye), Some(Body::Status(_))));

    // The adapter opens a new session by itself when it arms after the lease ran out.
    let mut a = adapter_of(&d, 500);
    let first = a.session();
    std::thread::sleep(lease * 2);
    a.arm(0.0)
        .expect("arming after the lease opens a new session");
    assert_ne!(a.session(), first);
    let (_, stats) = run_through_link(&mut a, &Push::none(), 50, |_| {});
    assert_eq!(stats.errors, 0);
}

/// A robot with a hardware e-stop input and a sensor that can be broken, around the simulated
/// Rapier arm.
struct Wired {
    inner: SimRobot<RapierPlant>,
    estop: Arc<AtomicBool>,
    broken: Arc<AtomicBool>,
}

impl RobotDriver for Wired {
    fn info(&self) -> RobotInfo {
        self.inner.info()
    }
    fn read(&mut self) -> Result<Sensors, RobotError> {
        if self.broken.load(Ordering::Relaxed) {
            return Err(RobotError("the encoder bus is down".into()));
        }
        self.inner.read()
    }
    fn write_torque(&mut self, u: [f64; 2]) -> Result<(), RobotError> {
        self.inner.write_torque(u)
    }
    fn disable(&mut self) {
        self.inner.disable()
    }
    fn estop_engaged(&mut self) -> bool {
        self.estop.load(Ordering::Relaxed)
    }
    fn set_push(&mut self, f: [f64; 2]) {
        self.inner.set_push(f)
    }
    fn advance(&mut self, h: f64) {
        self.inner.advance(h)
    }
    fn recover(&mut self) -> Result<(), RobotError> {
        self.inner.recover()
    }
}

fn wired_driver(cfg: DriverConfig) -> (DriverHandle, Arc<AtomicBool>, Arc<AtomicBool>) {
    let estop = Arc::new(AtomicBool::new(false));
    let broken = Arc::new(AtomicBool::new(false));
    let robot = Wired {
        inner: SimRobot::new(RapierPlant::new(PlantParams::default()).unwrap()),
        estop: estop.clone(),
        broken: broken.clone(),
    };
    (driver::spawn(cfg, robot).unwrap(), estop, broken)
}

#[test]
fn estops_are_released_only_by_who_may() {
    let (d, hardware, _) = wired_driver(DriverConfig {
        watchdog: Duration::from_millis(500),
        record_applied: 10_000,
        ..quiet()
    });
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    let refused = |b: Option<Body>, kind: Kind| matches!(b, Some(Body::Refused { request, reason: Fault::EStop, .. }) if request == kind as u8);

    // The operator's e-stop: the session cannot release it, a stranger even less.
    d.operator(Operator::EStop);
    let before = wait_for(&d, Duration::from_secs(2), |s| s.estop == estop::OPERATOR);
    assert_eq!(
        (before.state, before.fault),
        (DriverState::Faulted, Fault::EStop)
    );
    assert!(refused(c.request(Body::Release), Kind::Release));
    assert!(refused(c.request(ARM), Kind::Arm));
    let before = d.snapshot();
    let mut x = Stranger::new(d.addr());
    x.attack(c.session, before.tick);
    nothing_moved(&d, &x, &before, "the operator's e-stop");
    d.operator(Operator::Release);
    wait_for(&d, Duration::from_secs(2), |s| s.estop == 0);
    c.arm();

    // The session's own e-stop: the operator may release it too.
    assert!(matches!(c.request(Body::EStop), Some(Body::Status(_))));
    wait_for(&d, Duration::from_secs(2), |s| s.estop == estop::NETWORK);
    d.operator(Operator::Release);
    wait_for(&d, Duration::from_secs(2), |s| s.estop == 0);
    c.arm();

    // The hardware's: neither the session nor the operator releases it; the hardware does.
    hardware.store(true, Ordering::Relaxed);
    let s = wait_for(&d, Duration::from_secs(2), |s| s.estop == estop::HARDWARE);
    assert_eq!((s.state, s.fault), (DriverState::Faulted, Fault::EStop));
    assert!(refused(c.request(Body::Release), Kind::Release));
    d.operator(Operator::Release);
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(d.snapshot().estop, estop::HARDWARE);
    assert!(refused(c.request(ARM), Kind::Arm));
    hardware.store(false, Ordering::Relaxed);
    wait_for(&d, Duration::from_secs(2), |s| s.estop == 0);
    c.arm();
    c.apply(&d, [0.1, 0.1]);

    // The operator may also end the session; its client is told so.
    d.operator(Operator::Close);
    wait_for(&d, Duration::from_secs(2), |s| s.session.is_none());
    assert!(matches!(
        c.request(Body::StatusRequest),
        Some(Body::Refused {
            reason: Fault::NoSession,
            ..
        })
    ));

    // An orphaned e-stop: a session that leaves (Bye, here) with its e-stop engaged hands it to
    // the operator; the next key holder can neither release it nor arm.
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    assert!(matches!(c.request(Body::EStop), Some(Body::Status(_))));
    assert!(matches!(c.request(Body::Bye), Some(Body::Status(_))));
    // (Waiting on what the close changes: the snapshot lags the driver by up to a tick.)
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.session.is_none() && s.estop == estop::OPERATOR
    });
    assert_eq!(
        (s.estop, s.state, s.fault),
        (estop::OPERATOR, DriverState::Faulted, Fault::EStop)
    );
    let mut next = RawClient::connect(d.addr(), d.auth());
    assert!(refused(next.request(Body::Release), Kind::Release));
    assert!(refused(next.request(ARM), Kind::Arm));
    assert_eq!(d.snapshot().estop, estop::OPERATOR);
    d.operator(Operator::Release);
    wait_for(&d, Duration::from_secs(2), |s| s.estop == 0);
    next.arm();
    next.apply(&d, [0.1, 0.1]);
}

#[test]
fn pushes_beyond_the_limit_are_rejected_and_every_fault_clears_by_rearming() {
    let (d, _, broken) = wired_driver(DriverConfig {
        watchdog: Duration::from_millis(500),
        record_applied: 10_000,
        ..quiet()
    });
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    c.apply(&d, [0.1, 0.1]);
    let before = d.snapshot();
    let limit = Limits::default().f_ext_max[0];
    let pushes = [1e300, -1e300, limit * 1.01, f64::NAN, f64::INFINITY];
    for f in pushes {
        let m = c.measurement();
        c.send(Body::Command {
            for_tick: m.tick,
            u: [0.1, 0.1],
            f_ext: [0.0, f],
        });
    }
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.counters.rejected >= before.counters.rejected + pushes.len() as u64
    });
    assert_eq!(
        s.counters.rejected - before.counters.rejected,
        pushes.len() as u64
    );
    assert_eq!(s.counters.applied, before.counters.applied);
    assert_eq!((s.state, s.fault), (DriverState::Armed, Fault::None));

    // A sensor fault: arming is refused while its cause lasts, and works once it is gone,
    // without a restart.
    broken.store(true, Ordering::Relaxed);
    wait_for(&d, Duration::from_secs(2), |s| s.fault == Fault::Sensor);
    assert!(matches!(
        c.request(ARM),
        Some(Body::Refused {
            reason: Fault::Sensor,
            ..
        })
    ));
    broken.store(false, Ordering::Relaxed);
    c.arm();
    c.apply(&d, [0.1, 0.1]);

    // A simulated arm pushed out of the numbers (a driver whose push limit lets 1e300 N
    // through) starts again at its initial pose when re-armed.
    let d = sim_driver(DriverConfig {
        watchdog: Duration::from_millis(500),
        limits: Limits {
            f_ext_max: [1e301, 1e301],
            ..Limits::default()
        },
        record_applied: 10_000,
        ..quiet()
    });
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    c.apply_with_push(&d, [0.0; 2], [1e300, 1e300]);
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.state == DriverState::Faulted
    });
    assert!(
        matches!(s.fault, Fault::Sensor | Fault::Deflection),
        "the overflowed arm faults the driver: {:?}",
        s.fault
    );
    c.arm();
    c.apply(&d, [0.1, 0.1]);
    let m = c.measurement();
    assert!(m.theta.iter().chain(&m.p).all(|v| v.is_finite()), "{m:?}");
}

#[test]
fn the_driver_starts_only_with_a_key_of_its_owner_or_as_an_insecure_simulation() {
    let exe = env!("CARGO_BIN_EXE_flexjoint");
    let run = |args: &[&str]| {
        std::process::Command::new(exe)
            .args(args)
            .stdin(std::process::Stdio::null())
            .output()
            .unwrap()
    };
    let dir = TempDir::new("keys");
    let stderr = |o: &std::process::Output| String::from_utf8_lossy(&o.stderr).into_owned();

    let o = run(&["driver", "--sim", "--port", "0"]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("--key-file") && stderr(&o).contains("keygen"),
        "{}",
        stderr(&o)
    );

    let (key, _) = keygen(&dir);
    let key = key.to_str().unwrap();
    let o = run(&["keygen", key]);
    assert!(
        !o.status.success() && stderr(&o).contains("exists"),
        "{}",
        stderr(&o)
    );

    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(key, std::fs::Permissions::from_mode(0o644)).unwrap();
    let o = run(&["driver", "--sim", "--port", "0", "--key-file", key]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains(&format!("chmod 600 {key}")),
        "{}",
        stderr(&o)
    );

    let o = run(&[
        "driver",
        "--sim",
        "--insecure",
        "--port",
        "0",
        "--duration",
        "0.2",
        "--no-mlock",
        "--spin-us",
        "0",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(stderr(&o).contains("INSECURE"), "{}", stderr(&o));
}

#[test]
fn the_operator_at_the_driver_engages_and_releases_its_estop_on_stdin() {
    use std::io::Write;
    let dir = TempDir::new("operator");
    let (key, auth) = keygen(&dir);
    let (mut child, addr, _) = driver_process(&[
        "--sim",
        "--key-file",
        key.to_str().unwrap(),
        "--port",
        "0",
        "--status-every",
        "0",
        "--watchdog-ms",
        "500",
        "--spin-us",
        "0",
    ]);
    let mut stdin = child.stdin.take().unwrap();
    let mut a = adapter_to(addr, &auth, 500);
    a.arm(0.0).unwrap();
    let (_, stats) = run_through_link(&mut a, &Push::none(), 50, |_| {});
    assert_eq!(stats.errors, 0);
    writeln!(stdin, "estop").unwrap();
    let t0 = Instant::now();
    let mut msg = None;
    for k in 50..5000 {
        if let StepStatus::Error(e) = a.do_step(k as f64 * H, H, [0.0; 2]) {
            msg = Some(e);
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(5));
    }
    let msg = msg.expect("the operator's e-stop ends the step");
    assert!(msg.contains("e-stop"), "{msg}");
    a.release();
    match a.arm(0.0) {
        Err(HilError::Refused { reason, .. }) => assert_eq!(reason, Fault::EStop),
        other => panic!("the session released the operator's e-stop: {other:?}"),
    }
    writeln!(stdin, "release").unwrap();
    let mut armed = false;
    for _ in 0..50 {
        if a.arm(0.0).is_ok() {
            armed = true;
            break;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    assert!(armed, "armed after the operator's release");
    a.close().unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
}

/// What the bench reads: while capture is on, one lateness and one tick duration per tick, the
/// ticks taking some time but not the whole period on an idle link; off, nothing more; cleared,
/// nothing.
#[test]
fn capture_records_each_ticks_lateness_and_duration_and_stops_when_off() {
    let d = reference_driver(quiet());
    wait_for(&d, Duration::from_secs(2), |s| s.started);
    d.capture_lateness(true);
    let s = wait_for(&d, Duration::from_secs(5), |s| s.tick_ns.len() >= 100);
    d.capture_lateness(false);
    assert!(s.tick_ns.len() >= 100, "{} ticks captured", s.tick_ns.len());
    assert_eq!(s.lateness_ns.len(), s.tick_ns.len());
    assert!(s.tick_ns.iter().all(|&t| t > 0));
    // The reference robot's step and an idle socket: the median tick is far below 1 ms even on
    // a loaded machine.
    let mut t = s.tick_ns.clone();
    t.sort_unstable();
    assert!(
        t[t.len() / 2] < 500_000,
        "median tick {} ns",
        t[t.len() / 2]
    );
    // Off: what the loop published last is all there is.
    std::thread::sleep(Duration::from_millis(20));
    let n = d.snapshot().tick_ns.len();
    std::thread::sleep(Duration::from_millis(50));
    let after = d.snapshot();
    assert_eq!(after.tick_ns.len(), n);
    assert_eq!(after.lateness_ns.len(), n);
    d.clear_logs();
    let cleared = d.snapshot();
    assert!(cleared.tick_ns.is_empty() && cleared.lateness_ns.is_empty());
}

/// `--cpu` names a CPU of the machine, whatever CPU the caller itself is pinned to: a client
/// that pinned its own thread may still put the driver on another CPU; a CPU the machine does
/// not have is refused at start, naming the ones it has.
#[test]
fn the_driver_cpu_is_any_cpu_online_whatever_the_callers_affinity() {
    let n = flexjoint::hil::os::online_cpus();
    let last = n - 1;
    let snapshot = std::thread::spawn(move || {
        flexjoint::hil::os::pin_to_cpu(0).expect("CPU 0 is online");
        let d = sim_driver(DriverConfig {
            cpu: Some(last),
            ..quiet()
        });
        let s = wait_for(&d, Duration::from_secs(2), |s| s.tick > 0);
        (s.host.cpu, s.tick)
    })
    .join()
    .unwrap();
    assert_eq!(snapshot.0, Some(last as u16), "{snapshot:?}");
    assert!(snapshot.1 > 0);
    let robot = SimRobot::new(RapierPlant::new(PlantParams::default()).unwrap());
    let err = driver::spawn(
        DriverConfig {
            cpu: Some(n),
            ..quiet()
        },
        robot,
    )
    .err()
    .expect("a CPU beyond the machine is refused");
    assert_eq!(err.kind(), std::io::ErrorKind::InvalidInput);
    assert!(
        err.to_string()
            .contains(&format!("--cpu {n}: this machine has CPUs 0 to {last}")),
        "{err}"
    );
}

/// docs/hil-protocol.md, "Said plainly": each point as the code does it.
#[test]
fn the_points_the_protocol_document_says_plainly_hold() {
    let d = guarded_driver(Duration::from_secs(5));
    let raw = |session: u32, body: Body, key: &protocol::MacKey| {
        let h = Header {
            session,
            seq: 1,
            send_ns: protocol::monotonic_ns(),
            echo_ns: 0,
        };
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = protocol::encode(&h, &body, key, &mut buf);
        buf[..n].to_vec()
    };
    let mut c = RawClient::connect(d.addr(), d.auth());
    c.arm();
    let before = d.snapshot().counters;

    // Another version's datagram under an unknown session: bad_version.
    let mut other = raw(0x1234_5678, Body::StatusRequest, &c.hello_keys.c2d);
    other[4] = protocol::VERSION - 1;
    c.sock.send(&other).unwrap();
    // Session 0, authentic, not a Hello: rejected, unanswered.
    let zero = raw(0, Body::StatusRequest, &c.hello_keys.c2d);
    c.sock.send(&zero).unwrap();
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.counters.link.bad_version > before.link.bad_version
            && s.counters.rejected > before.rejected
    });
    assert_eq!(
        (
            s.counters.link.bad_version - before.link.bad_version,
            s.counters.link.unauthenticated - before.link.unauthenticated,
            s.counters.rejected - before.rejected,
        ),
        (1, 0, 1)
    );

    // A push of exactly f_ext_max, and a torque of exactly u_max, are applied as sent.
    let l = Limits::default();
    let seq = c.apply_with_push(&d, [0.0, 0.0], [l.f_ext_max[0], -l.f_ext_max[1]]);
    let a = *d.snapshot().applied.iter().find(|a| a.seq == seq).unwrap();
    assert_eq!(a.f_ext, [l.f_ext_max[0], -l.f_ext_max[1]]);

    // A Busy for an offer another client took first comes under the offer's own keys (the
    // RawClient opens it with them), and a Hello's Busy under the Hello key (checked in hello()).
    assert!(matches!(c.request(Body::Bye), Some(Body::Status(_))));
    let mut late = RawClient::bind("127.0.0.1:0", d.addr(), d.auth());
    assert!(matches!(
        late.hello().map(|d| d.body),
        Some(Body::Welcome { .. })
    ));
    let mut first = RawClient::connect(d.addr(), d.auth());
    assert!(matches!(
        late.confirm().map(|d| d.body),
        Some(Body::Refused {
            reason: Fault::Busy,
            ..
        })
    ));
    assert!(matches!(
        late.hello().map(|d| d.body),
        Some(Body::Refused {
            reason: Fault::Busy,
            ..
        })
    ));

    // The Welcome's state: Faulted, with the fault latched in an earlier session.
    first.arm();
    let tripped = wait_for(&d, Duration::from_secs(2), |s| s.fault == Fault::Watchdog);
    assert_eq!(tripped.state, DriverState::Faulted);
    assert!(matches!(first.request(Body::Bye), Some(Body::Status(_))));
    let mut next = RawClient::bind("127.0.0.1:0", d.addr(), d.auth());
    match next.hello().map(|d| d.body) {
        Some(Body::Welcome { state, fault, .. }) => {
            assert_eq!((state, fault), (DriverState::Faulted, Fault::Watchdog))
        }
        other => panic!("no Welcome: {other:?}"),
    }
}

/// The fuzz target `datagram`'s seed corpus (fuzz/corpus/datagram, docs/fuzzing.md) is a datagram
/// of every kind as this protocol makes it, tagged with the target's key and with the insecure
/// link's CRC: regenerated with `FLEXJOINT_BLESS=1` when the protocol changes, checked otherwise.
#[test]
fn the_datagram_fuzz_seeds_are_the_protocol_of_this_version() {
    use flexjoint::hil::protocol::{capabilities, flags, HostInfo};
    let key = Auth::Key(Psk::from_bytes([0x5a; 32])).hello_keys().c2d;
    let h = Header {
        session: 7,
        seq: 42,
        send_ns: 123,
        echo_ns: 456,
    };
    let bodies = [
        Body::Hello {
            nonce: [9; 16],
            cookie: [0; 16],
        },
        Body::Challenge {
            client_nonce: [9; 16],
            cookie: [3; 16],
        },
        Body::Welcome {
            client_nonce: [9; 16],
            driver_nonce: [4; 16],
            period_ns: 1_000_000,
            watchdog_ns: 50_000_000,
            lease_ms: 2000,
            limits: Limits::default(),
            state: DriverState::Ready,
            fault: Fault::None,
            capabilities: capabilities::VIRTUAL_PUSH,
            max_delay: 10,
            host: HostInfo::default(),
        },
        Body::Arm {
            delay: 2,
            rtt_us: 1500,
        },
        Body::Disarm,
        Body::EStop,
        Body::Release,
        Body::Command {
            for_tick: 77,
            u: [0.5, -0.25],
            f_ext: [3.0, 0.0],
        },
        Body::Measurement(Measurement {
            tick: 5,
            theta: [0.1, 1.5],
            state: DriverState::Armed,
            flags: flags::HELD,
            ..Default::default()
        }),
        Body::StatusRequest,
        Body::Status(DriverStatus {
            state: DriverState::Faulted,
            fault: Fault::Deflection,
            estop: estop::OPERATOR,
            delay: 0,
            host: HostInfo::default(),
            counters: Default::default(),
        }),
        Body::Ping,
        Body::Pong,
        Body::Refused {
            request: Kind::Hello as u8,
            reason: Fault::Busy,
            nonce: [5; 16],
        },
        Body::Bye,
    ];
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/datagram");
    let bless = std::env::var_os("FLEXJOINT_BLESS").is_some();
    for body in bodies {
        for (tag, k) in [("hmac", &key), ("crc", &protocol::MacKey::Crc)] {
            let mut buf = [0u8; MAX_DATAGRAM];
            let n = protocol::encode(&h, &body, k, &mut buf);
            let path = dir.join(format!("{:?}-{tag}", body.kind()).to_lowercase());
            if bless {
                std::fs::create_dir_all(&dir).unwrap();
                std::fs::write(&path, &buf[..n]).unwrap();
            } else {
                let seed = std::fs::read(&path).unwrap_or_default();
                assert!(
                    seed == buf[..n],
                    "{} is not this protocol's datagram: FLEXJOINT_BLESS=1 cargo test --release \
                     --test hil datagram_fuzz_seeds, and commit it",
                    path.display()
                );
            }
        }
    }
}

/// The Quanser backend without the Quanser SDK (this machine, CI): the driver refuses to start
/// before it listens, says which library is missing and how to point at one, and exits non-zero.
/// The robot file is the shipped one, so that it is also checked to pass validation.
#[test]
fn the_quanser_backend_without_the_sdk_says_what_is_missing_and_exits_non_zero() {
    let dir = TempDir::new("quanser-no-sdk");
    let (key, _) = keygen(&dir);
    let missing = dir.0.join("no-sdk-here/libhil.so");
    let robot = concat!(env!("CARGO_MANIFEST_DIR"), "/robots/quanser-2dsfj.toml");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_flexjoint"))
        .args([
            "driver",
            "--robot",
            "quanser",
            "--robot-config",
            robot,
            "--key-file",
        ])
        .arg(&key)
        // The override names a library that is not there, whatever is installed here.
        .env("FLEXJOINT_HIL_LIBRARY", &missing)
        .stdin(std::process::Stdio::null())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{out:?}");
    assert!(
        out.stdout.is_empty(),
        "nothing started: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    for what in [
        "cannot load the Quanser HIL library",
        missing.to_str().unwrap(),
        "Is the Quanser HIL SDK installed",
        "FLEXJOINT_HIL_LIBRARY",
        "[card] library",
    ] {
        assert!(stderr.contains(what), "{what:?} in {stderr}");
    }
}

// ---------------------------------------------------------------------------------------------
// Chatter: the driver's last line of defence against a client whose loop is unstable.

#[test]
fn a_client_that_sends_bang_bang_torque_trips_the_chatter_fault() {
    let d = sim_driver(DriverConfig {
        watchdog: Duration::from_millis(500),
        ..quiet()
    });
    let mut a = adapter_of(&d, 500);
    a.arm(0.0).unwrap();
    // Joint 2 from one limit to the other every 4 periods (a 125 Hz square wave; the driver's
    // rate limit slews each reversal over about 4 ms), joint 1 quiet.
    let mut ended = None;
    for k in 0..1000 {
        let side = if (k / 4) % 2 == 0 { 1.0 } else { -1.0 };
        if let StepStatus::Error(msg) = a.do_step(k as f64 * H, H, [0.0, 0.82 * side]) {
            ended = Some((k, msg));
            break;
        }
    }
    let (k, msg) = ended.expect("the driver never stopped the chatter");
    assert!(msg.contains("chatter"), "{msg}");
    // The snapshot is published after the tick's measurement is sent: wait for it.
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.state == DriverState::Faulted
    });
    assert_eq!(
        (s.state, s.fault, s.torque),
        (DriverState::Faulted, Fault::Chatter, [0.0; 2])
    );
    // More than 10 counted reversals within 0.1 s at 250 a second: about 44 ms of driver time.
    assert!(k < 150, "stopped only after {k} steps");
    // Cleared by arming, as every fault.
    a.arm(0.0).expect("re-arm");
    // The snapshot is published once a tick: wait for the tick after the Arm.
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.state == DriverState::Armed
    });
    assert_eq!((s.state, s.fault), (DriverState::Armed, Fault::None));
}

#[test]
fn the_paper_experiment_never_trips_the_chatter_fault_and_an_unstable_loop_does() {
    use flexjoint::hil::driver::chatter::{ChatterDetector, ChatterLimits};
    let realistic = flexjoint::runner::scenario::Scenario::from_file(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios/realistic.toml"),
    )
    .unwrap();
    let paper = LoopConfig {
        push: Push::paper(),
        ..LoopConfig::default()
    };
    let with_sensors = LoopConfig {
        sensor: realistic.sensor,
        estimator: realistic.estimator,
        controller: realistic.controller.clone(),
        ..paper.clone()
    };
    // The paper's K_θ2 = 4.5 on estimated rates: its motor loop is unstable (radius 1.022).
    let mut unstable = with_sensors.clone();
    unstable.controller.gains.k_theta[1] = 4.5;
    let u_max = Limits::default().u_max;
    let trips = |cfg: &LoopConfig| {
        let mut det = ChatterDetector::new(ChatterLimits::default(), H).unwrap();
        closed_loop::run(cfg).unwrap().iter().find_map(|s| {
            // What the driver would apply: the command within its torque limits.
            let u = [0, 1].map(|i| s.applied[i].clamp(-u_max[i], u_max[i]));
            det.update(true, s.t, u, u_max).map(|j| (s.t, j))
        })
    };
    assert_eq!(trips(&paper), None, "the paper's experiment");
    assert_eq!(trips(&with_sensors), None, "the realistic scenario");
    let (t, joint) = trips(&unstable).expect("the unstable loop chatters");
    assert_eq!(joint, 1, "joint 2");
    assert!(t < 1.0, "tripped only at {t} s");
}

// ---------------------------------------------------------------------------------------------
// The latency budget (issue 29): the command delay agreed at arming, and pacing on the driver's
// ticks.

/// A relay between one client and the driver on loopback: every datagram delayed by `delay`
/// each way (order kept), and the first armed Measurement held back `hold` more. One thread a
/// direction, each waiting on its socket to the nanosecond.
struct Relay {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn start_relay(driver: SocketAddr, delay: Duration, hold: Duration) -> Relay {
    use flexjoint::hil::os::wait_readable;
    let front = Arc::new(UdpSocket::bind("127.0.0.1:0").unwrap());
    let back = Arc::new(UdpSocket::bind("127.0.0.1:0").unwrap());
    back.connect(driver).unwrap();
    front.set_nonblocking(true).unwrap();
    back.set_nonblocking(true).unwrap();
    let addr = front.local_addr().unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    let client: Arc<Mutex<Option<SocketAddr>>> = Arc::new(Mutex::new(None));
    let mut threads = Vec::new();
    for to_driver in [true, false] {
        let (front, back, stop, client) =
            (front.clone(), back.clone(), stop.clone(), client.clone());
        threads.push(std::thread::spawn(move || {
            // The relay is part of the link it models: real-time priority keeps its delays.
            try_realtime(45);
            let src = if to_driver { &front } else { &back };
            let mut queue: std::collections::VecDeque<(u64, Vec<u8>)> = Default::default();
            let mut held_first = false;
            let mut buf = [0u8; 512];
            while !stop.load(Ordering::Relaxed) {
                let now = protocol::monotonic_ns();
                while queue.front().is_some_and(|(due, _)| *due <= now) {
                    let (_, b) = queue.pop_front().unwrap();
                    if to_driver {
                        let _ = back.send(&b);
                    } else if let Some(c) = *client.lock().unwrap() {
                        let _ = front.send_to(&b, c);
                    }
                }
                let wake = queue.front().map_or(now + 10_000_000, |(due, _)| *due);
                if !wait_readable(src.as_raw_fd(), wake).unwrap_or(false) {
                    continue;
                }
                while let Ok((n, from)) = src.recv_from(&mut buf) {
                    if to_driver {
                        *client.lock().unwrap() = Some(from);
                    }
                    let now = protocol::monotonic_ns();
                    let mut due = now + delay.as_nanos() as u64;
                    let armed = matches!(
                        protocol::decode(&buf[..n]).map(|d| d.body),
                        Ok(Body::Measurement(Measurement {
                            state: DriverState::Armed,
                            ..
                        }))
                    );
                    if armed && !held_first && !to_driver {
                        held_first = true;
                        due += hold.as_nanos() as u64;
                    }
                    let due = due.max(queue.back().map_or(0, |(d, _)| *d));
                    queue.push_back((due, buf[..n].to_vec()));
                }
            }
        }));
    }
    Relay {
        addr,
        stop,
        threads,
    }
}

/// The first armed measurement held back 0.1 to 0.9 ms on its way to a realtime FMU client: that
/// step alone may lose its command; every later command is applied, because the client's pace
/// is the driver's ticks, not a wall clock anchored at the late measurement (which locked the
/// whole session behind the driver: 73 to 87 % of the commands late at 0.6 ms).
#[test]
fn a_late_first_measurement_costs_its_own_step_at_most() {
    let _paced = paced();
    let realtime = try_realtime(40);
    let mut report = Vec::new();
    for hold_us in (100..=900).step_by(100) {
        let d = reference_driver(paced_driver());
        let relay = start_relay(d.addr(), Duration::ZERO, Duration::from_micros(hold_us));
        let mut a = HilAdapter::connect(AdapterConfig {
            realtime: true,
            ..adapter_config(relay.addr, d.auth(), 500)
        })
        .unwrap();
        a.arm(0.0).unwrap();
        let k0 = a.last_measurement().unwrap().tick;
        let (_, stats) = run_through_link(&mut a, &Push::none(), 500, |_| {});
        let l = a.link_stats();
        a.close().unwrap();
        let s = d.snapshot();
        let dropped = l.late_commands + l.lost_commands + l.rejected_commands;
        report.push(format!(
            "{hold_us} µs: d {}, {}/{} applied, {} late, {} lost, {} held, {} overruns",
            l.command_delay,
            l.commands_applied,
            l.commands_sent,
            l.late_commands,
            l.lost_commands,
            l.held_periods,
            l.overruns
        ));
        assert_eq!(stats.errors + stats.discards, 0, "{hold_us} µs");
        assert_eq!(l.command_delay, 0, "a loopback link agrees on no delay");
        // At most the first command is missing from the driver's log: every later step's was
        // applied, at its own tick.
        // At most the first command is dropped, and one for each step on which the client
        // itself fell behind the robot (an overrun: the machine kept it from running, as the
        // tests running beside this one on 2 cores do) or the driver overslept a deadline, and
        // NOISE more (a client thread descheduled for most of a period without falling behind).
        // The lock behind the driver dropped most commands after a first measurement held 0.6 to
        // 0.9 ms (73 to 87 % of them).
        const NOISE: u64 = 2;
        let excused = l.overruns + u64::from(l.missed_deadlines);
        let offsets: Vec<u64> = s.applied.iter().map(|x| x.for_tick - k0).collect();
        let gaps: Vec<(u64, u64)> = offsets
            .windows(2)
            .filter(|w| w[1] > w[0] + 1)
            .map(|w| (w[0], w[1]))
            .collect();
        assert!(
            dropped <= 1 + excused + NOISE,
            "held back {hold_us} µs: {dropped} commands dropped with {} overruns and {} missed \
             deadlines (SCHED_FIFO {realtime}): {l:?}; the first applied answers k0 + {:?}, gaps \
             {gaps:?}",
            l.overruns,
            l.missed_deadlines,
            offsets.first()
        );
        let later: Vec<&driver::Applied> = s.applied.iter().filter(|x| x.for_tick > k0).collect();
        assert!(later.iter().all(|x| x.tick == x.for_tick));
        // And the client is not behind: its commands come a round trip and a step after their
        // tick, not the hold later (a client locked behind the late measurement sends each one
        // that much late, which only starts to lose commands once the hold nears a period).
        let mut after: Vec<u64> = later.iter().map(|x| x.after_tick_ns).collect();
        after.sort_unstable();
        let median_us = after.get(after.len() / 2).copied().unwrap_or(0) / 1000;
        report.push(format!("median {median_us} µs after the tick"));
        if hold_us >= 400 {
            assert!(
                median_us < hold_us / 2,
                "held back {hold_us} µs: the commands come {median_us} µs after their tick \
                 (median): the client is behind the driver"
            );
        }
        drop(relay);
    }
    eprintln!("late first measurement: {}", report.join("; "));
}

/// A link whose round trip needs more command delay than the driver's budget is refused at
/// arming, with its measured round trip in the message, and nothing is armed (no watchdog to
/// trip later); the driver refuses an Arm that asks for more than its budget by itself too.
#[test]
fn a_round_trip_beyond_the_budget_is_refused_at_arming_with_its_measure() {
    let d = reference_driver(DriverConfig {
        max_delay: 1,
        ..quiet()
    });
    // 1.5 ms each way: a 3 ms round trip needs 3 periods of delay.
    let relay = start_relay(d.addr(), Duration::from_micros(1500), Duration::ZERO);
    let mut a = HilAdapter::connect(adapter_config(relay.addr, d.auth(), 500)).unwrap();
    let e = a.arm(0.0).unwrap_err();
    let HilError::Latency {
        rtt_ms, need, max, ..
    } = e
    else {
        panic!("{e}")
    };
    assert!(rtt_ms >= 3.0 && need >= 3 && max == 1, "{e}");
    let msg = e.to_string();
    assert!(
        msg.contains("round trip is") && msg.contains("budget of 1"),
        "{msg}"
    );
    assert!(!a.is_armed());
    // Nothing armed, nothing tripped (the session is Ready, or closed by its lease on a machine
    // that kept this test from running for as long).
    let s = d.snapshot();
    assert!(
        s.state != DriverState::Armed && s.counters.faults == 0,
        "{s:?}"
    );
    let _ = a.close();
    drop(relay);

    // A client that asks the driver itself for more.
    let mut c = RawClient::connect(d.addr(), d.auth());
    let answer = c.request(Body::Arm {
        delay: 2,
        rtt_us: 1800,
    });
    assert!(
        matches!(
            answer,
            Some(Body::Refused {
                request,
                reason: Fault::Latency,
                ..
            }) if request == Kind::Arm as u8
        ),
        "{answer:?}"
    );
    // The driver publishes its snapshot once a tick: the handshake and the refusal may both
    // have come within one.
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.state == DriverState::Ready
    });
    assert_eq!((s.state, s.counters.faults), (DriverState::Ready, 0));
    // Within the budget it arms, and says which delay it agreed to.
    match c.request(Body::Arm {
        delay: 1,
        rtt_us: 900,
    }) {
        Some(Body::Status(DriverStatus {
            state: DriverState::Armed,
            delay: 1,
            ..
        })) => {}
        other => panic!("{other:?}"),
    }
    assert_eq!(c.next_measurement().delay, 1);
}

/// With a command delay d, a command answering tick k is applied at tick k + d exactly: not when
/// it arrives, and not later; the measurements of the ticks in between still show the torque
/// before it. A command whose tick k + d has passed is late; the queue's commands are rejected
/// when the robot is disarmed before their tick. Every command is counted once.
#[test]
fn a_delayed_command_is_applied_at_its_tick_plus_the_delay_never_earlier_or_later() {
    let _paced = paced();
    let d = reference_driver(DriverConfig {
        record_applied: 1000,
        watchdog: Duration::from_millis(500),
        ..quiet()
    });
    let mut c = RawClient::connect(d.addr(), d.auth());
    let delay = 5;
    match c.request(Body::Arm { delay, rtt_us: 0 }) {
        Some(Body::Status(DriverStatus {
            state: DriverState::Armed,
            ..
        })) => {}
        other => panic!("{other:?}"),
    }
    let delay = u64::from(delay);
    // A command for the newest tick, until one reaches the driver within that tick + d.
    let mut applied = None;
    for _ in 0..20 {
        let m = c.measurement();
        let seq = c.send(Body::Command {
            for_tick: m.tick,
            u: [0.3, 0.05],
            f_ext: [0.0; 2],
        });
        // Until its tick comes, every measurement shows the torque before it.
        loop {
            let n = c.next_measurement();
            if n.tick <= m.tick + delay {
                assert_ne!(n.applied_seq, seq, "applied before its tick: {n:?}");
                assert_eq!(n.u_applied, [0.0; 2]);
                continue;
            }
            if n.applied_seq == seq {
                applied = Some((m.tick, seq));
            }
            break;
        }
        if applied.is_some() {
            break;
        }
    }
    let (k, seq) = applied.expect("a delayed command applied");
    let s = d.snapshot();
    let a = s.applied.iter().find(|a| a.seq == seq).unwrap();
    assert_eq!((a.for_tick, a.tick), (k, k + delay));

    // Late: its tick plus the delay has passed when it comes.
    let before = d.snapshot().commands;
    let m = c.measurement();
    c.send(Body::Command {
        for_tick: m.tick.saturating_sub(delay + 3),
        u: [0.1, 0.0],
        f_ext: [0.0; 2],
    });
    let s = wait_for(&d, Duration::from_secs(2), |s| {
        s.commands.late > before.late
    });
    assert_eq!(s.commands.late, before.late + 1);
    // Queued, then disarmed before their tick: rejected, never applied.
    let m = c.measurement();
    let mut queued = Vec::new();
    for _ in 0..3 {
        queued.push(c.send(Body::Command {
            for_tick: m.tick,
            u: [0.2, 0.0],
            f_ext: [0.0; 2],
        }));
    }
    let _ = c.request(Body::Disarm);
    std::thread::sleep(Duration::from_millis(20));
    let s = d.snapshot();
    let t = s.commands;
    // Each was applied at its tick (if the disarm came after it, on a slow machine) or
    // rejected with the disarm.
    let applied_now = s.applied.iter().filter(|a| queued.contains(&a.seq));
    assert!(applied_now.clone().all(|a| a.tick == m.tick + delay));
    assert_eq!(t.rejected as usize + applied_now.count(), 3, "{t:?}");
    assert_eq!(s.counters.queued, 0);
    assert_eq!(t.received, t.applied + t.late + t.rejected, "{t:?}");
    assert_eq!(
        s.counters.commands,
        s.counters.applied + s.counters.commands_late + s.counters.commands_rejected
    );
}
