//! The HIL link and the driver's timing on loopback, measured against the machine itself.
//!
//! In one run, idle and then with two busy CPU loops (two threads spinning at normal priority):
//!
//! - the floor: a bare loop with the driver's own wait (the hybrid wait: asleep to the deadline
//!   minus the spin margin, spinning the rest), set up as the driver sets itself up (SCHED_FIFO,
//!   memory locked), and its wake-up lateness after each absolute deadline and missed deadlines;
//! - the same bare loop with a peer sending it a datagram 50 µs after each deadline: what the
//!   link's mid-period wake-ups cost, without any of the driver's work;
//! - the driver with the MAC (HMAC-SHA-256, the default) and without it (`--insecure`): the
//!   round trip of a Ping through its loop (in blocks alternating between the two drivers), then
//!   the paper's experiment through the link in a closed loop (the simulated Rapier robot at
//!   1 kHz), with the driver's lateness, missed deadlines, what it did about them (held periods,
//!   late commands, watchdog trips) and how long its ticks took;
//! - for every loop, where its missed deadlines fell, from its own clock readings
//!   ([`MissTrace`]): after a tick that ran past the deadline, asleep past it (after a datagram
//!   had woken it earlier in the wait, or not), or awake and spinning;
//! - the loops take turns in stretches of about a second, the bare loop for half a stretch
//!   before and half after the two drivers in each, so that all see the same machine (its stalls
//!   come and go over a run) and the floor brackets the drivers; the missed deadlines are
//!   compared per 10,000 periods, and the bare loop's two halves are given apart, as the spread
//!   the machine alone shows;
//! - the cost of the MAC itself per datagram (tag and verify).
//!
//! Short by default so that CI stays cheap: `HIL_BENCH_SECS=10 cargo bench --bench hil_latency`
//! runs 10 s per measurement (about 85 s in all). `HIL_BENCH_SPIN_US` sets the spin margin
//! (default the driver's), `HIL_BENCH_CPU` pins the driver and the bare loop to a CPU,
//! `HIL_BENCH_CLIENT_CPU` the client (and the bare loop's peer), and `HIL_BENCH_SWEEP=1` first
//! runs the bare loop at several margins (how the default was chosen).

use flexjoint::control::{Controller, ControllerParams};
use flexjoint::hil::auth::Auth;
use flexjoint::hil::driver::{self, BareLoop, DriverConfig, MissPhase, MissTrace, DEFAULT_SPIN_US};
use flexjoint::hil::os::try_realtime;
use flexjoint::hil::protocol::{self, Body, Header, Measurement, MAX_DATAGRAM};
use flexjoint::hil::sim::SimRobot;
use flexjoint::hil::{AdapterConfig, HilAdapter, StepStatus};
use flexjoint::plant::{PlantParams, RapierPlant};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::Duration;

/// p-th percentile of sorted nanoseconds, in µs.
fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)] as f64 * 1e-3
}

#[derive(Default, Clone, Copy)]
struct Pcts {
    p50: f64,
    p99: f64,
    p999: f64,
    max: f64,
}

fn pcts(mut v: Vec<u64>) -> Pcts {
    v.sort_unstable();
    Pcts {
        p50: percentile(&v, 50.0),
        p99: percentile(&v, 99.0),
        p999: percentile(&v, 99.9),
        max: v.last().copied().unwrap_or(0) as f64 * 1e-3,
    }
}

impl Row {
    /// Missed deadlines per 10,000 periods, so that loops of slightly different lengths compare
    /// (the bare loop counts its wake-ups, a driver its closed-loop steps). A missed deadline
    /// has no wake-up of its own, so the periods are the wake-ups and the missed ones together.
    fn missed_rate(&self) -> f64 {
        1e4 * self.missed as f64 / self.exposure().max(1) as f64
    }

    fn exposure(&self) -> u64 {
        self.periods as u64 + self.missed
    }

    /// How likely this row would miss at least as many deadlines as it did against `floor`'s
    /// count if both missed at the same rate: given the two counts' sum n, this row's count is
    /// then binomial over n with its share of the periods. Misses come a few in 10,000 periods,
    /// so "more than the floor" by one or two is what equal rates give half of the time.
    fn chance_of_as_many(&self, floor: &Row) -> f64 {
        let (a, n) = (self.missed, self.missed + floor.missed);
        let share = self.exposure() as f64 / (self.exposure() + floor.exposure()) as f64;
        // P(X ≥ a) for X ~ Binomial(n, share), summed in logs: n reaches the hundreds on a
        // busy host.
        let ln_choose =
            |n: u64, k: u64| -> f64 { (1..=k).map(|i| ((n - k + i) as f64 / i as f64).ln()).sum() };
        (a..=n)
            .map(|k| {
                let ln =
                    ln_choose(n, k) + k as f64 * share.ln() + (n - k) as f64 * (1.0 - share).ln();
                ln.exp()
            })
            .sum::<f64>()
            .min(1.0)
    }
}

/// One row of the table.
struct Row {
    load: &'static str,
    what: String,
    lateness: Pcts,
    periods: usize,
    missed: u64,
    /// Where the missed deadlines fell ([`account`]).
    account: String,
    rtt: Option<Pcts>,
    closed_loop: String,
}

/// Where a loop's missed deadlines fell in their periods, from its own clock readings: the
/// tick before ran past the deadline; the loop slept past it (its timer's wake-up, due the spin
/// margin before the deadline, came a period late, or the woken thread was not run), after a
/// datagram had or had not woken it earlier in the same wait; or it was awake and spinning
/// before the deadline and then not run for a period.
fn account(misses: &[MissTrace]) -> String {
    let (mut tick, mut asleep, mut woken, mut spinning) = (0, 0, 0, 0);
    for m in misses {
        match m.phase() {
            MissPhase::Tick => tick += 1,
            MissPhase::Asleep { woken_before } => {
                asleep += 1;
                woken += usize::from(woken_before);
            }
            MissPhase::Spinning => spinning += 1,
        }
    }
    let late = |f: fn(&MissTrace) -> i64| {
        let mut v: Vec<i64> = misses.iter().map(f).collect();
        v.sort_unstable();
        v.get(v.len() / 2)
            .map_or("–".into(), |x| format!("{:.0}", *x as f64 / 1e3))
    };
    format!(
        "{} traced: {tick} after a tick that ran past the deadline, {asleep} asleep past it \
         ({woken} of them after a datagram had woken the loop before it), {spinning} while \
         spinning; median µs from the deadline: wait began {}, sleep last ended {}, woke {}",
        misses.len(),
        late(|m| m.wait_from),
        late(|m| m.last_sleep_end),
        late(|m| m.woke),
    )
}

/// Two threads that spin while switched on, at normal priority: made before the bench asks
/// for SCHED_FIFO, which threads would otherwise inherit.
struct BusyLoops {
    on: Vec<mpsc::Sender<bool>>,
    spinning: Arc<AtomicBool>,
}

impl BusyLoops {
    fn new(n: usize) -> BusyLoops {
        let spinning = Arc::new(AtomicBool::new(false));
        let on = (0..n)
            .map(|_| {
                let (tx, rx) = mpsc::channel::<bool>();
                let spinning = spinning.clone();
                std::thread::spawn(move || {
                    while let Ok(true) = rx.recv() {
                        let mut x = 0u64;
                        while spinning.load(Ordering::Relaxed) {
                            x = x.wrapping_mul(6364136223846793005).wrapping_add(1);
                            std::hint::black_box(x);
                        }
                    }
                });
                tx
            })
            .collect();
        BusyLoops { on, spinning }
    }
    fn set(&self, on: bool) {
        self.spinning.store(on, Ordering::Relaxed);
        if on {
            for tx in &self.on {
                let _ = tx.send(true);
            }
        }
    }
}

/// The cost of the MAC per datagram: tagging a Measurement (the longest datagram at 1 kHz) and
/// verifying a Command, each timed alone; p50 and p99 in µs.
fn mac_cost(n: usize) -> [(f64, f64); 2] {
    let auth = Auth::generate().unwrap();
    let keys = auth.session_keys(&[1; 16], &[2; 16], 7);
    let h = Header {
        session: 7,
        seq: 1,
        send_ns: 1,
        echo_ns: 1,
    };
    let mut buf = [0u8; MAX_DATAGRAM];
    let cmd = Body::Command {
        for_tick: 5,
        u: [0.1, 0.2],
        f_ext: [0.0; 2],
    };
    let len = protocol::encode(&h, &cmd, &keys.c2d, &mut buf);
    let command = buf[..len].to_vec();
    let m = Body::Measurement(Measurement::default());
    let (mut tag, mut verify) = (Vec::with_capacity(n), Vec::with_capacity(n));
    for _ in 0..n {
        let t0 = protocol::monotonic_ns();
        let len = protocol::encode(&h, &m, &keys.d2c, &mut buf);
        let t1 = protocol::monotonic_ns();
        std::hint::black_box(len);
        let ok = protocol::verify(&command, &keys.c2d);
        let t2 = protocol::monotonic_ns();
        assert!(std::hint::black_box(ok));
        tag.push(t1 - t0);
        verify.push(t2 - t1);
    }
    // The same with the insecure link's CRC, to subtract what encoding costs anyway.
    let mut crc = Vec::with_capacity(n);
    for _ in 0..n {
        let t0 = protocol::monotonic_ns();
        let len = protocol::encode(&h, &m, &protocol::MacKey::Crc, &mut buf);
        crc.push(protocol::monotonic_ns() - t0);
        std::hint::black_box(len);
    }
    let (t, v, c) = (pcts(tag), pcts(verify), pcts(crc));
    println!(
        "hil_latency: MAC cost per datagram ({n} of each): encode+tag of a Measurement p50 {:.2} µs, p99 {:.2} µs (encode+CRC p50 {:.2}, p99 {:.2}); verify of a Command p50 {:.2} µs, p99 {:.2} µs",
        t.p50, t.p99, c.p50, c.p99, v.p50, v.p99
    );
    [(t.p50, t.p99), (v.p50, v.p99)]
}

#[derive(Clone, Copy)]
struct Setup {
    secs: f64,
    pings: usize,
    spin: Duration,
    cpu: Option<usize>,
}

/// What one stretch of a loop measured; the stretches of a row add up.
#[derive(Default)]
struct Part {
    lateness: Vec<u64>,
    /// How long each tick took (the driver's own work).
    tick: Vec<u64>,
    missed: u64,
    /// Where each missed deadline's time went.
    misses: Vec<MissTrace>,
    /// Of those, the ones in the first [`EARLY_STEPS`] steps after the driver started.
    missed_early: u64,
    applied: u64,
    late: u64,
    held: u64,
    faults: u64,
    steps: usize,
    noted: usize,
    failed: usize,
    realtime: bool,
    locked: bool,
}

impl Part {
    fn add(&mut self, o: Part) {
        self.lateness.extend(o.lateness);
        self.tick.extend(o.tick);
        self.missed += o.missed;
        self.misses.extend(o.misses);
        self.missed_early += o.missed_early;
        self.applied += o.applied;
        self.late += o.late;
        self.held += o.held;
        self.faults += o.faults;
        self.steps += o.steps;
        self.noted += o.noted;
        self.failed += o.failed;
        self.realtime = o.realtime;
        self.locked = o.locked;
    }
}

/// How long after each deadline the bare loop's peer sends, with traffic: about when the
/// client's command reaches the driver in the closed loop (the measurement's round trip).
const TRAFFIC_AFTER: Duration = Duration::from_micros(50);

fn bare(s: &Setup, secs: f64, traffic: bool) -> Part {
    let r = driver::bare_loop(&BareLoop {
        period: Duration::from_millis(1),
        spin: s.spin,
        periods: (secs * 1000.0) as usize,
        realtime: true,
        cpu: s.cpu,
        lock_memory: true,
        traffic: traffic.then_some(TRAFFIC_AFTER),
    })
    .expect("bare loop");
    Part {
        lateness: r.lateness_ns,
        missed: r.missed,
        misses: r.misses,
        realtime: r.host.realtime,
        locked: r.host.memory_locked,
        ..Part::default()
    }
}

fn bare_row(load: &'static str, p: Part, traffic: bool) -> Row {
    Row {
        load,
        what: format!(
            "bare loop{} (SCHED_FIFO {}, memory {})",
            if traffic { ", a datagram a period" } else { "" },
            if p.realtime { "granted" } else { "refused" },
            if p.locked { "locked" } else { "not locked" }
        ),
        periods: p.lateness.len(),
        lateness: pcts(p.lateness),
        missed: p.missed,
        account: account(&p.misses),
        rtt: None,
        closed_loop: String::new(),
    }
}

/// A driver of the bench (the simulated Rapier robot) and a client connected to it.
fn start_driver(auth: &Auth, s: &Setup) -> (driver::DriverHandle, HilAdapter) {
    let cfg = DriverConfig {
        watchdog: Duration::from_millis(200),
        auth: auth.clone(),
        spin: s.spin,
        cpu: s.cpu,
        ..DriverConfig::default()
    };
    let robot = SimRobot::new(RapierPlant::new(PlantParams::default()).unwrap());
    let drv = driver::spawn(cfg, robot).expect("driver");
    let adapter = HilAdapter::connect(AdapterConfig {
        port: drv.addr().port(),
        timeout: Duration::from_millis(500),
        realtime: false,
        ..AdapterConfig::new(auth.clone())
    })
    .expect("handshake");
    (drv, adapter)
}

/// Round trips of Pings through the driver with the MAC and the one without, in alternating
/// blocks (one driver running at a time, so that neither disturbs the other), so that both see
/// the same machine.
fn alternating_pings(s: &Setup, key: &Auth) -> [Vec<u64>; 2] {
    const BLOCKS: usize = 10;
    let mut out = [Vec::with_capacity(s.pings), Vec::with_capacity(s.pings)];
    for _ in 0..BLOCKS {
        for (i, auth) in [key, &Auth::Insecure].into_iter().enumerate() {
            let (drv, mut a) = start_driver(auth, s);
            for _ in 0..s.pings / BLOCKS {
                if let Ok(d) = a.ping() {
                    out[i].push(d.as_nanos() as u64);
                }
            }
            let _ = a.close();
            drop(drv);
        }
    }
    out
}

/// The steps after a driver's start whose missed deadlines are also counted apart: a start-up
/// that disturbed the loop would show there.
const EARLY_STEPS: usize = 100;

/// The paper's experiment through the link for `secs`, from its start, with the driver's
/// lateness captured.
fn through_driver(auth: &Auth, s: &Setup, secs: f64) -> Part {
    let (drv, mut adapter) = start_driver(auth, s);
    let controller = Controller::new(ControllerParams::default()).unwrap();
    let h = 1e-3;
    let before = drv.snapshot().counters;
    drv.clear_logs();
    drv.capture_lateness(true);
    let steps = (secs / h).round() as usize;
    let mut t = 0.0;
    let (mut noted, mut failed) = (0usize, 0usize);
    let mut missed_early = None;
    adapter.arm(0.0).expect("arm");
    for k in 0..steps {
        if k == EARLY_STEPS {
            missed_early = Some(drv.snapshot().counters.missed_deadlines - before.missed_deadlines);
        }
        // The 5 s experiment repeats; re-arming restarts its time base.
        if k > 0 && k % 5000 == 0 {
            adapter.disarm();
            adapter.arm(0.0).expect("re-arm");
            t = 0.0;
        }
        let x = adapter.outputs().signals;
        let u = controller.evaluate(t, &x).map(|o| o.u).unwrap_or([0.0; 2]);
        match adapter.do_step(t, h, u) {
            StepStatus::Ok => {}
            StepStatus::Noted(_) => noted += 1,
            StepStatus::Discard(_) | StepStatus::Error(_) => {
                failed += 1;
                if adapter.arm(t).is_err() {
                    break;
                }
            }
        }
        t += h;
    }
    drv.capture_lateness(false);
    let snap = drv.snapshot();
    let c = snap.counters;
    let _ = adapter.close();
    drop(drv);
    Part {
        lateness: snap.lateness_ns,
        tick: snap.tick_ns,
        missed: c.missed_deadlines - before.missed_deadlines,
        misses: snap.misses,
        missed_early: missed_early.unwrap_or(c.missed_deadlines - before.missed_deadlines),
        applied: c.applied - before.applied,
        late: c.late - before.late,
        held: c.held - before.held,
        faults: c.faults - before.faults,
        steps,
        noted,
        failed,
        realtime: snap.host.realtime,
        locked: snap.host.memory_locked,
    }
}

fn driver_row(load: &'static str, secure: bool, p: Part, rtt: Vec<u64>, pings: usize) -> Row {
    let tick = pcts(p.tick);
    let closed_loop = format!(
        "{} steps: {} commands applied, {} late, {} periods held ({} of them overslept: \
         the {} missed deadlines, each held and counted; {} of them in the first {EARLY_STEPS} \
         steps after a start), {} watchdog trips; {} steps noted \
         (fmi2OK with a logHil line), {} failed; a tick took p50 {:.1} µs, p99 {:.1} µs, \
         p99.9 {:.1} µs, max {:.0} µs (the simulated robot's physics included)",
        p.steps,
        p.applied,
        p.late,
        p.held,
        p.missed,
        p.missed,
        p.missed_early,
        p.faults,
        p.noted,
        p.failed,
        tick.p50,
        tick.p99,
        tick.p999,
        tick.max
    );
    Row {
        load,
        what: format!(
            "driver, {} ({} of {pings} pings)",
            if secure { "MAC" } else { "no MAC" },
            rtt.len()
        ),
        periods: p.lateness.len(),
        lateness: pcts(p.lateness),
        missed: p.missed,
        account: account(&p.misses),
        rtt: Some(pcts(rtt)),
        closed_loop,
    }
}

fn machine() -> String {
    let cpuinfo = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let model = cpuinfo
        .lines()
        .find(|l| l.starts_with("model name"))
        .and_then(|l| l.split(':').nth(1))
        .unwrap_or("?")
        .trim()
        .to_owned();
    let vm = cpuinfo.contains(" hypervisor");
    let version = std::fs::read_to_string("/proc/version").unwrap_or_default();
    let release = version.split_whitespace().nth(2).unwrap_or("?").to_owned();
    let preempt = ["PREEMPT_RT", "PREEMPT_DYNAMIC", "PREEMPT"]
        .into_iter()
        .find(|p| version.contains(p))
        .unwrap_or("no preemption flag");
    format!(
        "{model}, {} CPUs, {}Linux {release} {preempt}",
        flexjoint::hil::os::online_cpus(),
        if vm { "virtual machine, " } else { "" }
    )
}

fn main() {
    let secs: f64 = std::env::var("HIL_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let spin_us: u64 = std::env::var("HIL_BENCH_SPIN_US")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(DEFAULT_SPIN_US);
    let cpu: Option<usize> = std::env::var("HIL_BENCH_CPU")
        .ok()
        .and_then(|s| s.parse().ok());
    // The client (this thread, and the bare loop's peer, which it spawns) on a CPU of its own
    // choosing: beside the driver, or away from it.
    let client_cpu: Option<usize> = std::env::var("HIL_BENCH_CLIENT_CPU")
        .ok()
        .and_then(|s| s.parse().ok());
    let setup = Setup {
        secs,
        pings: if secs >= 10.0 { 10_000 } else { 3_000 },
        spin: Duration::from_micros(spin_us),
        cpu,
    };
    // Before any thread asks for SCHED_FIFO, so that these keep normal priority.
    let busy = BusyLoops::new(2);
    // The client thread asks for SCHED_FIFO too, as an HIL master on a real-time host would.
    let client_rt = try_realtime(40);
    let client_pinned = client_cpu.filter(|&c| flexjoint::hil::os::pin_to_cpu(c).is_ok());
    println!(
        "hil_latency: {}; spin margin {spin_us} µs, CPU {}, client CPU {}, client SCHED_FIFO {}, {secs} s per measurement",
        machine(),
        cpu.map_or("not pinned".into(), |c| c.to_string()),
        client_pinned.map_or("not pinned".into(), |c| c.to_string()),
        if client_rt { "granted" } else { "refused" },
    );
    mac_cost(100_000);
    if std::env::var("HIL_BENCH_SWEEP").is_ok_and(|v| v == "1") {
        for load in ["idle", "two busy loops"] {
            busy.set(load != "idle");
            std::thread::sleep(Duration::from_millis(200));
            for margin in [0, 50, 100, 150, 250, 400] {
                let r = bare_row(
                    load,
                    bare(
                        &Setup {
                            spin: Duration::from_micros(margin),
                            ..setup
                        },
                        setup.secs,
                        false,
                    ),
                    false,
                );
                println!(
                    "hil_latency: margin sweep, {load}, bare loop spinning the last {margin:3} µs: lateness p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.0} µs, missed {} of {}",
                    r.lateness.p50, r.lateness.p99, r.lateness.p999, r.lateness.max, r.missed, r.periods
                );
            }
            busy.set(false);
        }
    }

    // The bare loop and the two drivers take turns in stretches of about a second, so that all
    // three see the same machine: its stalls come in bursts of seconds. The bare loop runs before
    // and after the drivers in each stretch, so that the floor brackets them; its two halves
    // apart show how much the machine alone varies between neighbouring seconds.
    let stretches = (setup.secs.round() as usize).max(5);
    let stretch = setup.secs / stretches as f64;
    let mut rows = Vec::new();
    let mut halves = Vec::new();
    for (load, on) in [("idle", false), ("two busy loops", true)] {
        busy.set(on);
        // Let the scheduler settle with the load.
        std::thread::sleep(Duration::from_millis(200));
        let key = Auth::generate().unwrap();
        let [rtt_mac, rtt_plain] = alternating_pings(&setup, &key);
        let (mut b, mut m, mut p) = (Part::default(), Part::default(), Part::default());
        let mut t = Part::default();
        let (mut before, mut after) = (0u64, 0u64);
        for i in 0..stretches {
            let first = bare(&setup, stretch / 2.0, false);
            before += first.missed;
            b.add(first);
            // The two drivers swap places from one stretch to the next, so that neither is
            // always the one that follows the bare loop.
            if i % 2 == 0 {
                m.add(through_driver(&key, &setup, stretch));
                p.add(through_driver(&Auth::Insecure, &setup, stretch));
            } else {
                p.add(through_driver(&Auth::Insecure, &setup, stretch));
                m.add(through_driver(&key, &setup, stretch));
            }
            t.add(bare(&setup, stretch, true));
            let second = bare(&setup, stretch / 2.0, false);
            after += second.missed;
            b.add(second);
        }
        halves.push((load, stretches, before, after));
        rows.push(bare_row(load, b, false));
        rows.push(driver_row(load, true, m, rtt_mac, setup.pings));
        rows.push(driver_row(load, false, p, rtt_plain, setup.pings));
        rows.push(bare_row(load, t, true));
        busy.set(false);
    }

    println!("hil_latency: period lateness after each deadline (µs) and round trip of a Ping through the driver's loop (µs):");
    println!("| load | loop | periods | lateness p50 | p99 | p99.9 | max | missed deadlines | per 10,000 periods | RTT p50 | p99 | p99.9 |");
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for r in &rows {
        let l = r.lateness;
        let rtt = r.rtt.map_or("– | – | –".to_owned(), |t| {
            format!("{:.1} | {:.1} | {:.1}", t.p50, t.p99, t.p999)
        });
        println!(
            "| {} | {} | {} | {:.1} | {:.1} | {:.1} | {:.0} | {} | {:.1} | {rtt} |",
            r.load,
            r.what,
            r.periods,
            l.p50,
            l.p99,
            l.p999,
            l.max,
            r.missed,
            r.missed_rate()
        );
    }
    for (load, stretches, before, after) in &halves {
        println!(
            "hil_latency: {load}, the bare loop alone, before and after the drivers in each of the {stretches} stretches: {before} and {after} missed deadlines (the machine's own spread)"
        );
    }
    for r in &rows {
        println!(
            "hil_latency: missed deadlines, {}, {}: {}",
            r.load, r.what, r.account
        );
    }
    for r in &rows {
        if !r.closed_loop.is_empty() {
            println!(
                "hil_latency: closed loop, {}, {}: {}",
                r.load, r.what, r.closed_loop
            );
        }
    }
    for chunk in rows.chunks(4) {
        let (b, mac, plain, traffic) = (&chunk[0], &chunk[1], &chunk[2], &chunk[3]);
        let within = |d: f64, f: f64| d <= (1.2 * f).max(f + 5.0);
        for r in [mac, plain] {
            println!(
                "hil_latency: {}, {} against the bare loop: lateness p50 {:.1} vs {:.1} µs ({}), p99 {:.1} vs {:.1} µs ({}); missed deadlines per 10,000 periods {:.1} vs {:.1} ({}; at equal rates as many or more with probability {:.2})",
                b.load,
                r.what,
                r.lateness.p50,
                b.lateness.p50,
                if within(r.lateness.p50, b.lateness.p50) { "within 1.2× or 5 µs" } else { "BEYOND 1.2× and 5 µs" },
                r.lateness.p99,
                b.lateness.p99,
                if within(r.lateness.p99, b.lateness.p99) { "within 1.2× or 5 µs" } else { "BEYOND 1.2× and 5 µs" },
                r.missed_rate(),
                b.missed_rate(),
                if r.missed_rate() <= b.missed_rate() { "no more" } else { "MORE" },
                r.chance_of_as_many(b),
            );
        }
        println!(
            "hil_latency: {}, missed deadlines per 10,000 periods: bare loop {:.1}, with a datagram a period {:.1}, driver with the MAC {:.1}, without {:.1} (what the link's mid-period wake-ups cost, apart from the driver's work)",
            b.load,
            b.missed_rate(),
            traffic.missed_rate(),
            mac.missed_rate(),
            plain.missed_rate()
        );
        if let (Some(m), Some(p)) = (mac.rtt, plain.rtt) {
            println!(
                "hil_latency: {}: the MAC adds {:+.1} µs to the round trip at p50, {:+.1} µs at p99, {:+.1} µs at p99.9 (pings in alternating blocks; two tags and two verifications per round trip)",
                b.load,
                m.p50 - p.p50,
                m.p99 - p.p99,
                m.p999 - p.p999
            );
        }
    }
}
