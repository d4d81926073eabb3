//! The bytes of a datagram: encoding, the tag, and decoding that never panics and never
//! allocates (the layout is in docs/hil-protocol.md, "Framing").

use super::*;

/// Why bytes are not a datagram.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DecodeError {
    TooShort(usize),
    TooLong(usize),
    BadMagic,
    BadChecksum,
    /// Intact framing, another version: counted apart, because it means a mismatched peer rather
    /// than a damaged datagram.
    BadVersion(u8),
    UnknownKind(u8),
    BadLength {
        kind: u8,
        len: usize,
    },
    /// A state or fault byte out of range.
    BadField(&'static str),
    /// The tag does not verify with the key given.
    BadTag,
}

impl DecodeError {
    /// True when the bytes were damaged (as opposed to a well-formed datagram of another version).
    pub fn is_corrupt(&self) -> bool {
        !matches!(self, DecodeError::BadVersion(_))
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DecodeError::TooShort(n) => write!(f, "datagram too short ({n} bytes)"),
            DecodeError::TooLong(n) => write!(f, "datagram too long ({n} bytes)"),
            DecodeError::BadMagic => f.write_str("bad magic"),
            DecodeError::BadChecksum => f.write_str("bad checksum"),
            DecodeError::BadVersion(v) => write!(f, "protocol version {v}, expected {VERSION}"),
            DecodeError::UnknownKind(k) => write!(f, "unknown kind {k}"),
            DecodeError::BadLength { kind, len } => {
                write!(f, "kind {kind} with a {len}-byte payload")
            }
            DecodeError::BadField(name) => write!(f, "field {name} out of range"),
            DecodeError::BadTag => f.write_str("authentication tag does not verify"),
        }
    }
}

impl std::error::Error for DecodeError {}

/// CRC-32 (IEEE 802.3, reflected, polynomial 0xEDB88320, as zlib) of `bytes`: the tag of an
/// insecure link ([`MacKey::Crc`]).
pub fn checksum(bytes: &[u8]) -> u32 {
    crc32fast::hash(bytes)
}

struct Writer<'a> {
    buf: &'a mut [u8; MAX_DATAGRAM],
    at: usize,
}

impl Writer<'_> {
    fn bytes(&mut self, b: &[u8]) {
        self.buf[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
    fn u8(&mut self, v: u8) {
        self.bytes(&[v]);
    }
    fn u16(&mut self, v: u16) {
        self.bytes(&v.to_le_bytes());
    }
    fn u32(&mut self, v: u32) {
        self.bytes(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.bytes(&v.to_le_bytes());
    }
    fn f64s(&mut self, v: &[f64]) {
        for x in v {
            self.bytes(&x.to_le_bytes());
        }
    }
    fn host(&mut self, h: &HostInfo) {
        let flags = u16::from(h.realtime) | u16::from(h.memory_locked) << 1;
        self.u16(flags);
        self.u16(h.cpu.unwrap_or(u16::MAX));
        self.u32(h.spin_ns);
    }
}

/// Encodes into `buf`, tagged with `key`, and returns the datagram's length.
pub fn encode(header: &Header, body: &Body, key: &MacKey, buf: &mut [u8; MAX_DATAGRAM]) -> usize {
    let kind = body.kind();
    let mut w = Writer { buf, at: 0 };
    w.bytes(&MAGIC);
    w.u8(VERSION);
    w.u8(kind as u8);
    w.u16(kind.payload_len() as u16);
    w.u32(header.session);
    w.u32(header.seq);
    w.u64(header.send_ns);
    w.u64(header.echo_ns);
    match body {
        Body::Hello { nonce, cookie } => {
            w.bytes(nonce);
            w.bytes(cookie);
        }
        Body::Challenge {
            client_nonce,
            cookie,
        } => {
            w.bytes(client_nonce);
            w.bytes(cookie);
        }
        Body::Welcome {
            client_nonce,
            driver_nonce,
            period_ns,
            watchdog_ns,
            lease_ms,
            limits,
            state,
            fault,
            capabilities,
            max_delay,
            host,
        } => {
            w.bytes(client_nonce);
            w.bytes(driver_nonce);
            w.u32(*period_ns);
            w.u32(*watchdog_ns);
            w.u32(*lease_ms);
            w.f64s(&limits.u_max);
            w.f64s(&limits.du_max);
            w.f64s(&limits.deflection_max);
            w.f64s(&limits.f_ext_max);
            w.u8(*state as u8);
            w.u8(*fault as u8);
            w.u16(*capabilities);
            w.u16(*max_delay);
            w.u16(0);
            w.host(host);
        }
        Body::Arm { delay, rtt_us } => {
            w.u16(*delay);
            w.u16(0);
            w.u32(*rtt_us);
        }
        Body::Disarm
        | Body::EStop
        | Body::Release
        | Body::StatusRequest
        | Body::Ping
        | Body::Pong
        | Body::Bye => {}
        Body::Command { for_tick, u, f_ext } => {
            w.u64(*for_tick);
            w.f64s(u);
            w.f64s(f_ext);
        }
        Body::Measurement(m) => {
            w.u64(m.tick);
            w.u64(m.sample_ns);
            w.u32(m.applied_seq);
            w.u8(m.state as u8);
            w.u8(m.fault as u8);
            w.u16(m.flags);
            w.u32(m.held);
            w.u32(m.missed);
            w.u16(m.delay);
            w.u16(0);
            w.u32(m.commands.received);
            w.u32(m.commands.applied);
            w.u32(m.commands.late);
            w.u32(m.commands.rejected);
            for v in [
                m.theta,
                m.dtheta,
                m.theta_m,
                m.dtheta_m,
                m.force,
                m.p,
                m.u_applied,
            ] {
                w.f64s(&v);
            }
        }
        Body::Status(s) => {
            w.u8(s.state as u8);
            w.u8(s.fault as u8);
            w.u8(s.estop);
            w.u8(s.delay);
            w.host(&s.host);
            for c in s.counters.to_array() {
                w.u64(c);
            }
        }
        Body::Refused {
            request,
            reason,
            nonce,
        } => {
            w.u8(*request);
            w.u8(*reason as u8);
            w.bytes(nonce);
        }
    }
    debug_assert_eq!(w.at, HEADER_LEN + kind.payload_len());
    let tag = key.tag(&w.buf[..w.at]);
    w.bytes(&tag);
    w.at
}

/// The session id of a datagram of plausible length (what selects the key to verify it with);
/// None when the length is out of bounds.
pub fn peek_session(bytes: &[u8]) -> Option<u32> {
    if !(MIN_DATAGRAM..=MAX_DATAGRAM).contains(&bytes.len()) {
        return None;
    }
    Some(u32::from_le_bytes([
        bytes[8], bytes[9], bytes[10], bytes[11],
    ]))
}

/// Whether the datagram's tag verifies with `key` (constant time); false for a length out of
/// bounds.
pub fn verify(bytes: &[u8], key: &MacKey) -> bool {
    if !(MIN_DATAGRAM..=MAX_DATAGRAM).contains(&bytes.len()) {
        return false;
    }
    let (data, tag) = bytes.split_at(bytes.len() - TAG_LEN);
    key.verify(data, tag)
}

/// Whether bytes that failed authentication look like another version's datagram (counted apart:
/// a mismatched peer rather than a forgery). Nothing else in them is read.
pub fn looks_like_other_version(bytes: &[u8]) -> bool {
    bytes.len() >= 5 && bytes[..4] == MAGIC && bytes[4] != VERSION
}

/// Verifies the tag with `key`, then decodes: what a receiver does with a datagram.
pub fn open(bytes: &[u8], key: &MacKey) -> Result<Datagram, DecodeError> {
    if bytes.len() < MIN_DATAGRAM {
        return Err(DecodeError::TooShort(bytes.len()));
    }
    if bytes.len() > MAX_DATAGRAM {
        return Err(DecodeError::TooLong(bytes.len()));
    }
    if !verify(bytes, key) {
        return Err(DecodeError::BadTag);
    }
    decode(bytes)
}

struct Reader<'a> {
    b: &'a [u8],
    at: usize,
}

impl Reader<'_> {
    // Lengths are checked against the kind before any read, so these slices are in bounds.
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut out = [0u8; N];
        out.copy_from_slice(&self.b[self.at..self.at + N]);
        self.at += N;
        out
    }
    fn u8(&mut self) -> u8 {
        self.take::<1>()[0]
    }
    fn u16(&mut self) -> u16 {
        u16::from_le_bytes(self.take())
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
    fn f64(&mut self) -> f64 {
        f64::from_le_bytes(self.take())
    }
    fn f2(&mut self) -> [f64; 2] {
        [self.f64(), self.f64()]
    }
    fn state(&mut self) -> Result<DriverState, DecodeError> {
        DriverState::from_u8(self.u8()).ok_or(DecodeError::BadField("state"))
    }
    fn fault(&mut self) -> Result<Fault, DecodeError> {
        Fault::from_u8(self.u8()).ok_or(DecodeError::BadField("fault"))
    }
    fn host(&mut self) -> HostInfo {
        let flags = self.u16();
        let cpu = self.u16();
        HostInfo {
            realtime: flags & 1 != 0,
            memory_locked: flags & 2 != 0,
            cpu: (cpu != u16::MAX).then_some(cpu),
            spin_ns: self.u32(),
        }
    }
}

/// Decodes one datagram without looking at its tag (a receiver calls [`verify`] or [`open`]
/// first). Checks, in order: length bounds, magic, version, kind, payload length, enumerated
/// fields. Floating-point values are returned as sent (possibly non-finite): whether a value may
/// be applied is the receiver's decision.
pub fn decode(bytes: &[u8]) -> Result<Datagram, DecodeError> {
    let n = bytes.len();
    if n < MIN_DATAGRAM {
        return Err(DecodeError::TooShort(n));
    }
    if n > MAX_DATAGRAM {
        return Err(DecodeError::TooLong(n));
    }
    if bytes[..4] != MAGIC {
        return Err(DecodeError::BadMagic);
    }
    let data = &bytes[..n - TRAILER_LEN];
    if data[4] != VERSION {
        return Err(DecodeError::BadVersion(data[4]));
    }
    let kind = Kind::from_u8(data[5]).ok_or(DecodeError::UnknownKind(data[5]))?;
    let declared = u16::from_le_bytes([data[6], data[7]]) as usize;
    let payload = data.len() - HEADER_LEN;
    if declared != kind.payload_len() || payload != declared {
        return Err(DecodeError::BadLength {
            kind: kind as u8,
            len: payload,
        });
    }
    let mut r = Reader { b: data, at: 8 };
    let header = Header {
        session: r.u32(),
        seq: r.u32(),
        send_ns: r.u64(),
        echo_ns: r.u64(),
    };
    let body = match kind {
        Kind::Hello => Body::Hello {
            nonce: r.take(),
            cookie: r.take(),
        },
        Kind::Challenge => Body::Challenge {
            client_nonce: r.take(),
            cookie: r.take(),
        },
        Kind::Welcome => Body::Welcome {
            client_nonce: r.take(),
            driver_nonce: r.take(),
            period_ns: r.u32(),
            watchdog_ns: r.u32(),
            lease_ms: r.u32(),
            limits: Limits {
                u_max: r.f2(),
                du_max: r.f2(),
                deflection_max: r.f2(),
                f_ext_max: r.f2(),
            },
            state: r.state()?,
            fault: r.fault()?,
            capabilities: r.u16(),
            max_delay: {
                let d = r.u16();
                let _reserved = r.u16();
                d
            },
            host: r.host(),
        },
        Kind::Arm => {
            let delay = r.u16();
            let _reserved = r.u16();
            Body::Arm {
                delay,
                rtt_us: r.u32(),
            }
        }
        Kind::Disarm => Body::Disarm,
        Kind::EStop => Body::EStop,
        Kind::Release => Body::Release,
        Kind::StatusRequest => Body::StatusRequest,
        Kind::Ping => Body::Ping,
        Kind::Pong => Body::Pong,
        Kind::Bye => Body::Bye,
        Kind::Command => Body::Command {
            for_tick: r.u64(),
            u: r.f2(),
            f_ext: r.f2(),
        },
        Kind::Measurement => {
            let tick = r.u64();
            let sample_ns = r.u64();
            let applied_seq = r.u32();
            let state = r.state()?;
            let fault = r.fault()?;
            let flags = r.u16();
            let held = r.u32();
            let missed = r.u32();
            let delay = r.u16();
            let _reserved = r.u16();
            let commands = CommandTally {
                received: r.u32(),
                applied: r.u32(),
                late: r.u32(),
                rejected: r.u32(),
            };
            Body::Measurement(Measurement {
                tick,
                sample_ns,
                applied_seq,
                state,
                fault,
                flags,
                held,
                missed,
                delay,
                commands,
                theta: r.f2(),
                dtheta: r.f2(),
                theta_m: r.f2(),
                dtheta_m: r.f2(),
                force: r.f2(),
                p: r.f2(),
                u_applied: r.f2(),
            })
        }
        Kind::Status => {
            let state = r.state()?;
            let fault = r.fault()?;
            let estop = r.u8();
            let delay = r.u8();
            let host = r.host();
            let counters = Counters::from_array(std::array::from_fn(|_| r.u64()));
            Body::Status(DriverStatus {
                state,
                fault,
                estop,
                delay,
                host,
                counters,
            })
        }
        Kind::Refused => Body::Refused {
            request: r.u8(),
            reason: r.fault()?,
            nonce: r.take(),
        },
    };
    Ok(Datagram { header, body })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::hil::auth::{Auth, Psk};

    fn keys() -> (MacKey, MacKey) {
        let k = Auth::Key(Psk::from_bytes([3; 32])).session_keys(&[1; 16], &[2; 16], 7);
        (k.c2d, k.d2c)
    }

    fn roundtrip(body: Body) {
        let h = Header {
            session: 7,
            seq: 42,
            send_ns: 123,
            echo_ns: 456,
        };
        let (key, other) = keys();
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = encode(&h, &body, &key, &mut buf);
        assert_eq!(peek_session(&buf[..n]), Some(7));
        let d = open(&buf[..n], &key).unwrap();
        assert_eq!(d.header, h);
        assert_eq!(d.body, body);
        assert_eq!(open(&buf[..n], &other), Err(DecodeError::BadTag));
        for i in 0..n {
            for bit in 0..8 {
                let mut b = buf;
                b[i] ^= 1 << bit;
                assert!(
                    open(&b[..n], &key).is_err(),
                    "flip at byte {i} bit {bit} passed"
                );
            }
        }
        // The insecure link's CRC catches every single-bit flip too.
        let n = encode(&h, &body, &MacKey::Crc, &mut buf);
        assert_eq!(open(&buf[..n], &MacKey::Crc).unwrap().body, body);
        for i in 0..n {
            let mut b = buf;
            b[i] ^= 0x10;
            assert!(
                open(&b[..n], &MacKey::Crc).is_err(),
                "flip at byte {i} passed"
            );
        }
    }

    #[test]
    fn every_kind_roundtrips_and_detects_single_bit_flips() {
        roundtrip(Body::Hello {
            nonce: [9; 16],
            cookie: [0; 16],
        });
        roundtrip(Body::Challenge {
            client_nonce: [9; 16],
            cookie: [3; 16],
        });
        roundtrip(Body::Welcome {
            client_nonce: [9; 16],
            driver_nonce: [4; 16],
            period_ns: 1_000_000,
            watchdog_ns: 50_000_000,
            lease_ms: 2000,
            limits: Limits::default(),
            state: DriverState::Ready,
            fault: Fault::None,
            capabilities: capabilities::VIRTUAL_PUSH,
            max_delay: 10,
            host: HostInfo {
                realtime: true,
                memory_locked: true,
                cpu: Some(1),
                spin_ns: 150_000,
            },
        });
        roundtrip(Body::Arm {
            delay: 6,
            rtt_us: 4321,
        });
        roundtrip(Body::Bye);
        roundtrip(Body::Command {
            for_tick: 77,
            u: [0.5, -0.25],
            f_ext: [3.0, 0.0],
        });
        roundtrip(Body::Measurement(Measurement {
            tick: 5,
            theta: [0.1, 1.5],
            state: DriverState::Armed,
            fault: Fault::Watchdog,
            flags: flags::HELD,
            held: 3,
            missed: 1,
            delay: 6,
            commands: CommandTally {
                received: 9,
                applied: 5,
                late: 1,
                rejected: 1,
            },
            ..Default::default()
        }));
        roundtrip(Body::Status(DriverStatus {
            state: DriverState::Faulted,
            fault: Fault::Deflection,
            estop: estop::OPERATOR,
            delay: 3,
            host: HostInfo::default(),
            counters: Counters {
                late: 3,
                queued: 4,
                ticks: 1000,
                expired: 2,
                ..Default::default()
            },
        }));
        roundtrip(Body::Refused {
            request: Kind::Hello as u8,
            reason: Fault::Busy,
            nonce: [5; 16],
        });
    }

    #[test]
    fn the_longest_datagram_fits() {
        let longest = [
            Kind::Welcome,
            Kind::Measurement,
            Kind::Status,
            Kind::Command,
            Kind::Refused,
        ]
        .iter()
        .map(|k| MIN_DATAGRAM + k.payload_len())
        .max()
        .unwrap();
        assert!(longest <= MAX_DATAGRAM, "{longest}");
    }

    #[test]
    fn seq_window_tells_duplicates_from_reordered() {
        let mut w = SeqWindow::default();
        assert_eq!(w.classify(1), SeqClass::New);
        assert_eq!(w.classify(3), SeqClass::New);
        assert_eq!(w.classify(3), SeqClass::Duplicate);
        assert_eq!(w.classify(2), SeqClass::Reordered);
        assert_eq!(w.classify(2), SeqClass::Duplicate);
        assert_eq!(w.classify(0), SeqClass::Duplicate);
        assert_eq!(w.classify(200), SeqClass::New);
        assert_eq!(w.classify(100), SeqClass::Stale);
        assert_eq!(w.classify(137), SeqClass::Reordered);
    }
}
