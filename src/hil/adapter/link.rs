//! The adapter's side of the link: the handshake, sending in the session, and receiving, each
//! datagram's tag verified and its sequence number classified before it counts
//! (docs/hil-protocol.md, "Authentication" and "Sessions"). What a step does with it is in
//! `adapter.rs`.

use super::*;

impl HilAdapter {
    pub(super) fn handshake(&mut self) -> Result<(), HilError> {
        let deadline = protocol::monotonic_ns() + self.timeout_ns();
        let retry = (self.timeout_ns() / 5).max(1_000_000);
        self.armed = false;
        self.last = None;
        loop {
            // A fresh nonce per attempt: a Welcome answering an earlier, superseded Hello offers
            // a session its keys no longer match.
            self.session = 0;
            self.keys = None;
            self.offered = None;
            self.hello_nonce = auth::nonce().map_err(|e| HilError::Io(e.to_string()))?;
            self.last_peer_ns = 0;
            // No cookie yet: the driver answers with a Challenge, whose cookie the same nonce
            // sends back (docs/hil-protocol.md, "The handshake").
            let hello = Body::Hello {
                nonce: self.hello_nonce,
                cookie: [0; protocol::COOKIE_LEN],
            };
            self.send_hello(hello);
            let until = (protocol::monotonic_ns() + retry).min(deadline);
            while let Event::Datagram(d) = self.next(until)? {
                match d.body {
                    Body::Welcome {
                        period_ns,
                        watchdog_ns,
                        lease_ms,
                        limits,
                        capabilities: caps,
                        max_delay,
                        host,
                        ..
                    } => {
                        let Some((id, keys)) = self.offered.take() else {
                            continue;
                        };
                        let virtual_push = caps & capabilities::VIRTUAL_PUSH != 0;
                        if !self.cfg.auth.is_secure() && !virtual_push {
                            return Err(HilError::Param(
                                "insecure is only for a simulated robot, and this driver runs a \
                                 physical one: give the adapter the driver's key_file"
                                    .into(),
                            ));
                        }
                        self.session = id;
                        self.keys = Some(keys);
                        self.rx = SeqWindow::default();
                        self.rx.classify(d.header.seq);
                        self.tx_seq = 0;
                        self.last_peer_ns = d.header.send_ns;
                        self.info = DriverInfo {
                            period: Duration::from_nanos(period_ns as u64),
                            watchdog: Duration::from_nanos(watchdog_ns as u64),
                            lease: Duration::from_millis(lease_ms as u64),
                            limits,
                            virtual_push,
                            host,
                            max_delay,
                        };
                        break;
                    }
                    Body::Challenge { cookie, .. } => {
                        let hello = Body::Hello {
                            nonce: self.hello_nonce,
                            cookie,
                        };
                        self.send_hello(hello);
                    }
                    Body::Refused { reason, .. } => {
                        return Err(HilError::Refused {
                            what: "the handshake",
                            reason,
                        })
                    }
                    _ => {}
                }
            }
            if self.session != 0 {
                return self.take_up(deadline, retry);
            }
            if protocol::monotonic_ns() >= deadline {
                return Err(self.timeout_error("the handshake (Hello)"));
            }
        }
    }

    /// The first datagram in the offered session completes the handshake: until the driver has
    /// it, the session is only offered. Retried in the same session until the deadline, never
    /// by a new Hello: once the driver has taken it up, a new Hello would be refused Busy, by
    /// our own session, if only its answer was lost.
    pub(super) fn take_up(&mut self, deadline: u64, retry: u64) -> Result<(), HilError> {
        loop {
            let until = (protocol::monotonic_ns() + retry).min(deadline);
            self.send(Body::StatusRequest);
            while let Event::Datagram(d) = self.next(until)? {
                match d.body {
                    // A measurement goes only to the session that holds the robot.
                    Body::Status(_) | Body::Measurement(_) => return Ok(()),
                    Body::Refused { reason, .. } => {
                        self.session = 0;
                        self.keys = None;
                        return Err(HilError::Refused {
                            what: "the handshake",
                            reason,
                        });
                    }
                    _ => {}
                }
            }
            if protocol::monotonic_ns() >= deadline {
                self.session = 0;
                self.keys = None;
                return Err(self.timeout_error("the handshake (the session's first datagram)"));
            }
        }
    }

    pub(super) fn send_hello(&mut self, body: Body) {
        let header = Header {
            session: 0,
            seq: 0,
            send_ns: protocol::monotonic_ns(),
            echo_ns: 0,
        };
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = protocol::encode(&header, &body, &self.hello_keys.c2d, &mut buf);
        let _ = self.sock.send(&buf[..n]);
    }

    /// Sends in the current session; returns the datagram's `send_ns` (0: no session).
    pub(super) fn send(&mut self, body: Body) -> u64 {
        let Some(keys) = self.keys.as_ref() else {
            return 0;
        };
        self.tx_seq += 1;
        let send_ns = protocol::monotonic_ns();
        let header = Header {
            session: self.session,
            seq: self.tx_seq,
            send_ns,
            echo_ns: self.last_peer_ns,
        };
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = protocol::encode(&header, &body, &keys.c2d, &mut buf);
        // A refused send (driver gone) shows again, as ECONNREFUSED, on the next receive.
        let _ = self.sock.send(&buf[..n]);
        send_ns
    }

    /// Authenticates a received datagram with the key its session id selects: the handshake's
    /// for a refused Hello, the session's, or, while a Hello is in flight, the keys of the
    /// session a Welcome offers (derived from its nonces). None: it does not verify.
    pub(super) fn authenticate(&mut self, bytes: &[u8]) -> Option<protocol::Datagram> {
        let id = protocol::peek_session(bytes)?;
        if id == 0 {
            return protocol::open(bytes, &self.hello_keys.d2c).ok();
        }
        if id == self.session {
            return protocol::open(bytes, &self.keys.as_ref()?.d2c).ok();
        }
        if self.session != 0 {
            return None;
        }
        let d = protocol::decode(bytes).ok()?;
        let Body::Welcome {
            client_nonce,
            driver_nonce,
            ..
        } = d.body
        else {
            return None;
        };
        if client_nonce != self.hello_nonce {
            return None;
        }
        let keys = self.cfg.auth.session_keys(&client_nonce, &driver_nonce, id);
        if !protocol::verify(bytes, &keys.d2c) {
            return None;
        }
        self.offered = Some((id, keys));
        Some(d)
    }

    /// The next usable datagram of the session, or a timeout at `deadline_ns`. Everything
    /// unusable is counted and dropped here.
    pub(super) fn next(&mut self, deadline_ns: u64) -> Result<Event, HilError> {
        let mut buf = [0u8; MAX_DATAGRAM + 1];
        loop {
            let n = match self.sock.recv(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => {
                    if !os::wait_readable(self.sock.as_raw_fd(), deadline_ns)
                        .map_err(|e| HilError::Io(e.to_string()))?
                    {
                        return Ok(Event::Timeout);
                    }
                    continue;
                }
                Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {
                    return Err(HilError::DriverGone(self.peer))
                }
                Err(e) if e.kind() == io::ErrorKind::Interrupted => continue,
                Err(e) => return Err(HilError::Io(e.to_string())),
            };
            self.counters.link.received += 1;
            let bytes = &buf[..n];
            if protocol::peek_session(bytes).is_none() {
                self.counters.link.corrupt += 1;
                continue;
            }
            let Some(d) = self.authenticate(bytes) else {
                self.counters.link.count_unauthentic(bytes);
                continue;
            };
            if d.header.session == 0 {
                // The Challenge or the refusal of a Hello: ours only if it names our Hello's
                // nonce.
                match d.body {
                    Body::Refused { nonce, .. }
                    | Body::Challenge {
                        client_nonce: nonce,
                        ..
                    } if self.session == 0 && nonce == self.hello_nonce => {
                        return Ok(Event::Datagram(d))
                    }
                    _ => {
                        self.counters.link.foreign += 1;
                        continue;
                    }
                }
            }
            if d.header.session != self.session {
                // A Welcome offering a session: adopted by the handshake.
                return Ok(Event::Datagram(d));
            }
            let c = &mut self.counters;
            if !self.rx.admit(d.header.seq, &mut c.link, &mut c.superseded) {
                continue;
            }
            self.last_peer_ns = d.header.send_ns;
            return Ok(Event::Datagram(d));
        }
    }
}
