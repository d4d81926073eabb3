//! The HIL link across a network (issue 29): two hosts of the test's own on one machine, network
//! namespaces joined by a pair of TUN devices and a userspace wire between them that impairs the
//! link as netem would (this project's machines may have no netem). The driver runs in one
//! namespace (the simulated robot, in this process: its applied log and counters are the audit's),
//! the runner's HIL session (`flexjoint run FILE --hil HOST:PORT`) in the other, as a user runs
//! it. Every datagram crossing the wire is logged with what the wire did to it.
//!
//! Each case is a 3 s session of the paper's path: the clean link, 2 ms ± 1 ms each way, 5 %
//! loss, 1 % duplication with reordering, 0.1 % payload corruption, an outage shorter than the
//! watchdog, a 200 ms outage, and the first armed measurement held back. For each: the session
//! completes (the long outage excepted) within 2 mm of the clean run's tip, nothing stale or
//! corrupt is applied, the counters add up at both ends, and the watchdog trips exactly when the
//! outage exceeds its period.
//!
//! It needs root (namespaces, TUN devices), as CI has; where a namespace cannot be made it says
//! so and returns.

mod common;

use common::TempDir;
use flexjoint::hil::auth::{Auth, Psk};
use flexjoint::hil::driver::{self, Applied, DriverConfig, DriverHandle, Snapshot};
use flexjoint::hil::os::{enter_netns, monotonic_ns, open_tun, try_realtime, wait_readable};
use flexjoint::hil::protocol::{DriverState, Fault, Kind, Limits, MAGIC, VERSION};
use flexjoint::hil::sim::SimRobot;
use flexjoint::plant::{PlantParams, ReferencePlant};
use flexjoint::runner::results::{read_csv, Record};
use std::collections::{BinaryHeap, HashMap};
use std::fs::File;
use std::io::{Read, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

const MS: u64 = 1_000_000;
/// The driver's address in its namespace, and the runner's.
const DRIVER_IP: &str = "10.29.0.1";
const RUNNER_IP: &str = "10.29.0.2";
const WATCHDOG: Duration = Duration::from_millis(50);
/// How far a case's tip may stray from the clean run's at any sample (the bound).
const TRACKING_M: f64 = 2e-3;

// ---------------------------------------------------------------------------------------------
// The two hosts

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("ip {}: {e}", args.join(" ")))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "ip {}: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}

/// Namespaces of earlier runs of this test whose process is gone (killed before it cleaned up).
fn remove_stale_namespaces() {
    let Ok(out) = Command::new("ip").args(["netns", "list"]).output() else {
        return;
    };
    for line in String::from_utf8_lossy(&out.stdout).lines() {
        let name = line.split_whitespace().next().unwrap_or("");
        let Some(rest) = name.strip_prefix("fjnet-") else {
            continue;
        };
        let pid = rest.split('-').next().unwrap_or("");
        if !Path::new("/proc").join(pid).exists() {
            let _ = ip(&["netns", "del", name]);
        }
    }
}

/// Two namespaces joined by two TUN devices, each device's file held by the wire. Dropped: the
/// wire stops and both namespaces (with their devices) are removed, a failed test's too.
struct Hosts {
    names: [String; 2],
    /// The TUN files: the driver's side, the runner's side.
    tuns: Option<[File; 2]>,
}

impl Hosts {
    fn new() -> Result<Hosts, String> {
        remove_stale_namespaces();
        let pid = std::process::id();
        let names = [format!("fjnet-{pid}-drv"), format!("fjnet-{pid}-run")];
        let mut hosts = Hosts {
            names: names.clone(),
            tuns: None,
        };
        for n in &names {
            ip(&["netns", "add", n])?;
        }
        // Made here, in the test's own namespace, then moved: their files stay the wire's.
        let tun_names = [
            format!("fjd{}", pid % 100_000),
            format!("fjr{}", pid % 100_000),
        ];
        let mut tuns = Vec::new();
        for (i, t) in tun_names.iter().enumerate() {
            let f = open_tun(t).map_err(|e| format!("TUN device {t}: {e}"))?;
            ip(&["link", "set", t, "netns", &names[i]])?;
            tuns.push(f);
        }
        let addrs = [(DRIVER_IP, RUNNER_IP), (RUNNER_IP, DRIVER_IP)];
        for (i, (me, peer)) in addrs.iter().enumerate() {
            let n = &names[i];
            let local = format!("{me}/32");
            ip(&[
                "-n",
                n,
                "addr",
                "add",
                &local,
                "peer",
                peer,
                "dev",
                &tun_names[i],
            ])?;
            ip(&["-n", n, "link", "set", &tun_names[i], "up"])?;
            ip(&["-n", n, "link", "set", "lo", "up"])?;
        }
        let [a, b]: [File; 2] = tuns.try_into().expect("two TUN devices");
        hosts.tuns = Some([a, b]);
        Ok(hosts)
    }

    fn netns_path(&self, i: usize) -> PathBuf {
        Path::new("/var/run/netns").join(&self.names[i])
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        self.tuns = None;
        for n in &self.names {
            let _ = ip(&["netns", "del", n]);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The wire

/// What the wire does to the datagrams of one case, both directions alike (each its own draws).
#[derive(Debug, Clone, Copy, Default)]
struct Impairment {
    /// Each way: a delay drawn uniformly from `delay ± jitter`, the order kept (a datagram never
    /// overtakes the one before it, as in a queue; reordering is its own impairment).
    delay_ns: u64,
    jitter_ns: u64,
    loss: f64,
    /// A copy of the datagram, sent 1 to 3 ms after it (so behind newer ones).
    duplicate: f64,
    /// The datagram itself held back 1.5 ms, so that the next ones overtake it.
    reorder: f64,
    /// One byte of the payload flipped (the UDP checksum cleared, so that the datagram reaches
    /// the receiver, whose tag check is what is tested).
    corrupt: f64,
    /// Nothing passes, either way, for `.1` from `.0` after the first armed measurement.
    outage: Option<(u64, u64)>,
    /// The first armed Measurement held back this long.
    hold_first_armed_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fate {
    Forwarded,
    Dropped,
    Corrupted,
}

/// One datagram of the protocol the wire carried (read from its plain header and payload: the
/// protocol authenticates, it does not encrypt).
#[derive(Debug, Clone, Copy)]
struct Seen {
    to_driver: bool,
    kind: u8,
    session: u32,
    seq: u32,
    fate: Fate,
    /// A duplicate was sent too (forwarded intact, later).
    duplicated: bool,
    /// Command: for_tick and u.
    for_tick: u64,
    u: [f64; 2],
    /// Measurement: the state byte.
    state: u8,
}

fn parse(pkt: &[u8], to_driver: bool) -> Option<(usize, Seen)> {
    // IPv4 and UDP: the payload after the IP header and the 8-byte UDP header.
    if pkt.len() < 20 || pkt[0] >> 4 != 4 || pkt[9] != 17 {
        return None;
    }
    let at = usize::from(pkt[0] & 0x0f) * 4 + 8;
    let p = pkt.get(at..)?;
    if p.len() < 48 || p[..4] != MAGIC || p[4] != VERSION {
        return None;
    }
    let word = |i: usize| u32::from_le_bytes(p[i..i + 4].try_into().unwrap());
    let long = |i: usize| u64::from_le_bytes(p[i..i + 8].try_into().unwrap());
    let kind = p[5];
    let mut s = Seen {
        to_driver,
        kind,
        session: word(8),
        seq: word(12),
        fate: Fate::Forwarded,
        duplicated: false,
        for_tick: 0,
        u: [0.0; 2],
        state: 0,
    };
    if kind == Kind::Command as u8 && p.len() >= 32 + 24 {
        s.for_tick = long(32);
        s.u = [f64::from_bits(long(40)), f64::from_bits(long(48))];
    }
    if kind == Kind::Measurement as u8 && p.len() > 52 {
        s.state = p[52];
    }
    Some((at, s))
}

struct Wire {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    log: Arc<Mutex<Vec<Seen>>>,
}

impl Wire {
    /// Forwards between the two TUN devices of `hosts`, one thread a direction.
    fn start(hosts: &Hosts, imp: Impairment, seed: u64) -> Wire {
        let stop = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(Vec::new()));
        // The instant of the first armed measurement, which the outage counts from (0: none yet).
        let armed_at = Arc::new(Mutex::new(0u64));
        let [d, r] = hosts.tuns.as_ref().expect("the TUN devices");
        let mut threads = Vec::new();
        for (to_driver, src, dst) in [(true, r, d), (false, d, r)] {
            let (src, dst) = (src.try_clone().unwrap(), dst.try_clone().unwrap());
            let (stop, log, armed_at) = (stop.clone(), log.clone(), armed_at.clone());
            let seed = seed ^ u64::from(to_driver);
            threads.push(std::thread::spawn(move || {
                // The wire's timing is part of the link it models: it runs at real-time priority,
                // so that its delays are the ones asked for.
                try_realtime(45);
                forward(src, dst, to_driver, imp, seed, &stop, &log, &armed_at);
            }));
        }
        Wire { stop, threads, log }
    }

    fn stop(mut self) -> Vec<Seen> {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
        std::mem::take(&mut *self.log.lock().unwrap())
    }
}

impl Drop for Wire {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// A packet waiting for its release, earliest first.
struct Pending {
    at: u64,
    order: u64,
    bytes: Vec<u8>,
}
impl PartialEq for Pending {
    fn eq(&self, o: &Self) -> bool {
        (self.at, self.order) == (o.at, o.order)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Pending {
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        (o.at, o.order).cmp(&(self.at, self.order))
    }
}

#[allow(clippy::too_many_arguments)]
fn forward(
    mut src: File,
    mut dst: File,
    to_driver: bool,
    imp: Impairment,
    seed: u64,
    stop: &AtomicBool,
    log: &Mutex<Vec<Seen>>,
    armed_at: &Mutex<u64>,
) {
    let mut rng = common::Rng(seed);
    let mut queue = BinaryHeap::new();
    let mut order = 0u64;
    let mut last_release = 0u64;
    let mut held_first = false;
    let mut buf = [0u8; 2048];
    while !stop.load(Ordering::Relaxed) {
        let now = monotonic_ns();
        while queue.peek().is_some_and(|p: &Pending| p.at <= now) {
            let p = queue.pop().unwrap();
            let _ = dst.write(&p.bytes);
        }
        let wake = queue
            .peek()
            .map_or(now + 20 * MS, |p: &Pending| p.at)
            .min(now + 20 * MS);
        match wait_readable(src.as_raw_fd(), wake) {
            Ok(true) => {}
            _ => continue,
        }
        let Ok(n) = src.read(&mut buf) else { continue };
        let now = monotonic_ns();
        let mut pkt = buf[..n].to_vec();
        let Some((at, mut seen)) = parse(&pkt, to_driver) else {
            // Not the protocol's (an IPv6 router solicitation, say): passed on as it is.
            let _ = dst.write(&pkt);
            continue;
        };
        let armed = seen.kind == Kind::Measurement as u8 && seen.state == DriverState::Armed as u8;
        let mut release = now;
        let first_armed = armed && !held_first;
        if first_armed {
            held_first = true;
            let mut a = armed_at.lock().unwrap();
            if *a == 0 {
                *a = now;
            }
        }
        let t_arm = *armed_at.lock().unwrap();
        let in_outage = imp.outage.is_some_and(|(from, len)| {
            t_arm != 0 && now >= t_arm + from && now < t_arm + from + len
        });
        if in_outage || rng.next() < imp.loss {
            seen.fate = Fate::Dropped;
            log.lock().unwrap().push(seen);
            continue;
        }
        if rng.next() < imp.corrupt && pkt.len() > at + 32 {
            // A byte of the header or payload after the magic and version (which would make
            // it another version's): the tag no longer verifies.
            let last = pkt.len() - 1;
            let i = at + 8 + (rng.next() * (pkt.len() - at - 8) as f64) as usize;
            pkt[i.min(last)] ^= 0x5a;
            // The UDP checksum cleared (no checksum, as IPv4 allows), so that the kernel hands
            // the damaged datagram to the receiver rather than dropping it.
            let udp = at - 8;
            pkt[udp + 6] = 0;
            pkt[udp + 7] = 0;
            seen.fate = Fate::Corrupted;
        }
        if imp.delay_ns > 0 {
            let d = imp.delay_ns as f64 + imp.jitter_ns as f64 * (2.0 * rng.next() - 1.0);
            release = (now + d.max(0.0) as u64).max(last_release);
            last_release = release;
        }
        if first_armed {
            release += imp.hold_first_armed_ns;
        }
        if rng.next() < imp.reorder {
            release += 3 * MS / 2;
        }
        // Duplicates of Hellos are left out: a Hello's copy is answered like a new Hello, so it
        // is no duplicate to count.
        if seen.session != 0 && seen.fate == Fate::Forwarded && rng.next() < imp.duplicate {
            seen.duplicated = true;
            let later = release + MS + (rng.next() * 2.0 * MS as f64) as u64;
            order += 1;
            queue.push(Pending {
                at: later,
                order,
                bytes: pkt.clone(),
            });
        }
        log.lock().unwrap().push(seen);
        order += 1;
        queue.push(Pending {
            at: release,
            order,
            bytes: pkt,
        });
    }
}

// ---------------------------------------------------------------------------------------------
// The driver and the runner

/// The simulated robot (the exact reference plant) in the driver's namespace, with the defaults
/// of `flexjoint driver --sim` but wide torque limits (the paper's numbers), the applied log on.
fn start_driver(hosts: &Hosts, auth: &Auth) -> DriverHandle {
    let ns = hosts.netns_path(0);
    let auth = auth.clone();
    std::thread::spawn(move || {
        // This thread, and the socket it binds, in the driver's host.
        enter_netns(&ns).expect("enter the driver's namespace");
        let cfg = DriverConfig {
            bind: format!("{DRIVER_IP}:0").parse().unwrap(),
            limits: Limits {
                u_max: [25.0, 25.0],
                ..Limits::default()
            },
            watchdog: WATCHDOG,
            auth,
            record_applied: 100_000,
            ..DriverConfig::default()
        };
        let robot = SimRobot::new(ReferencePlant::new(PlantParams::default()).unwrap());
        driver::spawn(cfg, robot).expect("the driver starts")
    })
    .join()
    .unwrap()
}

/// `flexjoint run SCENARIO --hil DRIVER --key-file KEY` in the runner's namespace.
fn run_session(
    hosts: &Hosts,
    dir: &Path,
    out: &str,
    driver: &DriverHandle,
    min_delay: u64,
) -> Output {
    let port = driver.addr().port();
    Command::new("ip")
        .args(["netns", "exec", &hosts.names[1]])
        .arg(env!("CARGO_BIN_EXE_flexjoint"))
        .arg("--fmu-dir")
        .arg(dir.join("fmu"))
        .arg("run")
        .arg(dir.join("paper3.toml"))
        .arg("--hil")
        .arg(format!("{DRIVER_IP}:{port}"))
        .arg("--key-file")
        .arg(dir.join("hil.key"))
        .arg("--out")
        .arg(dir.join(out))
        .args(["--min-delay", &min_delay.to_string()])
        // The FMU's Discard and Error lines, not its notes.
        .env("RUST_LOG", "warn")
        .output()
        .expect("the runner starts")
}

/// 3 s of the paper's experiment (its path, gains and first push), with joint 2's motor position
/// gain K_theta lowered from 4.5 to 0.3: the paper's gains leave no margin for delay (joint 2's
/// motor loop has a stability radius of 1.24 behind one period of it, docs/control-law.md (38)),
/// and a link of 2 ms ± 1 ms each way is a loop delay of 6 or 7 periods. With 0.3 the loop is
/// stable to 8 periods (radius 0.98), and 7 periods move the tip 1.6 mm from the undelayed
/// loop's (on the reference plant).
fn write_scenario(dir: &Path) {
    let paper = std::fs::read_to_string(common::root().join("scenarios/paper.toml")).unwrap();
    let short = paper
        .replacen("duration = 5.0", "duration = 3.0", 1)
        .replacen("K_theta = [4.5, 4.5]", "K_theta = [4.5, 0.3]", 1);
    assert!(
        short.contains("duration = 3.0") && short.contains("K_theta = [4.5, 0.3]"),
        "scenarios/paper.toml has its duration and K_theta lines"
    );
    std::fs::write(dir.join("paper3.toml"), short).unwrap();
}

/// The runner's summary line `commands: N sent = A applied + L late + X lost + R rejected + P
/// pending`, and the command delay.
#[derive(Debug, Default, Clone, Copy)]
struct FmuCounts {
    sent: u64,
    applied: u64,
    late: u64,
    lost: u64,
    rejected: u64,
    pending: u64,
    delay: u64,
    rtt_ms: f64,
}

fn fmu_counts(summary: &str) -> FmuCounts {
    let nums = |line: &str| -> Vec<f64> {
        line.split(|c: char| !(c.is_ascii_digit() || c == '.'))
            .filter_map(|w| w.parse().ok())
            .collect()
    };
    let cmd = summary
        .lines()
        .find(|l| l.trim_start().starts_with("commands:"))
        .unwrap_or_else(|| panic!("no commands line in\n{summary}"));
    let c = nums(cmd);
    let link = summary
        .lines()
        .find(|l| l.trim_start().starts_with("link:"))
        .unwrap_or_else(|| panic!("no link line in\n{summary}"));
    let l = nums(link);
    FmuCounts {
        sent: c[0] as u64,
        applied: c[1] as u64,
        late: c[2] as u64,
        lost: c[3] as u64,
        rejected: c[4] as u64,
        pending: c[5] as u64,
        rtt_ms: l[0],
        delay: l[1] as u64,
    }
}

// ---------------------------------------------------------------------------------------------
// The audit

/// What one case measured, for its line of the table.
struct Row {
    name: &'static str,
    fmu: FmuCounts,
    /// The driver's final counts of the session's commands (applied, late, rejected) and the
    /// commands the wire lost or damaged.
    applied: u64,
    late: u64,
    lost: u64,
    rejected: u64,
    held: u64,
    /// The deadlines the driver missed: its machine stalled past a period.
    stalls: u64,
    watchdog_trips: u64,
    max_mm: f64,
    rms_mm: f64,
    /// The delayed link's tip against the clean link's at the same delay (mm).
    against_same_delay: Option<(f64, f64)>,
    completed: bool,
}

/// Nothing stale or corrupt applied, and the counters add up at both ends, against what the
/// wire carried: every applied command is one the client sent, delivered intact, with its
/// values, applied at exactly its tick plus the agreed delay, in the order sent.
fn audit(name: &str, seen: &[Seen], snap: &Snapshot, applied: &[Applied], fmu: &FmuCounts) -> u64 {
    // The session of the FMU: the one whose commands crossed the wire.
    let session = seen
        .iter()
        .find(|s| s.to_driver && s.kind == Kind::Command as u8)
        .map(|s| s.session)
        .unwrap_or_else(|| panic!("{name}: no command crossed the wire"));
    let commands: Vec<&Seen> = seen
        .iter()
        .filter(|s| s.to_driver && s.kind == Kind::Command as u8 && s.session == session)
        .collect();
    let intact: HashMap<u32, &Seen> = commands
        .iter()
        .filter(|s| s.fate == Fate::Forwarded)
        .map(|s| (s.seq, *s))
        .collect();
    let d = fmu.delay;
    let mut last_seq = 0;
    for a in applied {
        let s = intact
            .get(&a.seq)
            .unwrap_or_else(|| panic!("{name}: applied command {} never crossed intact", a.seq));
        assert_eq!(
            (s.for_tick, s.u[0].to_bits(), s.u[1].to_bits()),
            (a.for_tick, a.u_cmd[0].to_bits(), a.u_cmd[1].to_bits()),
            "{name}: command {} applied with other values than it was sent with",
            a.seq
        );
        assert_eq!(
            a.tick,
            a.for_tick + d,
            "{name}: command {} for tick {} applied at tick {}, not after its delay of {d}",
            a.seq,
            a.for_tick,
            a.tick
        );
        assert!(
            a.seq > last_seq,
            "{name}: command {} applied out of order",
            a.seq
        );
        last_seq = a.seq;
    }
    // The driver's counters: each command it received is applied, late or rejected (the
    // session is closed: nothing is queued); the corrupted datagrams are the ones the wire
    // damaged, the duplicates its copies.
    let c = &snap.counters;
    let lost_on_wire = commands
        .iter()
        .filter(|s| s.fate != Fate::Forwarded)
        .count() as u64;
    assert_eq!(c.queued, 0, "{name}");
    assert_eq!(c.commands, intact.len() as u64, "{name}: commands received");
    assert_eq!(
        c.commands,
        c.applied + c.commands_late + c.commands_rejected,
        "{name}: the driver's commands do not add up: {c:?}"
    );
    assert_eq!(c.applied, applied.len() as u64, "{name}");
    let corrupted = seen
        .iter()
        .filter(|s| s.to_driver && s.fate == Fate::Corrupted)
        .count() as u64;
    assert_eq!(
        c.link.unauthenticated + c.link.corrupt + c.link.bad_version,
        corrupted,
        "{name}: corrupted datagrams"
    );
    let copies = seen.iter().filter(|s| s.to_driver && s.duplicated).count() as u64;
    assert_eq!(c.link.duplicate, copies, "{name}: duplicates");
    // The client's: every command it sent crossed the wire, and was applied, late, lost on the
    // wire or rejected: sent = applied + late + lost + rejected, at the end of the session,
    // with the driver's final counts and the wire's losses; its own outputs at its last step
    // have the ones not yet due as pending.
    assert_eq!(fmu.sent, commands.len() as u64, "{name}: commands sent");
    assert_eq!(
        fmu.sent,
        c.applied + c.commands_late + lost_on_wire + c.commands_rejected,
        "{name}: sent = applied + late + lost + rejected, with the wire's losses"
    );
    assert_eq!(
        fmu.sent,
        fmu.applied + fmu.late + fmu.lost + fmu.rejected + fmu.pending,
        "{name}: the FMU's counters"
    );
    assert!(
        fmu.applied <= c.applied && fmu.late <= c.commands_late,
        "{name}"
    );
    assert!(
        fmu.lost <= lost_on_wire && lost_on_wire <= fmu.lost + fmu.pending,
        "{name}: the FMU counted {} lost and {} pending, the wire lost {lost_on_wire}",
        fmu.lost,
        fmu.pending
    );
    assert!(
        fmu.pending <= d + 2,
        "{name}: {} pending after the last step, with a delay of {d}",
        fmu.pending
    );
    // Which of the commands (in the order sent) reached the driver and were not applied: for
    // the table's notes (the first of a session is the one a master sends after initializing).
    let applied_seqs: std::collections::HashSet<u32> = applied.iter().map(|a| a.seq).collect();
    let dropped: Vec<usize> = commands
        .iter()
        .enumerate()
        .filter(|(_, s)| s.fate == Fate::Forwarded && !applied_seqs.contains(&s.seq))
        .map(|(i, _)| i)
        .collect();
    println!(
        "{name}: commands received and not applied, by their place in the session: {dropped:?}"
    );
    lost_on_wire
}

fn tips(records: &[Record]) -> Vec<[f64; 2]> {
    records.iter().map(|r| r.p).collect()
}

/// The largest and the RMS distance between two runs' tips, sample by sample (mm).
fn distance_mm(a: &[[f64; 2]], b: &[[f64; 2]]) -> (f64, f64) {
    let n = a.len().min(b.len()).max(1);
    let d: Vec<f64> = a
        .iter()
        .zip(b)
        .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
        .collect();
    let max = d.iter().copied().fold(0.0, f64::max);
    let rms = (d.iter().map(|x| x * x).sum::<f64>() / n as f64).sqrt();
    (1e3 * max, 1e3 * rms)
}

struct Case {
    name: &'static str,
    imp: Impairment,
    /// The session is expected to end early (the long outage).
    ends_early: bool,
    /// The clean link with the command delay the delayed link agreed on (`--min-delay`): the
    /// loop the delayed link must reproduce.
    at_delay: bool,
}

fn cases() -> Vec<Case> {
    let base = Impairment::default();
    let case = |name, imp| Case {
        name,
        imp,
        ends_early: false,
        at_delay: false,
    };
    vec![
        case("clean", base),
        case(
            "delay 2 ms ± 1 ms",
            Impairment {
                delay_ns: 2 * MS,
                jitter_ns: MS,
                ..base
            },
        ),
        Case {
            at_delay: true,
            ..case("clean, d of the delayed link", base)
        },
        case("loss 5 %", Impairment { loss: 0.05, ..base }),
        case(
            "duplication 1 %, reordering 1 %",
            Impairment {
                duplicate: 0.01,
                reorder: 0.01,
                ..base
            },
        ),
        case(
            "corruption 0.1 %",
            Impairment {
                corrupt: 0.001,
                ..base
            },
        ),
        case(
            "outage 30 ms",
            Impairment {
                outage: Some((1500 * MS, 30 * MS)),
                ..base
            },
        ),
        Case {
            name: "outage 200 ms",
            imp: Impairment {
                outage: Some((1500 * MS, 200 * MS)),
                ..base
            },
            ends_early: true,
            at_delay: false,
        },
        case(
            "first measurement 0.6 ms late",
            Impairment {
                hold_first_armed_ns: 600_000,
                ..base
            },
        ),
    ]
}

#[test]
fn the_hil_session_runs_across_an_impaired_network() {
    let hosts = match Hosts::new() {
        Ok(h) => h,
        Err(e) => {
            eprintln!(
                "SKIPPED the network test: this machine cannot make the test's two hosts \
                 (network namespaces joined by TUN devices; it needs root): {e}"
            );
            return;
        }
    };
    let dir = TempDir::new("network");
    let psk = Psk::generate().unwrap();
    let key_path = dir.0.join("hil.key");
    psk.write_new(&key_path).unwrap();
    let auth = Auth::Key(psk);
    write_scenario(&dir.0);
    let started = std::time::Instant::now();

    let mut rows = Vec::new();
    let mut failures = Vec::new();
    let mut clean: Option<Vec<[f64; 2]>> = None;
    let mut delayed: Option<(u64, Vec<[f64; 2]>)> = None;
    for (i, case) in cases().into_iter().enumerate() {
        let wire = Wire::start(&hosts, case.imp, 0x2900 + i as u64);
        let driver = start_driver(&hosts, &auth);
        let out_dir = format!("out-{i}");
        let min_delay = match (&delayed, case.at_delay) {
            (Some((d, _)), true) => *d,
            _ => 0,
        };
        let out = run_session(&hosts, &dir.0, &out_dir, &driver, min_delay);
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        // The session's end: the FMU closed it (Bye) or the runner's exit did; the wire carries
        // what is still on its way before the counts are read.
        std::thread::sleep(Duration::from_millis(50));
        let snap = driver.snapshot();
        let seen = wire.stop();
        let summary = std::fs::read_to_string(dir.0.join(&out_dir).join("summary.txt"))
            .unwrap_or_else(|e| panic!("{}: no summary ({e}); runner: {stderr}", case.name));
        let fmu = fmu_counts(&summary);
        let records = read_csv(&dir.0.join(&out_dir).join("results.csv")).unwrap();
        let watchdog_trips = snap.counters.faults;
        if case.ends_early {
            // The outage outlasts the FMU's 100 ms timeout: the step says Discard, the runner
            // stops; the driver's watchdog zeroed the torque 51 periods after the last command
            // it applied (its 50 ms and the tick that sees them pass).
            assert!(!out.status.success(), "{}: the runner went on", case.name);
            assert!(
                stderr.contains("no measurement") && stderr.contains("100 ms timeout"),
                "{}: {stderr}",
                case.name
            );
            assert_eq!(
                (snap.state, snap.fault),
                (DriverState::Faulted, Fault::Watchdog)
            );
            assert_eq!(watchdog_trips, 1, "{}", case.name);
            let after = snap.fault_tick - snap.last_applied_tick;
            let overslept = snap.counters.missed_deadlines;
            assert!(
                (51..=52 + overslept).contains(&after),
                "{}: the watchdog tripped {after} ticks after the last applied command",
                case.name
            );
        } else {
            assert!(
                out.status.success(),
                "{}: the session failed: {stderr}\n{summary}",
                case.name
            );
            // A session that ran to its end: the watchdog never tripped (no outage reached its
            // period), and the FMU closed the session.
            assert_eq!(watchdog_trips, 0, "{}: watchdog trips", case.name);
            assert_eq!(records.len(), 3000, "{}", case.name);
        }
        let lost = audit(case.name, &seen, &snap, &snap.applied, &fmu);
        let t = tips(&records);
        // The delayed link against the clean one at the same delay (run next); every other
        // case against the clean link.
        let (max_mm, rms_mm) = match &clean {
            None => (0.0, 0.0),
            Some(c) => distance_mm(&t, c),
        };
        if case.at_delay {
            let (d, tips_delayed) = delayed.as_ref().expect("the delayed link ran first");
            assert_eq!(fmu.delay, *d, "{}: agreed on another delay", case.name);
            let (max_d, rms_d) = distance_mm(tips_delayed, &t);
            let row = rows
                .iter_mut()
                .find(|r: &&mut Row| r.name.starts_with("delay"))
                .unwrap();
            println!(
                "delayed link vs the clean link at d = {d}: max {max_d:.3} mm, RMS {rms_d:.3} mm \
                 (vs the clean link at d = 0: max {:.3} mm, RMS {:.3} mm)",
                row.max_mm, row.rms_mm
            );
            row.against_same_delay = Some((max_d, rms_d));
            if max_d > TRACKING_M * 1e3 {
                failures.push(format!(
                    "the delayed link strays {max_d:.3} mm from the clean link at the same delay"
                ));
            }
        }
        if let Some(c) = &clean {
            let worst = t
                .iter()
                .zip(c)
                .enumerate()
                .map(|(k, (p, q))| (k, (p[0] - q[0]).hypot(p[1] - q[1])))
                .fold((0, 0.0), |a, b| if b.1 > a.1 { b } else { a });
            eprintln!(
                "{}: max {max_mm:.3} mm at sample {}; summary:\n{summary}",
                case.name, worst.0
            );
        }
        let delay_shifts = case.name.starts_with("delay") || case.at_delay;
        if !case.ends_early && !delay_shifts && clean.is_some() && max_mm > TRACKING_M * 1e3 {
            failures.push(format!(
                "{}: the tip strays {max_mm:.3} mm from the clean run's (RMS {rms_mm:.3} mm)",
                case.name
            ));
        }
        if case.name.starts_with("delay") {
            delayed = Some((fmu.delay, t.clone()));
        }
        if clean.is_none() {
            clean = Some(t);
        }
        rows.push(Row {
            name: case.name,
            fmu,
            applied: snap.counters.applied,
            late: snap.counters.commands_late,
            lost,
            rejected: snap.counters.commands_rejected,
            held: snap.counters.held,
            stalls: snap.counters.missed_deadlines,
            watchdog_trips,
            max_mm,
            rms_mm,
            against_same_delay: None,
            completed: out.status.success(),
        });
        if case.ends_early {
            // A clean next session after the trip: it re-arms the latched robot and runs to its
            // end on the same driver.
            // The FMU's Bye may have fallen into the outage: the lease then frees the robot.
            let free_by =
                std::time::Instant::now() + driver::DEFAULT_LEASE + Duration::from_secs(1);
            while driver.snapshot().session.is_some() && std::time::Instant::now() < free_by {
                std::thread::sleep(Duration::from_millis(20));
            }
            let wire = Wire::start(&hosts, Impairment::default(), 0x29ff);
            let again = run_session(&hosts, &dir.0, "out-again", &driver, 0);
            let _ = wire.stop();
            assert!(
                again.status.success(),
                "the session after the outage: {}",
                String::from_utf8_lossy(&again.stderr)
            );
            assert_eq!(driver.snapshot().counters.faults, 1);
        }
        drop(driver);
    }

    // The delayed link ran with every command applied after its agreed delay, and after a
    // late first measurement no later command was dropped.
    let row = |n: &str| rows.iter().find(|r| r.name.starts_with(n)).unwrap();
    let delayed = row("delay");
    assert!(
        delayed.fmu.delay >= 1,
        "the delayed link agreed on no delay"
    );
    // A stall of the driver's machine (a deadline it missed) can outlast the delay's margin and
    // make up to d + 1 commands late; the link never may. With no missed deadline, none is late.
    assert_eq!(
        (
            delayed.applied + delayed.late,
            delayed.lost + delayed.rejected
        ),
        (delayed.fmu.sent, 0),
        "over the delayed link, every command is applied after its delay"
    );
    assert!(
        delayed.late <= (delayed.fmu.delay + 1) * delayed.stalls,
        "over the delayed link, {} commands late with {} stalls of the machine",
        delayed.late,
        delayed.stalls
    );
    let held_back = row("first measurement");
    assert!(
        held_back.late + held_back.lost <= 1,
        "after a late first measurement, only the first command may be dropped"
    );

    println!(
        "\nApplied, late and rejected are the driver's counts at the end of the session, lost \
         the commands the wire dropped or damaged; held periods the driver's; d the agreed \
         command delay; the round trip the longest of the probes at arming."
    );
    println!(
        "\n| case | applied | late | lost | rejected | held periods | d | round trip | watchdog \
         trips | tip vs clean, max / RMS |\n|---|---|---|---|---|---|---|---|---|---|"
    );
    for r in &rows {
        let f = &r.fmu;
        println!(
            "| {}{} | {}/{} ({:.1} %) | {} | {} | {} | {} | {} | {:.2} ms | {} | {:.3} / {:.3} mm{} |",
            r.name,
            if r.completed { "" } else { " (ends: Discard)" },
            r.applied,
            f.sent,
            100.0 * r.applied as f64 / f.sent.max(1) as f64,
            r.late,
            r.lost,
            r.rejected,
            r.held,
            f.delay,
            f.rtt_ms,
            r.watchdog_trips,
            r.max_mm,
            r.rms_mm,
            r.against_same_delay.map_or(String::new(), |(m, q)| format!(
                " ({m:.3} / {q:.3} mm vs the clean link at the same d)"
            ))
        );
    }
    println!(
        "network test: {} cases in {:.1} s",
        rows.len(),
        started.elapsed().as_secs_f64()
    );
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}
