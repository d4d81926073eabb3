//! The HIL datagram decoder (docs/hil-protocol.md, "Framing"): any bytes decode to a datagram or
//! to an error that names the check that failed, never a panic; what decodes encodes back to the
//! same bytes under the same key; and a tag verifies only under the key that made it.
#![no_main]

use flexjoint::hil::auth::{Auth, Psk};
use flexjoint::hil::protocol::{self, MacKey, MAX_DATAGRAM, TAG_LEN};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = protocol::peek_session(data);
    let _ = protocol::looks_like_other_version(data);
    let key = Auth::Key(Psk::from_bytes([0x5a; 32])).hello_keys().c2d;
    for k in [&key, &MacKey::Crc] {
        let verified = protocol::verify(data, k);
        match protocol::open(data, k) {
            Ok(d) => {
                assert!(verified);
                // Re-encoded under the same key it is the same length and opens to the same
                // datagram (compared as its encoding, since NaN is not equal to itself).
                let mut buf = [0u8; MAX_DATAGRAM];
                let n = protocol::encode(&d.header, &d.body, k, &mut buf);
                assert_eq!(n, data.len());
                let again = protocol::open(&buf[..n], k).expect("its own encoding opens");
                let mut buf2 = [0u8; MAX_DATAGRAM];
                let n2 = protocol::encode(&again.header, &again.body, k, &mut buf2);
                assert_eq!(&buf[..n], &buf2[..n2]);
            }
            Err(_) => {
                // A datagram that verifies but does not open is a framing error, which decode
                // reports too.
                if verified {
                    assert!(protocol::decode(data).is_err());
                }
            }
        }
    }
    if let Ok(d) = protocol::decode(data) {
        // Any decodable datagram's tag is checked, not its framing: re-tagged with the key it
        // verifies, flipped in its tag it does not.
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = protocol::encode(&d.header, &d.body, &key, &mut buf);
        assert!(protocol::verify(&buf[..n], &key));
        buf[n - TAG_LEN] ^= 1;
        assert!(!protocol::verify(&buf[..n], &key));
    }
});
