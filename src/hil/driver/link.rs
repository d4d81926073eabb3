//! The driver's side of the link: each datagram authenticated, classified and answered (Hello,
//! Arm, Command, the requests), and what the loop sends back. The loop and its tick are in
//! `driver.rs`.

use super::*;

impl<R: RobotDriver> DriverLoop<R> {
    /// Sends in the session of `slot` (nothing if there is none).
    pub(super) fn send(&mut self, slot: Slot, body: Body) {
        let s = match slot {
            Slot::Owner => self.owner.as_mut(),
            Slot::Offer(i) => self.offers.get_mut(i),
            Slot::Closed => self.closed.as_mut(),
            Slot::Hello => None,
        };
        let Some(s) = s else {
            return;
        };
        s.tx_seq += 1;
        let header = Header {
            session: s.id,
            seq: s.tx_seq,
            send_ns: protocol::monotonic_ns(),
            echo_ns: s.last_peer_ns,
        };
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = protocol::encode(&header, &body, &s.keys.d2c, &mut buf);
        // A full socket buffer or an unreachable peer must not stop the loop: the client's
        // timeout and the driver's watchdog handle a link that does not deliver.
        let _ = self.socket.send_to(&buf[..n], s.peer);
    }

    pub(super) fn drain_socket(&mut self) {
        let mut buf = [0u8; MAX_DATAGRAM + 1];
        // Bounded, so that a flood cannot starve the tick.
        for _ in 0..256 {
            match self.socket.recv_from(&mut buf) {
                Ok((n, from)) => self.receive(&buf[..n], from),
                Err(e) if e.kind() == io::ErrorKind::WouldBlock => return,
                // ICMP port-unreachable from a vanished client surfaces here on Linux; it is
                // not ours to act on.
                Err(_) => continue,
            }
        }
    }

    /// One datagram: authenticated first, with the key its session id selects; nothing else in
    /// it is read before its tag verifies.
    pub(super) fn receive(&mut self, bytes: &[u8], from: SocketAddr) {
        self.counters.link.received += 1;
        let Some(id) = protocol::peek_session(bytes) else {
            self.counters.link.corrupt += 1;
            return;
        };
        let slot = if id == 0 {
            Slot::Hello
        } else if self.owner.as_ref().is_some_and(|s| s.id == id) {
            Slot::Owner
        } else if let Some(i) = self.offers.iter().position(|s| s.id == id) {
            Slot::Offer(i)
        } else if self.closed.as_ref().is_some_and(|s| s.id == id) {
            Slot::Closed
        } else {
            self.counters.link.count_unauthentic(bytes);
            return;
        };
        let key = match slot {
            Slot::Hello => &self.hello_keys.c2d,
            Slot::Owner => &self.owner.as_ref().expect("slot found").keys.c2d,
            Slot::Offer(i) => &self.offers[i].keys.c2d,
            Slot::Closed => &self.closed.as_ref().expect("slot found").keys.c2d,
        };
        if !protocol::verify(bytes, key) {
            self.counters.link.count_unauthentic(bytes);
            return;
        }
        let d = match protocol::decode(bytes) {
            Ok(d) => d,
            // Authentic yet malformed: the peer's bug, not the link's.
            Err(_) => {
                self.counters.link.corrupt += 1;
                return;
            }
        };
        if let Slot::Hello = slot {
            self.hello(d, from);
            return;
        }
        // The session's own address only, and each sequence number once.
        let now = protocol::monotonic_ns();
        let s = match slot {
            Slot::Owner => self.owner.as_mut(),
            Slot::Offer(i) => self.offers.get_mut(i),
            Slot::Closed => self.closed.as_mut(),
            Slot::Hello => None,
        }
        .expect("slot found");
        if from != s.peer {
            self.counters.link.foreign += 1;
            return;
        }
        let c = &mut self.counters;
        let is_command = matches!(d.body, Body::Command { .. }) && matches!(slot, Slot::Owner);
        match s.rx.classify(d.header.seq) {
            SeqClass::New => {}
            SeqClass::Duplicate => {
                // A copy made by the link: not a command of its own.
                c.link.duplicate += 1;
                return;
            }
            SeqClass::Reordered => {
                c.link.reordered += 1;
                if is_command {
                    // Overtaken by a newer command, which superseded it: it counts as late
                    // among the session's commands, so that they add up.
                    c.commands += 1;
                    c.commands_late += 1;
                    self.tally.received = self.tally.received.saturating_add(1);
                    self.tally.late = self.tally.late.saturating_add(1);
                }
                return;
            }
            SeqClass::Stale => {
                if is_command {
                    c.commands += 1;
                    self.tally.received = self.tally.received.saturating_add(1);
                    self.count_late_command();
                } else {
                    c.late += 1;
                }
                return;
            }
        }
        s.last_peer_ns = d.header.send_ns;
        s.heard_ns = now;
        match slot {
            Slot::Owner => self.request(d),
            Slot::Offer(i) => {
                if self.owner.is_some() {
                    // Another client completed its handshake first.
                    self.counters.refused += 1;
                    let request = d.body.kind() as u8;
                    self.send(slot, refused(request, Fault::Busy));
                    return;
                }
                // The client's first datagram under the session's keys: the handshake is
                // complete, and the session is the client's until it closes.
                let s = self.offers.remove(i);
                self.offers.retain(|o| o.peer != s.peer);
                self.owner = Some(s);
                self.counters.sessions += 1;
                if self.state == DriverState::Idle {
                    self.state = DriverState::Ready;
                }
                self.applied_seq = 0;
                self.request(d);
            }
            Slot::Closed => {
                self.counters.refused += 1;
                let request = d.body.kind() as u8;
                self.send(slot, refused(request, Fault::NoSession));
            }
            Slot::Hello => {}
        }
    }

    fn status_body(&self) -> Body {
        Body::Status(DriverStatus {
            state: self.state,
            fault: self.fault,
            estop: self.estop,
            delay: if self.state == DriverState::Armed {
                self.delay as u8
            } else {
                0
            },
            host: self.host,
            counters: Counters {
                queued: self.queue.len() as u64,
                ..self.counters
            },
        })
    }

    /// An authentic, new request of the session that holds the robot.
    fn request(&mut self, d: Datagram) {
        match d.body {
            Body::Arm { delay, rtt_us } => self.arm(delay, rtt_us),
            Body::Disarm => {
                if self.state == DriverState::Armed {
                    self.state = DriverState::Ready;
                    self.drop_queue();
                    self.zero_torque();
                    self.robot.disable();
                }
                self.send(Slot::Owner, self.status_body());
            }
            Body::EStop => {
                self.estop |= estop::NETWORK;
                self.latch(Fault::EStop);
                self.send(Slot::Owner, self.status_body());
            }
            Body::Release => {
                // The session releases its own e-stop; the operator's and the hardware's are
                // theirs to release.
                self.estop &= !estop::NETWORK;
                if self.estop != 0 {
                    self.send(Slot::Owner, refused(Kind::Release as u8, Fault::EStop));
                } else {
                    self.send(Slot::Owner, self.status_body());
                }
            }
            Body::StatusRequest => self.send(Slot::Owner, self.status_body()),
            Body::Ping => self.send(Slot::Owner, Body::Pong),
            Body::Command { for_tick, u, f_ext } => {
                self.counters.commands += 1;
                self.tally.received = self.tally.received.saturating_add(1);
                self.command(d.header.seq, for_tick, u, f_ext)
            }
            Body::Bye => {
                self.close_session();
                self.send(Slot::Closed, self.status_body());
            }
            // Driver-to-client kinds from a client: well-formed but meaningless here.
            _ => self.counters.rejected += 1,
        }
    }

    /// An authentic Hello: a Challenge without a fresh cookie; with one, an offer of a session,
    /// or Busy while one is held (docs/hil-protocol.md, "The handshake").
    fn hello(&mut self, d: Datagram, from: SocketAddr) {
        let Body::Hello { nonce, cookie } = d.body else {
            self.counters.rejected += 1;
            return;
        };
        let now = protocol::monotonic_ns();
        match self.cookies.redeem(&from, &nonce, &cookie, now) {
            auth::Redeem::Fresh => {}
            // The same answer whatever the driver's state, so that a replayed Hello tells a
            // stranger nothing, and of the Hello's size, so that it amplifies nothing.
            auth::Redeem::Invalid => {
                let body = Body::Challenge {
                    client_nonce: nonce,
                    cookie: self.cookies.issue(&from, &nonce, now),
                };
                self.send_hello_answer(body, d.header.send_ns, from);
                return;
            }
            // A counted Hello again, from its own address: its offer or Busy went out already.
            auth::Redeem::Replayed => {
                self.counters.link.duplicate += 1;
                return;
            }
        }
        if self.owner.is_some() {
            self.counters.refused += 1;
            self.refuse_hello(nonce, d.header.send_ns, from);
            return;
        }
        let (Ok(driver_nonce), Ok(mut id)) = (auth::nonce(), auth::session_id()) else {
            // No random numbers: no session (the client's retry may find them).
            return;
        };
        while self.offers.iter().any(|o| o.id == id)
            || self.closed.as_ref().is_some_and(|c| c.id == id)
        {
            id = id.wrapping_add(1).max(1);
        }
        // One offer per address, the oldest making room: a replayed Hello cannot be
        // confirmed, and cannot push out the offers of more than MAX_OFFERS addresses.
        self.offers.retain(|o| o.peer != from);
        if self.offers.len() >= MAX_OFFERS {
            self.offers.remove(0);
        }
        self.offers.push(Session {
            id,
            peer: from,
            keys: self.cfg.auth.session_keys(&nonce, &driver_nonce, id),
            rx: SeqWindow::default(),
            tx_seq: 0,
            last_peer_ns: d.header.send_ns,
            heard_ns: protocol::monotonic_ns(),
        });
        let welcome = Body::Welcome {
            client_nonce: nonce,
            driver_nonce,
            period_ns: self.period_ns as u32,
            watchdog_ns: self.watchdog_ns as u32,
            lease_ms: self.cfg.lease.as_millis() as u32,
            limits: self.cfg.limits,
            state: self.state,
            fault: self.fault,
            capabilities: if self.info.virtual_push {
                capabilities::VIRTUAL_PUSH
            } else {
                0
            },
            max_delay: self.cfg.max_delay,
            host: self.host,
        };
        self.send(Slot::Offer(self.offers.len() - 1), welcome);
    }

    fn refuse_hello(&mut self, nonce: Nonce, echo_ns: u64, to: SocketAddr) {
        let body = Body::Refused {
            request: Kind::Hello as u8,
            reason: Fault::Busy,
            nonce,
        };
        self.send_hello_answer(body, echo_ns, to);
    }

    /// Answers a Hello outside any session: tagged with the handshake's driver-to-client key.
    fn send_hello_answer(&mut self, body: Body, echo_ns: u64, to: SocketAddr) {
        let h = Header {
            session: 0,
            seq: 0,
            send_ns: protocol::monotonic_ns(),
            echo_ns,
        };
        let mut buf = [0u8; MAX_DATAGRAM];
        let n = protocol::encode(&h, &body, &self.hello_keys.d2c, &mut buf);
        let _ = self.socket.send_to(&buf[..n], to);
    }

    /// What keeps the robot from arming in its readings: unusable ones (an I/O failure, a
    /// value that is not finite), or a deflection beyond its limit.
    fn readings_refuse(&mut self) -> Option<Fault> {
        match self.robot.read() {
            Ok(s) if s.is_finite() => self.deflection_exceeded(&s).then_some(Fault::Deflection),
            _ => Some(Fault::Sensor),
        }
    }

    fn arm(&mut self, delay: u16, rtt_us: u32) {
        let refuse = if delay > self.cfg.max_delay {
            // The link is too slow for this driver: refused before anything changes, so that
            // the client says so with the round trip it measured, rather than the watchdog
            // tripping later.
            Some(Fault::Latency)
        } else if self.estop != 0 || self.robot.estop_engaged() {
            Some(Fault::EStop)
        } else {
            match self.readings_refuse() {
                // Its cause may be gone with the robot's help: a simulated arm that overflowed
                // starts again at its initial pose (a physical one has nothing to do here).
                Some(_) if self.robot.recover().is_ok() => self.readings_refuse(),
                r => r,
            }
        };
        let refuse = refuse.or_else(|| match self.robot.enable() {
            Ok(()) => None,
            Err(e) => {
                self.robot_failed(&e);
                Some(Fault::Sensor)
            }
        });
        if let Some(reason) = refuse {
            self.send(Slot::Owner, refused(Kind::Arm as u8, reason));
            return;
        }
        self.state = DriverState::Armed;
        self.fault = Fault::None;
        // Torque restarts from zero, and the rate limit slews away from it; the zero written
        // now is this period's torque.
        self.zero_torque();
        self.u_prev = [0.0; 2];
        self.fresh_this_period = true;
        self.last_valid_ns = protocol::monotonic_ns();
        self.held_since_arm = 0;
        self.missed_since_arm = 0;
        // A re-arm starts the session's commands afresh: nothing queued before it is applied (a
        // re-arm while armed finds some: rejected, as the driver counts since it started).
        self.drop_queue();
        self.tally = CommandTally::default();
        self.delay = u64::from(delay);
        self.client_rtt_us = rtt_us;
        self.send(Slot::Owner, self.status_body());
    }

    /// A new command of the session: applied at tick `for_tick + delay`, at once when that is the
    /// current tick, queued when it is still to come, late when it has passed.
    fn command(&mut self, seq: u32, for_tick: u64, u_cmd: [f64; 2], f_ext: [f64; 2]) {
        let l = self.cfg.limits;
        let push_ok = (0..2).all(|i| f_ext[i].is_finite() && f_ext[i].abs() <= l.f_ext_max[i]);
        let room = self.queue.len() < MAX_QUEUED;
        if self.state != DriverState::Armed
            || !u_cmd.iter().all(|v| v.is_finite())
            || !push_ok
            || for_tick > self.tick
            || !room
        {
            self.counters.rejected += 1;
            self.counters.commands_rejected += 1;
            self.tally.rejected = self.tally.rejected.saturating_add(1);
            return;
        }
        let q = Queued {
            seq,
            for_tick,
            at_tick: for_tick + self.delay,
            u: u_cmd,
            f_ext,
        };
        if q.at_tick < self.tick {
            self.count_late_command();
        } else if q.at_tick == self.tick && self.queue.is_empty() {
            self.apply(q);
        } else {
            // Commands come in sequence order (older ones were dropped above), and each answers
            // a tick no older than the one before, so the queue stays in the order of its ticks.
            self.queue.push_back(q);
            // With the current tick's commands still queued behind an older one (a burst),
            // they go in their order now.
            if q.at_tick == self.tick {
                self.apply_due();
            }
        }
    }

    /// Writes a valid command's torque, within the limits, now: its tick has come.
    pub(super) fn apply(&mut self, q: Queued) {
        let Queued {
            seq,
            for_tick,
            u: u_cmd,
            f_ext,
            ..
        } = q;
        let l = self.cfg.limits;
        let mut u = [0.0; 2];
        for i in 0..2 {
            let clipped = u_cmd[i].clamp(-l.u_max[i], l.u_max[i]);
            if clipped != u_cmd[i] {
                self.period_flags |= flags::TORQUE_LIMITED;
            }
            let step = l.du_max[i] * self.h;
            u[i] = clipped.clamp(self.u_prev[i] - step, self.u_prev[i] + step);
            if u[i] != clipped {
                self.period_flags |= flags::RATE_LIMITED;
            }
        }
        if let Err(e) = self.robot.write_torque(u) {
            self.robot_failed(&e);
            self.latch(Fault::Sensor);
            return;
        }
        self.robot.set_push(f_ext);
        self.u_now = u;
        self.fresh_this_period = true;
        self.applied_seq = seq;
        self.last_valid_ns = protocol::monotonic_ns();
        self.counters.applied += 1;
        self.tally.applied = self.tally.applied.saturating_add(1);
        self.last_applied_tick = self.tick;
        if self.pending_applied.len() < self.cfg.record_applied {
            self.pending_applied.push(Applied {
                seq,
                for_tick,
                tick: self.tick,
                u_cmd,
                u,
                f_ext,
                after_tick_ns: protocol::monotonic_ns().saturating_sub(self.last.sample_ns),
            });
        }
    }
}

fn refused(request: u8, reason: Fault) -> Body {
    Body::Refused {
        request,
        reason,
        nonce: [0; protocol::NONCE_LEN],
    }
}
