//! HIL link latency and driver timing on loopback.
//!
//! Prints the round trip of a Ping through the driver's loop (p50, p99, p99.9), then runs the
//! paper's experiment through the link with the driver (the simulated Rapier robot) at 1 kHz and prints the driver's period
//! jitter (wake-up lateness after each absolute deadline) and missed deadlines.
//!
//! Short by default so that CI stays cheap; `HIL_BENCH_SECS=30 cargo bench --bench hil_latency`
//! runs the 30 s measurement (the closed loop repeats the 5 s experiment).

use flexjoint::control::{Controller, ControllerParams, Inputs};
use flexjoint::hil::driver::{self, DriverConfig};
use flexjoint::hil::os::try_realtime;
use flexjoint::hil::sim::SimRobot;
use flexjoint::hil::{AdapterConfig, HilAdapter, StepStatus};
use flexjoint::plant::{PlantParams, RapierPlant};
use std::time::Duration;

fn percentile(sorted: &[u64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)] as f64 * 1e-3
}

fn main() {
    let secs: f64 = std::env::var("HIL_BENCH_SECS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(3.0);
    let pings: usize = if secs >= 30.0 { 30_000 } else { 3_000 };
    let cfg = DriverConfig {
        watchdog: Duration::from_millis(200),
        ..DriverConfig::default()
    };
    // The client thread asks for SCHED_FIFO too, as an HIL master on a real-time host would.
    let client_rt = try_realtime(40);
    let robot = SimRobot::new(RapierPlant::new(PlantParams::default()).unwrap());
    let drv = driver::spawn(cfg, robot).expect("driver");
    let mut adapter = HilAdapter::connect(AdapterConfig {
        port: drv.addr().port(),
        timeout: Duration::from_millis(500),
        realtime: false,
        ..AdapterConfig::default()
    })
    .expect("handshake");

    let mut rtt: Vec<u64> = (0..pings)
        .filter_map(|_| adapter.ping().ok().map(|d| d.as_nanos() as u64))
        .collect();
    rtt.sort_unstable();
    println!(
        "hil_latency: ping round trip through the driver loop (client SCHED_FIFO {}), {} of {} answered: p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs",
        if client_rt { "granted" } else { "refused" },
        rtt.len(),
        pings,
        percentile(&rtt, 50.0),
        percentile(&rtt, 99.0),
        percentile(&rtt, 99.9),
        rtt.last().copied().unwrap_or(0) as f64 * 1e-3
    );

    let controller = Controller::new(ControllerParams::default()).unwrap();
    let h = 1e-3;
    let before = drv.snapshot().counters;
    drv.clear_logs();
    drv.capture_lateness(true);
    let steps = (secs / h).round() as usize;
    let mut t = 0.0;
    let mut warnings = 0usize;
    let mut failures = 0usize;
    adapter.arm(0.0).expect("arm");
    for k in 0..steps {
        // The 5 s experiment repeats; re-arming restarts its time base.
        if k > 0 && k % 5000 == 0 {
            adapter.disarm();
            adapter.arm(0.0).expect("re-arm");
            t = 0.0;
        }
        let y = adapter.outputs();
        let x = Inputs {
            theta: y.theta,
            dtheta: y.dtheta,
            theta_m: y.theta_m,
            dtheta_m: y.dtheta_m,
            f: y.f,
            df: [0.0; 2],
        };
        let u = controller.evaluate(t, &x).map(|o| o.u).unwrap_or([0.0; 2]);
        match adapter.do_step(t, h, u) {
            StepStatus::Ok => {}
            StepStatus::Warning(_) => warnings += 1,
            StepStatus::Discard(_) | StepStatus::Error(_) => {
                failures += 1;
                if adapter.arm(t).is_err() {
                    break;
                }
            }
        }
        t += h;
    }
    drv.capture_lateness(false);
    let snap = drv.snapshot();
    let mut late = snap.lateness_ns.clone();
    late.sort_unstable();
    let c = snap.counters;
    println!(
        "hil_latency: driver period jitter over {} ticks ({:.1} s, SCHED_FIFO {}): lateness p50 {:.1} µs, p99 {:.1} µs, p99.9 {:.1} µs, max {:.1} µs; missed deadlines {}",
        late.len(),
        late.len() as f64 * 1e-3,
        if snap.realtime { "granted" } else { "refused" },
        percentile(&late, 50.0),
        percentile(&late, 99.0),
        percentile(&late, 99.9),
        late.last().copied().unwrap_or(0) as f64 * 1e-3,
        c.missed_deadlines - before.missed_deadlines
    );
    println!(
        "hil_latency: closed loop {steps} steps: {} commands applied, {} late, {} periods held, {} steps with a warning, {} failed steps",
        c.applied - before.applied,
        c.late - before.late,
        c.held - before.held,
        warnings,
        failures
    );
}
