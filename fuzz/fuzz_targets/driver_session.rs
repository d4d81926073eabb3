//! The driver's session state machine, reached by a fuzzer that holds the key and signs what it
//! sends: handshakes with right, stale and wrong cookies, every request kind with any sequence
//! number, tick and values, replays from the client's and another address, operator commands,
//! ticks, and silences that outlast the watchdog and the lease. After every step the driver's safety rules hold (docs/hil-protocol.md):
//! the torque is finite and within its limit, zero unless armed; armed only with a session and no
//! e-stop; a stranger's address is never answered but with a Challenge.
#![no_main]

use arbitrary::Arbitrary;
use flexjoint::hil::driver::{DriverConfig, DriverStepper, Operator};
use flexjoint::hil::protocol::{Body, DriverState, Kind, Limits};
use flexjoint_fuzz::{driver_config, key, sim_robot, Client, Peer};
use libfuzzer_sys::fuzz_target;
use std::time::Duration;

#[derive(Arbitrary, Debug)]
enum Seq {
    Next,
    Same,
    Any(u32),
}

#[derive(Arbitrary, Debug)]
enum Tick {
    Newest,
    Ahead(u8),
    Behind(u8),
    Any(u64),
}

#[derive(Arbitrary, Debug)]
enum Op {
    /// The whole handshake as a key holder makes it (Hello, the Challenge's cookie back, the
    /// Welcome, a first datagram in the session), so that the fuzzer starts from a session.
    Connect,
    /// A Hello: a fresh nonce or the last one; no cookie, the Challenge's, or a damaged one.
    Hello { fresh: bool, cookie: u8 },
    /// A request of kind `kind` (any kind the protocol has) in the session offered or held.
    Request {
        kind: u8,
        seq: Seq,
        tick: Tick,
        u: [f64; 2],
        f_ext: [f64; 2],
    },
    /// A datagram sent before, again, from the client's or the other address.
    Replay { index: u8, from_other: bool },
    /// Ticks of the driver's loop.
    Tick(u8),
    /// The operator at the driver.
    Operator(u8),
    /// Silence, then a tick: past the watchdog only ([`SHORT_LAPSE`], the armed robot's
    /// watchdog fault) or past the lease too ([`LAPSE`], the silent session's end).
    Lapse { past_lease: bool },
    /// Any bytes, from the client's or the other address.
    Raw { from_other: bool, bytes: Vec<u8> },
}

fn body(kind: u8, tick: u64, u: [f64; 2], f_ext: [f64; 2], cl: &Client) -> Body {
    match Kind::from_u8(kind % 16) {
        // The delay asked for from the tick's low byte: within the driver's budget and beyond.
        Some(Kind::Arm) => Body::Arm {
            delay: (tick % 16) as u16,
            rtt_us: 0,
        },
        Some(Kind::Disarm) => Body::Disarm,
        Some(Kind::EStop) => Body::EStop,
        Some(Kind::Release) => Body::Release,
        Some(Kind::StatusRequest) => Body::StatusRequest,
        Some(Kind::Ping) => Body::Ping,
        Some(Kind::Bye) => Body::Bye,
        Some(Kind::Hello) => Body::Hello {
            nonce: cl.nonce,
            cookie: cl.cookie,
        },
        // Driver-to-client kinds from a client.
        Some(Kind::Pong) => Body::Pong,
        Some(Kind::Challenge) => Body::Challenge {
            client_nonce: cl.nonce,
            cookie: cl.cookie,
        },
        _ => Body::Command {
            for_tick: tick,
            u,
            f_ext,
        },
    }
}

/// The watchdog and the lease of this target's driver, short enough for an input to outlast
/// them ([`Op::Lapse`]) and long enough that an input's own steps (about a millisecond) do not.
const WATCHDOG: Duration = Duration::from_millis(10);
const LEASE: Duration = Duration::from_millis(20);
const SHORT_LAPSE: Duration = Duration::from_millis(14);
const LAPSE: Duration = Duration::from_millis(25);

fuzz_target!(|ops: Vec<Op>| {
    let cfg = DriverConfig {
        watchdog: WATCHDOG,
        lease: LEASE,
        // Delays up to 4 periods: (4 + 1) ms stays within the 10 ms watchdog, as the driver
        // requires of its budget.
        max_delay: 4,
        ..driver_config()
    };
    let mut d = DriverStepper::new(cfg, sim_robot()).expect("a driver");
    let (me, other) = (Peer::new(), Peer::new());
    let mut cl = Client::new(key());
    let mut sent: Vec<Vec<u8>> = Vec::new();
    let limits = Limits::default();
    let mut lapses = 0;
    for op in ops.iter().take(96) {
        let mut from_other = false;
        let bytes = match op {
            Op::Connect => {
                let hello = cl.hello(true, [0; 16]);
                d.receive(&hello, me.addr());
                cl.hear(&me.take());
                let again = cl.hello(false, cl.cookie);
                d.receive(&again, me.addr());
                cl.hear(&me.take());
                cl.request(Body::StatusRequest, None)
            }
            Op::Hello { fresh, cookie } => {
                let c = match cookie % 3 {
                    0 => [0; 16],
                    1 => cl.cookie,
                    _ => {
                        let mut c = cl.cookie;
                        c[usize::from(cookie % 16)] ^= 1 << (cookie % 8);
                        c
                    }
                };
                Some(cl.hello(*fresh, c))
            }
            Op::Request {
                kind,
                seq,
                tick,
                u,
                f_ext,
            } => {
                let t = match tick {
                    Tick::Newest => cl.tick,
                    Tick::Ahead(n) => cl.tick + u64::from(*n),
                    Tick::Behind(n) => cl.tick.saturating_sub(u64::from(*n)),
                    Tick::Any(t) => *t,
                };
                let s = match seq {
                    Seq::Next => None,
                    Seq::Same => Some(cl.seq),
                    Seq::Any(s) => Some(*s),
                };
                let b = body(*kind, t, *u, *f_ext, &cl);
                cl.request(b, s)
            }
            Op::Replay {
                index,
                from_other: o,
            } => {
                from_other = *o;
                (!sent.is_empty()).then(|| sent[usize::from(*index) % sent.len()].clone())
            }
            Op::Tick(n) => {
                for _ in 0..(n % 8) + 1 {
                    d.tick(&[]);
                }
                None
            }
            Op::Lapse { past_lease } => {
                // Two at most: a silence costs its length, and the fuzzer's time is better
                // spent on the datagrams around it.
                if lapses < 2 {
                    lapses += 1;
                    std::thread::sleep(if *past_lease { LAPSE } else { SHORT_LAPSE });
                }
                d.tick(&[]);
                None
            }
            Op::Operator(c) => {
                let c = match c % 3 {
                    0 => Operator::EStop,
                    1 => Operator::Release,
                    _ => Operator::Close,
                };
                d.tick(&[c]);
                None
            }
            Op::Raw {
                from_other: o,
                bytes,
            } => {
                from_other = *o;
                Some(bytes.clone())
            }
        };
        if let Some(b) = bytes {
            let p = if from_other { &other } else { &me };
            d.receive(&b, p.addr());
            if sent.len() < 256 {
                sent.push(b);
            }
        }
        cl.hear(&me.take());
        // The other address hears at most Challenges (a replayed Hello's answer, the same in
        // every state), never a session's datagram or a Busy.
        let mut stranger = Client::new(key());
        for g in stranger.hear(&other.take()) {
            assert!(
                matches!(g.body, Body::Challenge { .. }),
                "the other address heard {:?}",
                g.body
            );
        }

        let s = d.snapshot();
        for i in 0..2 {
            assert!(s.torque[i].is_finite(), "torque {:?}", s.torque);
            assert!(
                s.torque[i].abs() <= limits.u_max[i],
                "torque {:?}",
                s.torque
            );
        }
        if s.state != DriverState::Armed {
            assert_eq!(s.torque, [0.0; 2], "torque while {:?}", s.state);
        } else {
            assert!(s.session.is_some(), "armed without a session");
            assert_eq!(s.estop, 0, "armed under an e-stop");
        }
    }
    d.stop();
});
