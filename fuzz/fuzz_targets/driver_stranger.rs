//! The driver's whole receive path, from a stranger without the key: whatever datagrams arrive,
//! from whatever address, between ticks, nothing but counters moves and nothing is answered
//! (docs/hil-protocol.md, "The receiver's checks": forged datagrams die at the tag).
#![no_main]

use arbitrary::Arbitrary;
use flexjoint::hil::driver::DriverStepper;
use flexjoint::hil::protocol::DriverState;
use flexjoint_fuzz::{driver_config, sim_robot, Peer};
use libfuzzer_sys::fuzz_target;

#[derive(Arbitrary, Debug)]
struct Datagram {
    from_second: bool,
    tick_after: bool,
    bytes: Vec<u8>,
}

fuzz_target!(|input: Vec<Datagram>| {
    let mut d = DriverStepper::new(driver_config(), sim_robot()).expect("a driver");
    let peers = [Peer::new(), Peer::new()];
    for g in input.iter().take(64) {
        let p = &peers[usize::from(g.from_second)];
        d.receive(&g.bytes, p.addr());
        if g.tick_after {
            d.tick(&[]);
        }
    }
    d.tick(&[]);
    let s = d.snapshot();
    assert_eq!(s.state, DriverState::Idle);
    assert_eq!(s.session, None);
    assert_eq!(s.torque, [0.0; 2]);
    assert_eq!((s.counters.sessions, s.counters.applied), (0, 0));
    for p in &peers {
        assert_eq!(p.heard(), 0, "a stranger was answered");
    }
    d.stop();
});
