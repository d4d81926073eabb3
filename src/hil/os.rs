//! The operating-system calls of the HIL link, and hil's only `unsafe` code: the monotonic clock,
//! the driver's periodic timer, waits on sockets with nanosecond deadlines, real-time scheduling,
//! and the signals that stop the driver. Each is a small safe function; the rest of hil calls
//! these and never libc directly.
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

/// A periodic CLOCK_MONOTONIC timerfd with absolute expirations at `first + k·period`, so that
/// lateness in one period never shifts the next deadline.
pub struct Timer {
    fd: OwnedFd,
}

impl Timer {
    pub fn new(first_ns: u64, period_ns: u64) -> io::Result<Timer> {
        // SAFETY: timerfd_create takes no pointers; the result is checked before use.
        let raw = unsafe { libc::timerfd_create(libc::CLOCK_MONOTONIC, libc::TFD_CLOEXEC) };
        if raw < 0 {
            return Err(io::Error::last_os_error());
        }
        // SAFETY: `raw` is a fresh descriptor that nothing else owns.
        let fd = unsafe { OwnedFd::from_raw_fd(raw) };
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
                fd.as_raw_fd(),
                libc::TFD_TIMER_ABSTIME,
                &spec,
                std::ptr::null_mut(),
            )
        };
        if r < 0 {
            return Err(io::Error::last_os_error());
        }
        Ok(Timer { fd })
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
