//! The HIL wire protocol (docs/hil-protocol.md), written once for both ends: the driver on the
//! robot side and the FlexibleJointArmHIL adapter in the co-simulation.
//!
//! Every datagram is a fixed 32-byte header, a payload whose length is fixed by its kind, and a
//! 16-byte tag (HMAC-SHA-256 of everything before it, [`super::auth`]). A receiver verifies the
//! tag ([`verify`], with the key that the header's session field selects) before it reads
//! anything else. Decoding never panics and never allocates: any byte string is either a
//! [`Datagram`] or a [`DecodeError`] that says which check failed, so that the receiver can count
//! it under the right name.

pub use super::auth::{Cookie, MacKey, Nonce, COOKIE_LEN, NONCE_LEN, TAG_LEN};
use std::fmt;

mod wire;
pub use wire::{
    checksum, decode, encode, looks_like_other_version, open, peek_session, verify, DecodeError,
};

/// The four bytes every datagram starts with.
pub const MAGIC: [u8; 4] = *b"FJHL";
/// The protocol version this code speaks; a receiver drops every other version.
pub const VERSION: u8 = 4;
/// Header length (bytes).
pub const HEADER_LEN: usize = 32;
/// Trailer (the tag) length (bytes).
pub const TRAILER_LEN: usize = TAG_LEN;
/// The shortest datagram: a header, no payload, the tag.
pub const MIN_DATAGRAM: usize = HEADER_LEN + TRAILER_LEN;
/// No datagram is longer; receive buffers of this size never truncate a valid one.
pub const MAX_DATAGRAM: usize = 256;

/// Declares a `#[repr(u8)]` enum whose values are on the wire, and its `from_u8`, from one list,
/// so that a variant added to the enum cannot be missing from the decoder.
macro_rules! wire_enum {
    (
        $(#[$meta:meta])*
        pub enum $name:ident {
            $($(#[$vmeta:meta])* $variant:ident = $value:literal,)+
        }
    ) => {
        $(#[$meta])*
        #[repr(u8)]
        pub enum $name {
            $($(#[$vmeta])* $variant = $value,)+
        }

        impl $name {
            /// The variant whose wire value is `b`, if any.
            pub fn from_u8(b: u8) -> Option<Self> {
                match b {
                    $($value => Some($name::$variant),)+
                    _ => None,
                }
            }
        }
    };
}

wire_enum! {
/// What a datagram carries. The numeric values are on the wire.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Kind {
    Hello = 1,
    Welcome = 2,
    Arm = 3,
    Disarm = 4,
    EStop = 5,
    Release = 6,
    Command = 7,
    Measurement = 8,
    StatusRequest = 9,
    Status = 10,
    Ping = 11,
    Pong = 12,
    Refused = 13,
    Bye = 14,
    Challenge = 15,
}
}

impl Kind {
    /// The payload length of this kind (bytes); a datagram of another length is corrupt.
    pub fn payload_len(self) -> usize {
        match self {
            Kind::Hello | Kind::Challenge => NONCE_LEN + COOKIE_LEN,
            Kind::Welcome => 2 * NONCE_LEN + 4 + 4 + 4 + LIMITS_LEN + 2 + 2 + 2 + 2 + HOST_LEN,
            Kind::Arm => 2 + 2 + 4,
            Kind::Disarm
            | Kind::EStop
            | Kind::Release
            | Kind::StatusRequest
            | Kind::Ping
            | Kind::Pong
            | Kind::Bye => 0,
            Kind::Command => 8 + 4 * 8,
            Kind::Measurement => MEASUREMENT_LEN,
            Kind::Status => 4 + HOST_LEN + COUNTERS_LEN,
            Kind::Refused => 2 + NONCE_LEN,
        }
    }
}

wire_enum! {
/// The driver's state machine (docs/hil-protocol.md, "States").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum DriverState {
    /// No session: torque zero.
    #[default]
    Idle = 0,
    /// A client holds the session: torque zero, waiting for Arm.
    Ready = 1,
    /// Commands are applied.
    Armed = 2,
    /// A fault latched: torque zero until the cause is gone and a session re-arms (held by a
    /// client or not: the latch outlives the session).
    Faulted = 3,
}
}

wire_enum! {
/// Why the driver zeroed the torque, or refused a request. On the wire as one byte.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Fault {
    #[default]
    None = 0,
    /// No valid command within the watchdog period.
    Watchdog = 1,
    /// A joint spring deflection |θ_M − q| beyond its limit.
    Deflection = 2,
    /// The e-stop is engaged (hardware input or an EStop datagram).
    EStop = 3,
    /// The robot's I/O failed or returned non-finite readings.
    Sensor = 4,
    /// Another client holds the session (reply to a Hello, or to a handshake another client
    /// completed first).
    Busy = 5,
    /// The request needs a state the driver is not in (e.g. Arm before the handshake).
    BadState = 6,
    /// The session named was closed (Bye, the lease ran out, or the operator closed it): open a
    /// new one.
    NoSession = 7,
    /// A joint's applied torque changed sign near its limit faster than the chatter limits
    /// allow (`driver::chatter`): the client's loop is unstable.
    Chatter = 8,
    /// The robot's hardware cut its outputs by itself (its I/O card's watchdog expired) or its
    /// card failed: the driver's log has the card's message.
    Hardware = 9,
    /// (reason of a Refused Arm) the command delay the client asked for is beyond the driver's
    /// budget (`--max-delay`): the link's round trip is too long for this driver.
    Latency = 10,
}
}

impl Fault {
    pub fn describe(self) -> &'static str {
        match self {
            Fault::None => "no fault",
            Fault::Watchdog => "watchdog: no valid command within the watchdog period",
            Fault::Deflection => "a joint spring deflection exceeded its limit",
            Fault::EStop => "e-stop engaged",
            Fault::Sensor => "robot I/O failure or non-finite sensor reading",
            Fault::Busy => {
                "another client holds the session (until it closes it, or is silent past the \
                 driver's lease)"
            }
            Fault::BadState => "request not valid in the driver's current state",
            Fault::NoSession => {
                "the session is closed (Bye, its lease ran out, or the operator closed it)"
            }
            Fault::Chatter => {
                "a joint's torque chattered: sign changes near its limit faster than the \
                 driver's chatter limits (an unstable client loop)"
            }
            Fault::Hardware => {
                "the robot's I/O card cut its outputs (its watchdog expired) or failed: see the \
                 driver's log"
            }
            Fault::Latency => {
                "the command delay asked for is beyond the driver's budget (its --max-delay): \
                 the link's round trip is too long"
            }
        }
    }
}

impl fmt::Display for Fault {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.describe())
    }
}

/// The driver's safety limits, announced in the Welcome so that the client knows them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Torque limit per joint (N·m); a command beyond it is clipped and counted.
    pub u_max: [f64; 2],
    /// Torque-rate limit per joint (N·m/s); a step beyond it is slewed and counted.
    pub du_max: [f64; 2],
    /// Spring-deflection limit |θ_M − q| per joint (rad); beyond it the driver faults.
    pub deflection_max: [f64; 2],
    /// Virtual-push limit per workspace axis (N): a command with |f_ext| beyond it is rejected
    /// like a non-finite one (a simulated robot cannot be pushed out of the numbers).
    pub f_ext_max: [f64; 2],
}

const LIMITS_LEN: usize = 8 * 8;

impl Default for Limits {
    /// The physical arm's drive limits (docs/control-law.md, "Defaults"). The rate and
    /// deflection limits are twice the peaks of the paper's experiment with its pushes
    /// (|u̇| 27 and 152 N·m/s, |θ_M − q| 0.11 and 0.23 rad), so that they catch only what is
    /// wrong. That experiment asks 0.91 N·m of joint 2 under the 3 N push: beyond the drive's
    /// 0.82 N·m, a limit of the physical arm. The push limit is near seven times the
    /// experiment's 3 N push.
    fn default() -> Self {
        Limits {
            u_max: [8.4, 0.82],
            du_max: [400.0, 400.0],
            deflection_max: [0.6, 0.6],
            f_ext_max: [20.0, 20.0],
        }
    }
}

/// How the driver's loop runs on its host, announced in the Welcome and every Status.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct HostInfo {
    /// SCHED_FIFO was granted.
    pub realtime: bool,
    /// The driver's memory is locked (mlockall): no page fault stalls the loop.
    pub memory_locked: bool,
    /// The CPU the loop is pinned to.
    pub cpu: Option<u16>,
    /// The loop sleeps to this long before each deadline and spins the rest (ns; 0: no spin).
    pub spin_ns: u32,
}

const HOST_LEN: usize = 2 + 2 + 4;

/// Sources of an engaged e-stop, bits of a Status (docs/hil-protocol.md, "E-stop").
pub mod estop {
    /// An EStop datagram of the session holding the robot; released by that session's
    /// Release, or by the operator.
    pub const NETWORK: u8 = 1;
    /// The operator at the driver (its stdin); released by the operator only.
    pub const OPERATOR: u8 = 2;
    /// The hardware e-stop chain; released by the hardware only.
    pub const HARDWARE: u8 = 4;
}

/// Capability bits of a robot, announced in the Welcome.
pub mod capabilities {
    /// The robot applies the command's `f_ext` as a push on the end effector (a simulated robot);
    /// its measured force then excludes that push, and the client adds the push it is applying
    /// now, so that `F` at t includes the push at t as the plant FMU's does.
    pub const VIRTUAL_PUSH: u16 = 1;
}

/// Status bits of a measurement.
pub mod flags {
    /// The torque of this period was clipped to u_max.
    pub const TORQUE_LIMITED: u16 = 1;
    /// The torque of this period was slewed by the rate limit.
    pub const RATE_LIMITED: u16 = 2;
    /// No fresh command arrived for the previous period: the driver held the torque before it.
    pub const HELD: u16 = 4;
}

/// The robot's readings at one tick, and what the driver did in the period before it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Measurement {
    /// Driver tick of the sample (ticks of `period_ns` since the driver started).
    pub tick: u64,
    /// The driver's monotonic clock when the sensors were read (ns).
    pub sample_ns: u64,
    /// Sequence number of the last command applied (0: none yet in this session).
    pub applied_seq: u32,
    pub state: DriverState,
    pub fault: Fault,
    /// [`flags`] bits.
    pub flags: u16,
    /// Periods run armed on a held torque since the session last armed.
    pub held: u32,
    /// Deadlines the driver's loop missed since the session last armed.
    pub missed: u32,
    /// The command delay agreed at arming (periods): a command answering tick k is applied at
    /// tick k + delay.
    pub delay: u16,
    /// The fate of the session's commands since it last armed.
    pub commands: CommandTally,
    pub theta: [f64; 2],
    pub dtheta: [f64; 2],
    pub theta_m: [f64; 2],
    pub dtheta_m: [f64; 2],
    /// Sensor force on the robot, workspace frame (N), without the virtual push (see
    /// [`capabilities::VIRTUAL_PUSH`]).
    pub force: [f64; 2],
    /// End-effector position from the encoders (m).
    pub p: [f64; 2],
    /// Torque applied over the period that ended at this tick (N·m).
    pub u_applied: [f64; 2],
}

const MEASUREMENT_LEN: usize = 8 + 8 + 4 + 1 + 1 + 2 + 4 + 4 + 2 + 2 + 4 * 4 + 14 * 8;

/// What the driver did with the commands of the session since it last armed, in every
/// Measurement, so that the client's counters add up (docs/hil-protocol.md, "Counters"):
/// `received = applied + late + rejected + queued`, the queued ones waiting for their tick, and
/// at the client `sent = received + lost`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct CommandTally {
    /// Commands received: authentic, of the session, each sequence number once (a duplicate is
    /// not a command of its own).
    pub received: u32,
    /// Applied at their tick.
    pub applied: u32,
    /// Dropped because their tick had passed (or a newer command had overtaken them).
    pub late: u32,
    /// Dropped as invalid: non-finite, a push beyond the limit, from the future, while not armed
    /// (queued ones when a fault or a disarm comes before their tick), or beyond the queue.
    pub rejected: u32,
}

impl CommandTally {
    /// Received and waiting for their tick.
    pub fn queued(&self) -> u32 {
        self.received
            .saturating_sub(self.applied)
            .saturating_sub(self.late)
            .saturating_sub(self.rejected)
    }
}

/// What both ends of the link count of the datagrams they receive, in the order of the driver's
/// Status. Each datagram is `received`, and dropped under at most one of the others.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkCounters {
    /// Datagrams received, whatever their fate.
    pub received: u64,
    /// Too short or too long, or authentic with a malformed body (a peer's bug).
    pub corrupt: u64,
    /// Failed authentication with the header of another protocol version (a mismatched peer).
    pub bad_version: u64,
    /// Failed authentication: a tag that does not verify (damaged or forged), or a session id
    /// that names no live session (at the adapter: another session's, an earlier Hello's or a
    /// previous driver run's). Dropped before anything in them was read.
    pub unauthenticated: u64,
    /// Authentic, but from another address than the session's (at the driver), or not for this
    /// client (at the adapter: the refusal of another Hello).
    pub foreign: u64,
    /// A sequence number already seen.
    pub duplicate: u64,
    /// Older than the newest sequence number seen, and not seen before.
    pub reordered: u64,
}

impl LinkCounters {
    /// Counts a datagram that failed authentication under its cause.
    pub fn count_unauthentic(&mut self, bytes: &[u8]) {
        if looks_like_other_version(bytes) {
            self.bad_version += 1;
        } else {
            self.unauthenticated += 1;
        }
    }
}

/// The driver's counters (docs/hil-protocol.md, "Counters").
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// The first seven on the wire.
    pub link: LinkCounters,
    /// A command answering an earlier tick than the current one, or any datagram 64 or more
    /// sequence numbers behind the newest.
    pub late: u64,
    /// A command with non-finite values, a push beyond `f_ext_max`, from the future, or sent
    /// while not armed; a driver-only kind from a client.
    pub rejected: u64,
    /// Authentic requests refused (a Hello while a session is held, a handshake another client
    /// completed first, a request of a closed session).
    pub refused: u64,
    /// Commands applied.
    pub applied: u64,
    /// Periods whose torque was clipped to u_max.
    pub torque_limited: u64,
    /// Periods whose torque was slewed by the rate limit.
    pub rate_limited: u64,
    /// Faults latched (any cause).
    pub faults: u64,
    /// Deadlines the loop overslept (periods that passed without a tick of their own).
    pub missed_deadlines: u64,
    /// Ticks run.
    pub ticks: u64,
    /// Periods run armed without a fresh command (the torque before held over them),
    /// overslept ones included.
    pub held: u64,
    /// Sessions opened (handshakes completed).
    pub sessions: u64,
    /// Sessions closed because their client was silent past the lease.
    pub expired: u64,
    /// Commands received from the session holding the robot (authentic, each sequence number
    /// once): `commands = applied + commands_late + commands_rejected + queued`.
    pub commands: u64,
    /// Of `late`, the commands.
    pub commands_late: u64,
    /// Of `rejected`, the commands.
    pub commands_rejected: u64,
    /// Commands waiting now for their tick (the command delay); not a count since start.
    pub queued: u64,
}

const N_COUNTERS: usize = 23;
const COUNTERS_LEN: usize = N_COUNTERS * 8;

impl Counters {
    fn to_array(self) -> [u64; N_COUNTERS] {
        let l = self.link;
        [
            l.received,
            l.corrupt,
            l.bad_version,
            l.unauthenticated,
            l.foreign,
            l.duplicate,
            l.reordered,
            self.late,
            self.rejected,
            self.refused,
            self.applied,
            self.torque_limited,
            self.rate_limited,
            self.faults,
            self.missed_deadlines,
            self.ticks,
            self.held,
            self.sessions,
            self.expired,
            self.commands,
            self.commands_late,
            self.commands_rejected,
            self.queued,
        ]
    }
    fn from_array(a: [u64; N_COUNTERS]) -> Self {
        Counters {
            link: LinkCounters {
                received: a[0],
                corrupt: a[1],
                bad_version: a[2],
                unauthenticated: a[3],
                foreign: a[4],
                duplicate: a[5],
                reordered: a[6],
            },
            late: a[7],
            rejected: a[8],
            refused: a[9],
            applied: a[10],
            torque_limited: a[11],
            rate_limited: a[12],
            faults: a[13],
            missed_deadlines: a[14],
            ticks: a[15],
            held: a[16],
            sessions: a[17],
            expired: a[18],
            commands: a[19],
            commands_late: a[20],
            commands_rejected: a[21],
            queued: a[22],
        }
    }
}

/// The driver's state, as a Status datagram carries it (the answer to a request).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DriverStatus {
    pub state: DriverState,
    pub fault: Fault,
    /// [`estop`] bits of the e-stops engaged.
    pub estop: u8,
    /// The command delay of the current arming (periods; 0 while not armed).
    pub delay: u8,
    pub host: HostInfo,
    pub counters: Counters,
}

/// The payload of a datagram.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Body {
    /// Client → driver: open a session; `nonce` is the client's fresh half of the session key,
    /// `cookie` the one the driver's Challenge gave for this nonce and address (zero: ask for
    /// one). Only a Hello with a valid cookie is answered with an offer or Busy.
    Hello {
        nonce: Nonce,
        cookie: Cookie,
    },
    /// Driver → client, answering an authentic Hello without a valid cookie: the cookie to send
    /// back in a Hello with the same nonce. The same answer in every driver state, so that a
    /// replayed Hello learns nothing (docs/hil-protocol.md, "The handshake").
    Challenge {
        client_nonce: Nonce,
        cookie: Cookie,
    },
    /// Driver → client: an offer of a session (its id is in the header), keyed with both nonces;
    /// the client's first datagram in it completes the handshake.
    Welcome {
        /// The Hello's nonce, so that the client knows which Hello this answers.
        client_nonce: Nonce,
        /// The driver's fresh half of the session key.
        driver_nonce: Nonce,
        period_ns: u32,
        watchdog_ns: u32,
        /// The session closes after this long without an authentic datagram of its client.
        lease_ms: u32,
        limits: Limits,
        state: DriverState,
        fault: Fault,
        /// [`capabilities`] bits of the robot.
        capabilities: u16,
        /// The largest command delay (periods) the driver agrees to at arming.
        max_delay: u16,
        host: HostInfo,
    },
    /// Client → driver: arm, with the command delay the client asks for (periods: a command
    /// answering tick k is applied at tick k + delay) and the round trip it measured (µs, for
    /// the driver's log and refusal).
    Arm {
        delay: u16,
        rtt_us: u32,
    },
    Disarm,
    EStop,
    /// Releases the e-stop this session's EStop engaged; the robot stays disarmed.
    Release,
    /// Client → driver: the torque for the period that follows measurement `for_tick`, and a
    /// virtual push that only a simulated robot applies.
    Command {
        for_tick: u64,
        u: [f64; 2],
        f_ext: [f64; 2],
    },
    Measurement(Measurement),
    StatusRequest,
    Status(DriverStatus),
    /// Latency probe; answered at once by a Pong whose header `echo_ns` is the Ping's `send_ns`.
    Ping,
    Pong,
    /// Driver → client: the request of kind `request` was not carried out, because of `reason`.
    /// `nonce` is the refused Hello's (zero for other requests).
    Refused {
        request: u8,
        reason: Fault,
        nonce: Nonce,
    },
    /// Client → driver: close the session (torque zero, the robot free for another client).
    Bye,
}

impl Body {
    pub fn kind(&self) -> Kind {
        match self {
            Body::Hello { .. } => Kind::Hello,
            Body::Challenge { .. } => Kind::Challenge,
            Body::Welcome { .. } => Kind::Welcome,
            Body::Arm { .. } => Kind::Arm,
            Body::Disarm => Kind::Disarm,
            Body::EStop => Kind::EStop,
            Body::Release => Kind::Release,
            Body::Command { .. } => Kind::Command,
            Body::Measurement(_) => Kind::Measurement,
            Body::StatusRequest => Kind::StatusRequest,
            Body::Status(_) => Kind::Status,
            Body::Ping => Kind::Ping,
            Body::Pong => Kind::Pong,
            Body::Refused { .. } => Kind::Refused,
            Body::Bye => Kind::Bye,
        }
    }
}

/// The header fields besides magic, version, kind and length.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Header {
    /// Session id chosen by the driver in its Welcome; 0 in a Hello and in the Refused of one.
    pub session: u32,
    /// Per sender and session, strictly increasing from 1.
    pub seq: u32,
    /// Sender's monotonic clock at sending (ns).
    pub send_ns: u64,
    /// `send_ns` of the newest datagram the sender had received from its peer (0: none).
    pub echo_ns: u64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Datagram {
    pub header: Header,
    pub body: Body,
}

/// Where a received sequence number stands relative to those already seen from the same sender.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqClass {
    /// Newer than every one seen: process it.
    New,
    /// Seen before: drop it.
    Duplicate,
    /// Older than the newest seen and not seen before (overtaken in transit): drop it, because
    /// a newer datagram already superseded it.
    Reordered,
    /// 64 or more behind the newest: held up in transit for so long that whether it was seen
    /// is no longer kept; drop it as late.
    Stale,
}

/// Classifies sequence numbers with a 64-deep window, so that an old duplicate is told apart
/// from a datagram that was merely overtaken.
#[derive(Debug, Clone, Copy, Default)]
pub struct SeqWindow {
    newest: u32,
    /// Bit i set: `newest − i` was seen.
    seen: u64,
}

impl SeqWindow {
    pub fn classify(&mut self, seq: u32) -> SeqClass {
        if seq > self.newest {
            let shift = seq - self.newest;
            self.seen = if shift >= 64 { 0 } else { self.seen << shift };
            self.seen |= 1;
            self.newest = seq;
            return SeqClass::New;
        }
        let back = self.newest - seq;
        if back >= 64 {
            return SeqClass::Stale;
        }
        // Sequence numbers start at 1: 0 counts as seen.
        if seq == 0 || self.seen & (1 << back) != 0 {
            return SeqClass::Duplicate;
        }
        self.seen |= 1 << back;
        SeqClass::Reordered
    }

    /// Classifies `seq` and counts a datagram that is not new under its class: true when it is
    /// new. Both ends count duplicates and reordered datagrams alike; what a stale one is
    /// depends on the end (`late` at the driver, `superseded` at the adapter).
    pub fn admit(&mut self, seq: u32, link: &mut LinkCounters, stale: &mut u64) -> bool {
        let counter = match self.classify(seq) {
            SeqClass::New => return true,
            SeqClass::Duplicate => &mut link.duplicate,
            SeqClass::Reordered => &mut link.reordered,
            SeqClass::Stale => stale,
        };
        *counter += 1;
        false
    }

    pub fn newest(&self) -> u32 {
        self.newest
    }
}

pub use super::os::monotonic_ns;
