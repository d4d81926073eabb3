//! The operating-system calls of the HIL link, and hil's only `unsafe` code: the monotonic clock,
//! the driver's deadline timer and its hybrid wait ([`Pacer`], and [`MissTrace`]: what a wait saw
//! of a missed deadline), waits on sockets with nanosecond deadlines, real-time scheduling, memory
//! locking, CPU pinning, the signals that stop the driver, and the TUN devices and network namespaces
//! that the network test (tests/network.rs) makes its two hosts of. Each is a small safe function; the rest of hil calls these and never libc directly.
#![allow(unsafe_code)]

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::sync::atomic::{AtomicBool, Ordering};

/// The monotonic clock both ends stamp datagrams with (ns), `CLOCK_MONOTONIC` as the driver's
/// timer uses it.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec into the valid, exclusively borrowed `ts`.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Tries SCHED_FIFO for the calling thread; false when the system refuses (no privilege,
/// container limits), in which case the thread keeps its normal policy.
pub fn try_realtime(priority: i32) -> bool {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: pid 0 is the calling thread; `param` is a valid sched_param that outlives the call.
    let ok = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0;
    // A 1 ns timer slack keeps the kernel from coalescing our wake-ups (SCHED_FIFO threads
    // already get none, normal threads 50 µs by default).
    // SAFETY: PR_SET_TIMERSLACK takes one integer argument and affects only this thread.
    unsafe { libc::prctl(libc::PR_SET_TIMERSLACK, 1 as libc::c_ulong, 0, 0, 0) };
    ok
}

/// Why memory could not be locked, worded with what to do.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct LockError(pub String);

/// Locks every page of the process, present and future, into memory (mlockall), so that no page
/// fault (a first touch, a page swapped out) stalls the loop.
///
/// Only where the future allocations cannot fail because of it: with CAP_IPC_LOCK (root) or an
/// unlimited RLIMIT_MEMLOCK. Under a finite limit, MCL_FUTURE would make every allocation past
/// the limit fail, which aborts a Rust process; that case is refused with what to do.
pub fn lock_memory() -> Result<(), LockError> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes one rlimit into the valid, exclusively borrowed `lim`.
    let r = unsafe { libc::getrlimit(libc::RLIMIT_MEMLOCK, &mut lim) };
    // SAFETY: geteuid takes no arguments and cannot fail.
    let root = unsafe { libc::geteuid() } == 0;
    if !root && (r != 0 || lim.rlim_cur != libc::RLIM_INFINITY) {
        return Err(LockError(format!(
            "not locked: RLIMIT_MEMLOCK is {} KiB and this is not root; run as root, or raise the limit (`ulimit -l unlimited`, or memlock in /etc/security/limits.conf)",
            lim.rlim_cur / 1024
        )));
    }
    // SAFETY: mlockall takes flags only and affects this process's mappings.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } != 0 {
        return Err(LockError(format!(
            "mlockall failed: {}",
            io::Error::last_os_error()
        )));
    }
    Ok(())
}

/// Pins the calling thread to one CPU (sched_setaffinity).
pub fn pin_to_cpu(cpu: usize) -> io::Result<()> {
    if cpu >= libc::CPU_SETSIZE as usize {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("CPU {cpu} is beyond the largest CPU set"),
        ));
    }
    // SAFETY: cpu_set_t is plain data for which all zero bytes is the empty set.
    let mut set: libc::cpu_set_t = unsafe { std::mem::zeroed() };
    // SAFETY: `cpu` is below CPU_SETSIZE (checked), so CPU_SET stays inside `set`.
    unsafe { libc::CPU_SET(cpu, &mut set) };
    // SAFETY: pid 0 is the calling thread; `set` is a valid cpu_set_t of the size passed.
    let r = unsafe { libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) };
    if r != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

/// The number of CPUs online, numbered from 0: the CPUs a thread can be pinned to (where the
/// process's cpuset allows), whatever the calling thread's own affinity. The calling thread's
/// CPU count (`available_parallelism`) would refuse another CPU to a client that pinned itself.
pub fn online_cpus() -> usize {
    // SAFETY: sysconf takes a plain integer name and reads no memory of ours.
    let n = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) };
    if n > 0 {
        n as usize
    } else {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    }
}

/// A CLOCK_MONOTONIC timerfd with absolute expirations: periodic at `first + k·period`
/// ([`Timer::new`]), or one-shot at an absolute instant ([`Timer::oneshot`], re-armed with
/// [`Timer::arm_at`]), so that lateness in one period never shifts the next deadline.
pub struct Timer {
    fd: OwnedFd,
}

impl Timer {
    /// A one-shot timer, disarmed until [`Timer::arm_at`].
    pub fn oneshot() -> io::Result<Timer> {
        Timer::new(0, 0)
    }

    /// Arms the timer to expire once at `at_ns` on the monotonic clock (at once if that has
    /// passed), replacing any earlier setting and clearing unread expirations.
    pub fn arm_at(&self, at_ns: u64) -> io::Result<()> {
        // An it_value of zero would disarm: 1 ns is in the past as well.
        self.settime(at_ns.max(1), 0)
    }

    fn settime(&self, first_ns: u64, period_ns: u64) -> io::Result<()> {
        let ts = |ns: u64| libc::timespec {
            tv_sec: (ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (ns % 1_000_000_000) as libc::c_long,
        };
        let spec = libc::itimerspec {
            it_interval: ts(period_ns),
            it_value: ts(first_ns),
        };
        // SAFETY: the descriptor is valid, `spec` outlives the call, the old value is not asked.
        let r = unsafe {
            libc::timerfd_settime(
                self.fd.as_raw_fd(),
                libc::TFD_TIMER_ABSTIME,
                &spec,
                std::ptr::null_mut(),
            )
        };
        if r < 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(())
    }

    /// A periodic timer (`first_ns` 0: disarmed).
    pub fn new(first_ns: u64, period_ns: u64) -> io::Result<Timer> {
        // SAFETY: timerfd_create takes no pointers; the result is checked before use.
        let raw = unsafe { libc::timerfd_create(libc::CLOCK_MONOTONIC, libc::TFD_CLOEXEC) };
        if raw < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: `raw` is a fresh descriptor that nothing else owns.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
        let t = Timer { fd };
        if first_ns > 0 {
            t.settime(first_ns, period_ns)?;
        }
        Ok(t)
    }

    /// Expirations since the last read (≥ 1 once readable).
    pub fn expirations(&self) -> io::Result<u64> {
        let mut n = 0u64;
        // SAFETY: reads exactly 8 bytes into the u64, as timerfd requires.
        let r = unsafe {
            libc::read(
                self.fd.as_raw_fd(),
                (&mut n as *mut u64).cast(),
                std::mem::size_of::<u64>(),
            )
        };
        if r != 8 {
            return Err(io::Error::last_os_error());
        }
        Ok(n)
    }
}

/// Waits until `a` or `b` is readable, or `timeout_ms` passes (restarting after a signal);
/// returns which are readable.
pub fn poll_two(a: RawFd, b: RawFd, timeout_ms: i32) -> io::Result<[bool; 2]> {
    let mut fds = [
        libc::pollfd {
            fd: a,
            events: libc::POLLIN,
            revents: 0,
        },
        libc::pollfd {
            fd: b,
            events: libc::POLLIN,
            revents: 0,
        },
    ];
    loop {
        // SAFETY: `fds` is a valid array of two pollfd for the duration of the call.
        let r = unsafe { libc::poll(fds.as_mut_ptr(), 2, timeout_ms) };
        if r >= 0 {
            return Ok([fds[0].revents != 0, fds[1].revents != 0]);
        }
        let e = io::Error::last_os_error();
        if e.kind() != io::ErrorKind::Interrupted {
            return Err(e);
        }
    }
}

/// The driver loop's wait for a deadline: it sleeps on a timerfd armed at the deadline minus a
/// margin (`spin_ns`), waking at once for datagrams on the socket, then spins on the clock to
/// the deadline, still serving the socket. The timer wakes a sleeping thread tens to hundreds of
/// microseconds late on a virtual machine; the spin takes that lateness out of the deadline, at
/// the cost of `spin_ns` of CPU per period. `spin_ns` 0 sleeps to the deadline itself.
pub struct Pacer {
    timer: Timer,
    spin_ns: u64,
}

/// What a [`Pacer::wait_until`] saw.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Woke {
    /// The clock when the wait ended (≥ the deadline, unless stopped).
    pub now_ns: u64,
    /// The wait was cut short by `stop`.
    pub stopped: bool,
    /// How often the sleep ended (a datagram, the timer), and the clock when it first and last
    /// did (0 when it never slept): where a stall fell, for the bench's account of missed
    /// deadlines.
    pub sleep_ends: u32,
    pub first_sleep_end_ns: u64,
    pub last_sleep_end_ns: u64,
}

/// Where the time went when a loop missed a deadline, from the loop's own clock readings: each
/// instant relative to the deadline it was waiting for (ns, negative before it), which it
/// reached a period or more late. The bench's account of missed deadlines.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MissTrace {
    /// When the wait began: the end of the tick before.
    pub wait_from: i64,
    /// How often the wait's sleep ended (datagrams, the timer), and when it first and last did.
    pub sleep_ends: u32,
    pub first_sleep_end: i64,
    pub last_sleep_end: i64,
    /// When the loop ran again.
    pub woke: i64,
}

/// The part of a period in which a missed deadline's stall fell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MissPhase {
    /// The tick before ran past the deadline.
    Tick,
    /// Asleep: the sleep ended only after the deadline (the timer's wake-up, due a margin
    /// before it, came that late, or the thread was not run once woken). `woken_before` when a
    /// datagram had ended an earlier sleep of the same wait before the deadline.
    Asleep { woken_before: bool },
    /// Awake before the deadline and spinning, yet not run again until a period after it.
    Spinning,
}

impl MissTrace {
    pub fn of(deadline_ns: u64, wait_from_ns: u64, woke: &Woke) -> MissTrace {
        let rel = |t: u64| t as i64 - deadline_ns as i64;
        let ended = |t: u64| if woke.sleep_ends > 0 { rel(t) } else { 0 };
        MissTrace {
            wait_from: rel(wait_from_ns),
            sleep_ends: woke.sleep_ends,
            first_sleep_end: ended(woke.first_sleep_end_ns),
            last_sleep_end: ended(woke.last_sleep_end_ns),
            woke: rel(woke.now_ns),
        }
    }

    pub fn phase(&self) -> MissPhase {
        if self.wait_from >= 0 {
            MissPhase::Tick
        } else if self.sleep_ends > 0 && self.last_sleep_end >= 0 {
            MissPhase::Asleep {
                woken_before: self.sleep_ends > 1 && self.first_sleep_end < 0,
            }
        } else {
            MissPhase::Spinning
        }
    }
}

impl Pacer {
    pub fn new(spin_ns: u64) -> io::Result<Pacer> {
        Ok(Pacer {
            timer: Timer::oneshot()?,
            spin_ns,
        })
    }

    pub fn spin_ns(&self) -> u64 {
        self.spin_ns
    }

    /// Waits until the monotonic clock reaches `deadline_ns`, calling `serve` whenever `fd` may
    /// have data (when poll says so while sleeping, and at every turn of the spin: `serve` must
    /// read non-blockingly), and returning early when `stop()` holds (checked at least every
    /// 100 ms).
    pub fn wait_until(
        &mut self,
        deadline_ns: u64,
        fd: RawFd,
        mut serve: impl FnMut(),
        stop: impl Fn() -> bool,
    ) -> io::Result<Woke> {
        let wake = deadline_ns.saturating_sub(self.spin_ns);
        let mut woke = Woke::default();
        if monotonic_ns() < wake {
            self.timer.arm_at(wake)?;
            loop {
                if stop() {
                    woke.now_ns = monotonic_ns();
                    woke.stopped = true;
                    return Ok(woke);
                }
                // The 100 ms bound only matters if the timer broke, and for `stop`.
                let [readable, expired] = poll_two(fd, self.timer.as_raw_fd(), 100)?;
                let now = monotonic_ns();
                if woke.sleep_ends == 0 {
                    woke.first_sleep_end_ns = now;
                }
                woke.sleep_ends += 1;
                woke.last_sleep_end_ns = now;
                if readable {
                    serve();
                }
                if expired {
                    let _ = self.timer.expirations()?;
                    break;
                }
                if monotonic_ns() >= wake {
                    break;
                }
            }
        }
        loop {
            let now = monotonic_ns();
            if now >= deadline_ns {
                woke.now_ns = now;
                return Ok(woke);
            }
            serve();
            std::hint::spin_loop();
        }
    }
}

/// Waits until `fd` is readable or the monotonic clock reaches `deadline_ns`; true if readable.
/// ppoll's nanosecond timeout (an hrtimer) keeps the wait within microseconds of the deadline,
/// where SO_RCVTIMEO would round to scheduler ticks.
pub fn wait_readable(fd: std::os::fd::RawFd, deadline_ns: u64) -> io::Result<bool> {
    loop {
        let now = monotonic_ns();
        if now >= deadline_ns {
            return Ok(false);
        }
        let left = deadline_ns - now;
        let ts = libc::timespec {
            tv_sec: (left / 1_000_000_000) as libc::time_t,
            tv_nsec: (left % 1_000_000_000) as libc::c_long,
        };
        let mut pfd = libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd and a valid timespec, both outliving the call; no signal mask.
        let r = unsafe { libc::ppoll(&mut pfd, 1, &ts, std::ptr::null()) };
        if r < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        if r > 0 {
            return Ok(true);
        }
    }
}

/// Sleeps until the monotonic clock reaches `due_ns` (an absolute deadline).
pub fn sleep_until(due_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (due_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (due_ns % 1_000_000_000) as libc::c_long,
    };
    // Restarted after a signal: the deadline is absolute, so a restart does not lengthen it.
    // SAFETY: a valid timespec; no remaining-time output is needed with TIMER_ABSTIME.
    while unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    } == libc::EINTR
    {}
}

static STOP: AtomicBool = AtomicBool::new(false);

extern "C" fn on_signal(_: libc::c_int) {
    // Only an atomic store: async-signal-safe.
    STOP.store(true, Ordering::SeqCst);
}

/// Makes SIGINT and SIGTERM set the returned flag instead of killing the process, so that the
/// driver can zero the torque before it exits.
pub fn stop_on_signals() -> &'static AtomicBool {
    // SAFETY: `on_signal` only stores to an atomic, which is async-signal-safe.
    unsafe {
        libc::signal(libc::SIGINT, on_signal as *const () as libc::sighandler_t);
        libc::signal(libc::SIGTERM, on_signal as *const () as libc::sighandler_t);
    }
    &STOP
}

impl AsRawFd for Timer {
    fn as_raw_fd(&self) -> RawFd {
        self.fd.as_raw_fd()
    }
}

/// A TUN device (a layer-3 network interface whose packets this process reads and writes) named
/// `name`, created for as long as the returned file is open. For the network test's wire
/// (tests/network.rs), which joins two network namespaces through a pair of them, since the
/// machines it runs on may have no netem to impair a link with.
pub fn open_tun(name: &str) -> io::Result<std::fs::File> {
    // struct ifreq as TUNSETIFF reads it: the name, then the flags in the union's first bytes.
    #[repr(C)]
    struct IfReq {
        name: [libc::c_char; libc::IFNAMSIZ],
        flags: libc::c_short,
        _pad: [u8; 22],
    }
    if name.is_empty() || name.len() >= libc::IFNAMSIZ || name.contains('\0') {
        return Err(io::Error::new(
            io::ErrorKind::InvalidInput,
            format!("TUN name {name:?}: 1 to 15 bytes"),
        ));
    }
    let file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .open("/dev/net/tun")?;
    let mut req = IfReq {
        name: [0; libc::IFNAMSIZ],
        flags: (libc::IFF_TUN | libc::IFF_NO_PI) as libc::c_short,
        _pad: [0; 22],
    };
    for (d, s) in req.name.iter_mut().zip(name.bytes()) {
        *d = s as libc::c_char;
    }
    // SAFETY: TUNSETIFF reads (and writes back the name into) one struct ifreq, which `req` is in
    // layout (40 bytes, the name then the flags), valid and exclusively borrowed for the call;
    // the fd is the open /dev/net/tun.
    let r = unsafe { libc::ioctl(file.as_raw_fd(), libc::TUNSETIFF, &mut req as *mut IfReq) };
    if r != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(file)
}

/// Moves the calling thread (only it) into the network namespace at `path` (for example
/// `/var/run/netns/NAME`, made by `ip netns add NAME`): the sockets it creates from then on are
/// that namespace's. For the network test, which runs a driver in a namespace of its own.
pub fn enter_netns(path: &std::path::Path) -> io::Result<()> {
    let ns = std::fs::File::open(path)?;
    // SAFETY: setns takes an open namespace fd, which `ns` holds for the call, and a flag; it
    // changes only the calling thread's namespace.
    if unsafe { libc::setns(ns.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
        return Err(io::Error::last_os_error());
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const D: u64 = 10_000_000;

    fn woke(ends: &[u64], now_ns: u64) -> Woke {
        Woke {
            now_ns,
            stopped: false,
            sleep_ends: ends.len() as u32,
            first_sleep_end_ns: ends.first().copied().unwrap_or(0),
            last_sleep_end_ns: ends.last().copied().unwrap_or(0),
        }
    }

    #[test]
    fn a_missed_deadline_is_put_where_its_stall_fell() {
        let phase = |from: u64, ends: &[u64], now: u64| MissTrace::of(D, from, &woke(ends, now));
        let late = D + 1_200_000;
        assert_eq!(phase(D + 5_000, &[], late).phase(), MissPhase::Tick);
        let slept = phase(D - 900_000, &[late - 100], late);
        assert_eq!(
            slept.phase(),
            MissPhase::Asleep {
                woken_before: false
            }
        );
        assert_eq!(
            (slept.wait_from, slept.last_sleep_end),
            (-900_000, 1_199_900)
        );
        assert_eq!(
            phase(D - 900_000, &[D - 850_000, late - 100], late).phase(),
            MissPhase::Asleep { woken_before: true }
        );
        // Awake before the deadline (the timer's wake-up in time, or no sleep at all because
        // the wait began inside the margin), then not run.
        assert_eq!(
            phase(D - 900_000, &[D - 850_000, D - 250_000], late).phase(),
            MissPhase::Spinning
        );
        assert_eq!(phase(D - 100_000, &[], late).phase(), MissPhase::Spinning);
    }

    #[test]
    fn a_wait_says_when_its_sleep_ended() {
        let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        let mut pacer = Pacer::new(200_000).unwrap();
        let start = monotonic_ns();
        let deadline = start + 2_000_000;
        let w = pacer
            .wait_until(deadline, sock.as_raw_fd(), || {}, || false)
            .unwrap();
        assert!(w.now_ns >= deadline && !w.stopped);
        assert!(w.sleep_ends >= 1, "{w:?}");
        assert!(start < w.first_sleep_end_ns && w.first_sleep_end_ns <= w.last_sleep_end_ns);
        assert!(w.last_sleep_end_ns >= deadline - 200_000 && w.last_sleep_end_ns <= w.now_ns);
        // Inside the margin already: no sleep, only the spin.
        let w = pacer
            .wait_until(monotonic_ns() + 50_000, sock.as_raw_fd(), || {}, || false)
            .unwrap();
        assert_eq!(w.sleep_ends, 0);
    }
}
