//! The bare loop: the floor that the driver's timing is measured against (benches/hil_latency.rs).

use super::*;

/// The floor the driver is measured against: a loop that does nothing but wait for the same
/// deadlines with the same hybrid wait, set up as the driver sets itself up, on a socket nobody
/// sends to, or that a peer sends one datagram a period to.
#[derive(Debug, Clone)]
pub struct BareLoop {
    pub period: Duration,
    pub spin: Duration,
    pub periods: usize,
    pub realtime: bool,
    pub cpu: Option<usize>,
    pub lock_memory: bool,
    /// A peer thread (SCHED_FIFO, below the loop) sends one datagram this long after each
    /// deadline, as a client's command follows the driver's measurement: the wake-ups a link
    /// costs the loop in mid-period, without any of the driver's work.
    pub traffic: Option<Duration>,
}

/// What a [`BareLoop`] measured.
#[derive(Debug, Clone, Default)]
pub struct BareLoopResult {
    /// Lateness of each wake-up after its deadline (ns).
    pub lateness_ns: Vec<u64>,
    /// Deadlines passed without a wake-up of their own.
    pub missed: u64,
    /// Each missed deadline's [`MissTrace`].
    pub misses: Vec<MissTrace>,
    /// Datagrams the loop read (its peer's, with traffic).
    pub received: u64,
    pub host: HostInfo,
}

/// Runs a [`BareLoop`] on a thread of its own and waits for it.
pub fn bare_loop(cfg: &BareLoop) -> io::Result<BareLoopResult> {
    let cfg = cfg.clone();
    std::thread::Builder::new()
        .name("hil-bare-loop".into())
        .spawn(move || -> io::Result<BareLoopResult> {
            let mut out = BareLoopResult::default();
            let sock = UdpSocket::bind("127.0.0.1:0")?;
            sock.set_nonblocking(true)?;
            let done = StopOnDrop(Arc::new(AtomicBool::new(false)));
            // Made before this thread changes its scheduling, pinning and memory, so that the
            // peer is placed as the bench's client is, not where the loop is.
            let (start_tx, start_rx) = std::sync::mpsc::channel();
            let peer = match cfg.traffic {
                Some(offset) => Some(spawn_peer(
                    sock.local_addr()?,
                    cfg.realtime,
                    start_rx,
                    offset.as_nanos() as u64,
                    cfg.period.as_nanos() as u64,
                    done.0.clone(),
                )?),
                None => None,
            };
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
            let mut pacer = os::Pacer::new(cfg.spin.as_nanos() as u64)?;
            let period = cfg.period.as_nanos() as u64;
            let mut buf = [0u8; 64];
            out.lateness_ns.reserve(cfg.periods);
            let start = protocol::monotonic_ns();
            let _ = start_tx.send(start);
            let mut k = 0u64;
            let mut received = 0u64;
            while out.lateness_ns.len() < cfg.periods {
                let deadline = start + (k + 1) * period;
                let wait_from = protocol::monotonic_ns();
                let woke = pacer.wait_until(
                    deadline,
                    sock.as_raw_fd(),
                    || {
                        while sock.recv(&mut buf).is_ok() {
                            received += 1;
                        }
                    },
                    || false,
                )?;
                let passed = (woke.now_ns - start) / period;
                if passed > k + 1 {
                    out.missed += passed - k - 1;
                    out.misses.push(MissTrace::of(deadline, wait_from, &woke));
                }
                k = passed;
                out.lateness_ns
                    .push(woke.now_ns - (start + passed * period));
            }
            out.received = received;
            drop(done);
            if let Some(peer) = peer {
                let _ = peer.join();
            }
            Ok(out)
        })?
        .join()
        .map_err(|_| io::Error::other("the bare loop panicked"))?
}

/// Stops the peer however the loop ends, an error return included.
struct StopOnDrop(Arc<AtomicBool>);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// The peer of a [`BareLoop`] with traffic: one datagram a period, `offset` after each of the
/// loop's deadlines (the loop's start comes through `start`).
fn spawn_peer(
    to: SocketAddr,
    realtime: bool,
    start: std::sync::mpsc::Receiver<u64>,
    offset: u64,
    period: u64,
    done: Arc<AtomicBool>,
) -> io::Result<std::thread::JoinHandle<()>> {
    let sock = UdpSocket::bind("127.0.0.1:0")?;
    std::thread::Builder::new()
        .name("hil-bare-peer".into())
        .spawn(move || {
            // Below the loop's priority, as the bench's client is below the driver's.
            if realtime {
                os::try_realtime(40);
            }
            let Ok(start) = start.recv() else {
                return;
            };
            let mut k = 1u64;
            while !done.load(Ordering::Relaxed) {
                os::sleep_until(start + k * period + offset);
                let _ = sock.send_to(&[0u8; 32], to);
                k += 1;
            }
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(traffic: Option<Duration>) -> BareLoopResult {
        bare_loop(&BareLoop {
            period: Duration::from_millis(1),
            spin: Duration::from_micros(DEFAULT_SPIN_US),
            periods: 200,
            realtime: false,
            cpu: None,
            lock_memory: false,
            traffic,
        })
        .unwrap()
    }

    #[test]
    fn the_bare_loop_wakes_once_a_period_and_reads_its_peer() {
        let alone = run(None);
        assert_eq!(alone.lateness_ns.len(), 200);
        assert_eq!(alone.received, 0);
        assert_eq!(alone.misses.is_empty(), alone.missed == 0);
        let t0 = protocol::monotonic_ns();
        let with = run(Some(Duration::from_micros(50)));
        let elapsed_ms = (protocol::monotonic_ns() - t0) / 1_000_000;
        assert_eq!(with.lateness_ns.len(), 200);
        // One datagram a period, give or take the last and what a loaded machine delays: the
        // peer answers the loop's own deadlines, so it cannot send more than the loop lived.
        assert!(
            with.received >= 150 && with.received <= elapsed_ms + 1,
            "{} datagrams in {elapsed_ms} ms",
            with.received
        );
    }
}
