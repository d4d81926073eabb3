//! The bare loop: the floor that the driver's timing is measured against (benches/hil_latency.rs).

use super::*;

/// The floor the driver is measured against: a loop that does nothing but wait for the same
/// deadlines with the same hybrid wait, on a socket nobody sends to, set up as the driver sets
/// itself up.
#[derive(Debug, Clone)]
pub struct BareLoop {
    pub period: Duration,
    pub spin: Duration,
    pub periods: usize,
    pub realtime: bool,
    pub cpu: Option<usize>,
    pub lock_memory: bool,
}

/// What a [`BareLoop`] measured.
#[derive(Debug, Clone, Default)]
pub struct BareLoopResult {
    /// Lateness of each wake-up after its deadline (ns).
    pub lateness_ns: Vec<u64>,
    /// Deadlines passed without a wake-up of their own.
    pub missed: u64,
    pub host: HostInfo,
}

/// Runs a [`BareLoop`] on a thread of its own and waits for it.
pub fn bare_loop(cfg: &BareLoop) -> io::Result<BareLoopResult> {
    let cfg = cfg.clone();
    std::thread::Builder::new()
        .name("hil-bare-loop".into())
        .spawn(move || -> io::Result<BareLoopResult> {
            let mut out = BareLoopResult::default();
            if cfg.realtime {
                out.host.realtime = os::try_realtime(50);
            }
            if let Some(cpu) = cfg.cpu {
                if os::pin_to_cpu(cpu).is_ok() {
                    out.host.cpu = Some(cpu as u16);
                }
            }
            if cfg.lock_memory {
                out.host.memory_locked = os::lock_memory().is_ok();
            }
            out.host.spin_ns = cfg.spin.as_nanos() as u32;
            let sock = UdpSocket::bind("127.0.0.1:0")?;
            sock.set_nonblocking(true)?;
            let mut pacer = os::Pacer::new(cfg.spin.as_nanos() as u64)?;
            let period = cfg.period.as_nanos() as u64;
            let mut buf = [0u8; 64];
            out.lateness_ns.reserve(cfg.periods);
            let start = protocol::monotonic_ns();
            let mut k = 0u64;
            while out.lateness_ns.len() < cfg.periods {
                let deadline = start + (k + 1) * period;
                let woke = pacer.wait_until(
                    deadline,
                    sock.as_raw_fd(),
                    || {
                        let _ = sock.recv(&mut buf);
                    },
                    || false,
                )?;
                let passed = (woke.now_ns - start) / period;
                out.missed += passed - k - 1;
                k = passed;
                out.lateness_ns
                    .push(woke.now_ns - (start + passed * period));
            }
            Ok(out)
        })?
        .join()
        .map_err(|_| io::Error::other("the bare loop panicked"))?
}
