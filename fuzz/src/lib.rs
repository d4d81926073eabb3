//! What the fuzz targets share: a driver to feed by hand, peers that listen for its answers, a key
//! holder that follows the handshake, and a master for each FMI version over the C ABI.

use flexjoint::hil::auth::{Auth, KeyPair, Psk};
use flexjoint::hil::driver::DriverConfig;
use flexjoint::hil::protocol::{self, Body, Cookie, Datagram, Header, Nonce, MAX_DATAGRAM};
use flexjoint::hil::sim::SimRobot;
use flexjoint::plant::{PlantParams, ReferencePlant};
use std::net::{SocketAddr, UdpSocket};
use std::time::Duration;

pub mod master;

/// The key every driver target runs with; only `driver_session` signs with it.
pub fn key() -> Auth {
    Auth::Key(Psk::from_bytes([0x5a; 32]))
}

/// A driver as `flexjoint driver --sim` makes one, on loopback, without real-time scheduling, with
/// a watchdog and lease longer than any input's wall time so that what happens is the input's.
pub fn driver_config() -> DriverConfig {
    DriverConfig {
        bind: SocketAddr::from(([127, 0, 0, 1], 0)),
        watchdog: Duration::from_secs(4),
        lease: Duration::from_secs(60),
        auth: key(),
        realtime: false,
        spin: Duration::ZERO,
        lock_memory: false,
        record_applied: 0,
        ..DriverConfig::default()
    }
}

/// The simulated robot on the exact reference plant (cheaper than Rapier per tick).
pub fn sim_robot() -> SimRobot<ReferencePlant> {
    SimRobot::new(ReferencePlant::new(PlantParams::default()).expect("default plant"))
}

/// An address the driver answers to, and what it heard.
pub struct Peer {
    sock: UdpSocket,
}

impl Default for Peer {
    fn default() -> Self {
        Self::new()
    }
}

impl Peer {
    pub fn new() -> Peer {
        let sock = UdpSocket::bind("127.0.0.1:0").expect("a loopback socket");
        sock.set_nonblocking(true).expect("non-blocking");
        Peer { sock }
    }
    pub fn addr(&self) -> SocketAddr {
        self.sock.local_addr().expect("bound")
    }
    /// Every datagram waiting, as bytes.
    pub fn take(&self) -> Vec<Vec<u8>> {
        let mut out = Vec::new();
        let mut buf = [0u8; MAX_DATAGRAM + 1];
        while let Ok(n) = self.sock.recv(&mut buf) {
            out.push(buf[..n].to_vec());
        }
        out
    }
    /// How many datagrams were waiting.
    pub fn heard(&self) -> usize {
        self.take().len()
    }
}

/// A key holder's view of the handshake: the latest Hello's nonce and cookie, the session offered
/// or held, its keys and its sequence numbers, and the newest measurement's tick.
pub struct Client {
    pub hello_keys: KeyPair,
    pub auth: Auth,
    pub nonce: Nonce,
    pub cookie: Cookie,
    pub session: u32,
    pub keys: Option<KeyPair>,
    pub seq: u32,
    pub tick: u64,
    nonces: u8,
}

impl Client {
    pub fn new(auth: Auth) -> Client {
        Client {
            hello_keys: auth.hello_keys(),
            auth,
            nonce: [0; 16],
            cookie: [0; 16],
            session: 0,
            keys: None,
            seq: 0,
            tick: 0,
            nonces: 0,
        }
    }

    /// A Hello with a new nonce (`fresh`) or the last one, and the cookie given.
    pub fn hello(&mut self, fresh: bool, cookie: Cookie) -> Vec<u8> {
        if fresh {
            self.nonces = self.nonces.wrapping_add(1);
            self.nonce = [self.nonces; 16];
        }
        let h = Header {
            session: 0,
            seq: 0,
            send_ns: protocol::monotonic_ns(),
            echo_ns: 0,
        };
        encode(
            &h,
            &Body::Hello {
                nonce: self.nonce,
                cookie,
            },
            &self.hello_keys.c2d,
        )
    }

    /// A datagram in the current session (offered or held), with `seq` (None: the next one).
    pub fn request(&mut self, body: Body, seq: Option<u32>) -> Option<Vec<u8>> {
        let keys = self.keys.as_ref()?;
        let seq = seq.unwrap_or_else(|| {
            self.seq += 1;
            self.seq
        });
        let h = Header {
            session: self.session,
            seq,
            send_ns: protocol::monotonic_ns(),
            echo_ns: 0,
        };
        Some(encode(&h, &body, &keys.c2d))
    }

    /// Takes in what the driver sent: a Challenge's cookie, a Welcome's session, a measurement's
    /// tick. Returns the datagrams that verified.
    pub fn hear(&mut self, datagrams: &[Vec<u8>]) -> Vec<Datagram> {
        let mut out = Vec::new();
        for b in datagrams {
            let Some(id) = protocol::peek_session(b) else {
                continue;
            };
            let d = if id == 0 {
                protocol::open(b, &self.hello_keys.d2c).ok()
            } else if id == self.session && self.keys.is_some() {
                protocol::open(b, &self.keys.as_ref().expect("checked").d2c).ok()
            } else {
                // A Welcome: keyed from its own nonces.
                match protocol::decode(b) {
                    Ok(
                        d @ Datagram {
                            body:
                                Body::Welcome {
                                    client_nonce,
                                    driver_nonce,
                                    ..
                                },
                            ..
                        },
                    ) if client_nonce == self.nonce => {
                        let keys = self.auth.session_keys(&client_nonce, &driver_nonce, id);
                        protocol::verify(b, &keys.d2c).then(|| {
                            self.session = id;
                            self.keys = Some(keys);
                            self.seq = 0;
                            d
                        })
                    }
                    _ => None,
                }
            };
            let Some(d) = d else { continue };
            match d.body {
                Body::Challenge {
                    client_nonce,
                    cookie,
                } if client_nonce == self.nonce => self.cookie = cookie,
                Body::Measurement(m) => self.tick = m.tick,
                _ => {}
            }
            out.push(d);
        }
        out
    }
}

pub fn encode(h: &Header, body: &Body, key: &protocol::MacKey) -> Vec<u8> {
    let mut buf = [0u8; MAX_DATAGRAM];
    let n = protocol::encode(h, body, key, &mut buf);
    buf[..n].to_vec()
}
