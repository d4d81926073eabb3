//! The FlexibleJointArmHIL FMU: the plant's inputs and outputs (docs/interface.md), served by a
//! robot through the HIL link instead of a simulation. Each doStep sends `u` to the driver and
//! waits for the measurement of t + h, never longer than `timeout`.
//!
//! The adapter owns a socket and a session with the one robot a process may drive, so it is
//! instantiated at most once per process (claimed through a process-wide name, see
//! [`ProcessSlot`]), and
//! it cannot roll back: the robot does not go back in time.

use super::arm::{AXIS, JOINT};
use crate::fmi::model::{
    self, Context, InstanceArgs, Logger, Model, ModelEntry, ModelError, Reader, Status, StepOutcome,
};
use crate::fmi::table::{
    expect, fixed_parameter, LogCategory, ModelDescription, TableBuilder, Value,
};
use crate::hil::adapter::{AdapterConfig, HilAdapter, StepStatus};
use crate::hil::auth::{Auth, Psk};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

pub const ENTRY: ModelEntry = ModelEntry {
    description,
    build: build_description,
    instantiate,
};

pub use super::arm::io::{DF, DTHETA, DTHETA_M, F, F_EXT, P, THETA, THETA_M, U};

// Value references, in table order after the plant interface; the link's diagnostics come after
// every variable the adapter shares with FlexibleJointArm.
crate::vr_layout! {
    from super::arm::io::END;
    pub DRIVER_HOST: 1,
    pub DRIVER_PORT: 1,
    pub TIMEOUT: 1,
    pub REALTIME: 1,
    pub KEY_FILE: 1,
    pub INSECURE: 1,
    pub LATE_COMMANDS: 1,
    pub HELD_PERIODS: 1,
    pub MISSED_DEADLINES: 1,
    pub OVERRUNS: 1,
    pub LINK_RTT: 1,
    pub COMMAND_DELAY: 1,
    pub ARMING_RTT: 1,
    pub COMMANDS_SENT: 1,
    pub COMMANDS_APPLIED: 1,
    pub LOST_COMMANDS: 1,
    pub REJECTED_COMMANDS: 1,
    pub PENDING_COMMANDS: 1,
    pub MIN_COMMAND_DELAY: 1,
}

/// Log category of link events that do not fail a step (a command applied late, an overrun).
pub const LOG_HIL: &str = "logHil";

/// At most one logHil line per this long about link events; the ones in between are counted in
/// the next line (and always in the outputs).
const NOTE_INTERVAL: Duration = Duration::from_secs(1);

pub fn description() -> &'static ModelDescription {
    static CELL: OnceLock<ModelDescription> = OnceLock::new();
    model::cached(&CELL, build_description)
}

fn build_description() -> ModelDescription {
    let mut b = TableBuilder::new();
    let (axis, joint) = (AXIS, JOINT);
    let measured = "measured by the robot at the communication point";
    super::arm::io::declare(&mut b, &|name, i| match name {
        "u" => format!(
            "motor torque of {}, held over the step; the driver clips it to its limits",
            joint[i]
        ),
        "F_ext" => format!(
            "a push at the end effector, workspace {}: applied by a simulated robot only \
             (a physical arm is pushed by a hand)",
            axis[i]
        ),
        "theta" => format!("link angle q (encoder) of {}, {measured}", joint[i]),
        "dtheta" => format!("link velocity of {}, {measured}", joint[i]),
        "theta_m" => format!(
            "motor angle after the gear (encoder) of {}, {measured}",
            joint[i]
        ),
        "dtheta_m" => format!("motor velocity after the gear of {}, {measured}", joint[i]),
        "F" => format!(
            "end-effector force sensor, workspace {}: the force acting on the robot \
             (environment contact, plus F_ext on a simulated robot)",
            axis[i]
        ),
        "dF" => format!(
            "rate of the sensor force, workspace {}: always 0, which the controller reads as \
             unknown (the driver measures no force rate; estimate it in the controller, \
             estimate_dF)",
            axis[i]
        ),
        _ => format!(
            "end-effector position from the encoders, workspace {}",
            axis[i]
        ),
    });
    fixed_parameter(
        &mut b,
        DRIVER_HOST,
        "driver_host",
        Value::String("127.0.0.1".into()),
        None,
        "host name or address of the robot's driver (flexjoint driver)",
    );
    fixed_parameter(
        &mut b,
        DRIVER_PORT,
        "driver_port",
        Value::Integer(47_000),
        None,
        "UDP port of the robot's driver",
    )
    .bounds(Some(1.0), Some(65_535.0));
    fixed_parameter(
        &mut b,
        TIMEOUT,
        "timeout",
        Value::Real(0.1),
        Some("s"),
        "longest wait for the driver in any call, a whole doStep included; a step without \
         its measurement by then returns Discard; must exceed the step size",
    )
    .bounds(Some(1e-3), Some(60.0));
    fixed_parameter(
        &mut b,
        REALTIME,
        "realtime",
        Value::Boolean(true),
        None,
        "a step (fmiXDoStep(t, h)) ends when the driver's measurement of the tick of t + h is in, \
         so the driver's ticks pace the co-simulation (a measurement taken late costs that step \
         alone); the robot cannot be outrun, so false paces the same way",
    );
    fixed_parameter(
        &mut b,
        KEY_FILE,
        "key_file",
        Value::String(String::new()),
        None,
        "path of the driver's pre-shared key (the file given to `flexjoint driver \
         --key-file`, made by `flexjoint keygen`; mode 0600): every datagram is \
         authenticated with it. Required unless insecure",
    );
    fixed_parameter(
        &mut b,
        INSECURE,
        "insecure",
        Value::Boolean(false),
        None,
        "no key: only against a simulated robot whose driver runs with --insecure on a \
         trusted host; refused with a physical robot",
    );
    expect(
        b.integer_output(
            "late_commands",
            Some(vec![]),
            "link diagnostics, since arming: commands the driver dropped as late (they came after \
             their tick, or a newer one overtook them), as the driver counts them; the torque \
             before was held",
        ),
        LATE_COMMANDS,
        "late_commands",
    );
    expect(
        b.integer_output(
            "held_periods",
            Some(vec![]),
            "link diagnostics, since arming: driver periods run on a held torque (no fresh \
             command in them), as the driver counts them",
        ),
        HELD_PERIODS,
        "held_periods",
    );
    expect(
        b.integer_output(
            "missed_deadlines",
            Some(vec![]),
            "link diagnostics, since arming: deadlines the driver's 1 kHz loop missed (the \
             torque was held over them)",
        ),
        MISSED_DEADLINES,
        "missed_deadlines",
    );
    expect(
        b.integer_output(
            "overruns",
            Some(vec![]),
            "link diagnostics, since arming: steps that ended on a later driver tick than t + h \
             (the co-simulation behind the robot; the next steps catch up)",
        ),
        OVERRUNS,
        "overruns",
    );
    expect(
        b.real_output(
            "link_rtt",
            Some("s"),
            Some(vec![]),
            "link diagnostics: from sending a recent command to receiving the newest \
             measurement, which echoes it (the link's round trip plus the wait for the \
             driver's tick)",
        ),
        LINK_RTT,
        "link_rtt",
    );
    expect(
        b.integer_output(
            "command_delay",
            Some(vec![]),
            "the command delay d agreed at arming (driver periods): a command answering the \
             measurement of tick k is applied at tick k + d; 0 on a fast link. Give it to the \
             controller's loop_delay_steps (in its steps) for its stability check",
        ),
        COMMAND_DELAY,
        "command_delay",
    );
    expect(
        b.real_output(
            "arming_rtt",
            Some("s"),
            Some(vec![]),
            "the longest round trip of the latency probes at arming, from which command_delay \
             was agreed",
        ),
        ARMING_RTT,
        "arming_rtt",
    );
    let counts = [
        (
            COMMANDS_SENT,
            "commands_sent",
            "commands sent, one per step; commands_sent = commands_applied + late_commands + \
             lost_commands + rejected_commands + pending_commands",
        ),
        (
            COMMANDS_APPLIED,
            "commands_applied",
            "commands the driver applied at their tick, as it counts them",
        ),
        (
            LOST_COMMANDS,
            "lost_commands",
            "commands whose tick the driver has reported and that it never received (lost on \
             the link; one still on its way counts late when it comes)",
        ),
        (
            REJECTED_COMMANDS,
            "rejected_commands",
            "commands the driver rejected (invalid, or their tick came while not armed), as it \
             counts them",
        ),
        (
            PENDING_COMMANDS,
            "pending_commands",
            "commands whose tick (for_tick + command_delay) is still to come",
        ),
    ];
    for (vr, name, what) in counts {
        expect(
            b.integer_output(
                name,
                Some(vec![]),
                &format!("link diagnostics, since arming: {what}"),
            ),
            vr,
            name,
        );
    }
    fixed_parameter(
        &mut b,
        MIN_COMMAND_DELAY,
        "min_command_delay",
        Value::Integer(0),
        None,
        "agree at arming on at least this command delay (driver periods), whatever the \
         link's round trip asks for: a loop delay that is the same on every link (0: the \
         round trip decides)",
    )
    .bounds(
        Some(0.0),
        Some(f64::from(crate::hil::driver::MAX_DELAY_LIMIT)),
    );

    let mut d = super::arm::description(
        "FlexibleJointArmHIL",
        "Hardware-in-the-loop adapter: the FlexibleJointArm plant's inputs and outputs, served \
         by the robot's driver over UDP (docs/hil-protocol.md)",
        &["rad", "rad/s", "N", "N/s", "N.m", "m", "s"],
        b,
        EQUATIONS_HTML,
    );
    d.log_categories.push(LogCategory {
        name: LOG_HIL,
        description: "HIL link events that do not fail a step: a command the driver did not \
                      apply in time, the co-simulation falling behind the robot (at most one line \
                      a second; every one is counted in the link-diagnostic outputs)",
    });
    d.capabilities.can_be_instantiated_only_once_per_process = true;
    d
}

const EQUATIONS_HTML: &str = r#"<h2>How it works</h2>
<p>No equations: the robot is the model. At fmiXExitInitializationMode the adapter opens a session
with the driver named by driver_host and driver_port (Hello, Welcome), arms the robot and takes its
first measurement as the outputs at the start time. Each fmiXDoStep(t, h) sends u and F_ext as the
command answering the measurement of t, then waits for the measurement of the driver tick at
t + h. h must be a multiple of the driver's period (1 ms by default).</p>
<p>Before arming it measures the link's round trip (16 pings) and agrees with the driver on a
command delay of command_delay periods (at least min_command_delay): a command answering tick k is
applied at tick k + command_delay, so a link of several milliseconds runs with every command
applied; a link beyond the driver's budget is refused at initialization, with its round trip in
the message. Give the delay to the controller's loop_delay_steps for its stability check.</p>
<p>Every datagram is authenticated with the key in key_file (the driver's --key-file); a session
belongs to this FMU until it terminates, is reset or freed, or stays silent past the driver's
lease.</p>
<ul>
<li>OK: the measurement of t + h arrived. If the command was not applied in time (the driver
held the previous torque), or the co-simulation fell behind the robot, a line under logHil says
so (at most one a second), and the link-diagnostic outputs count it (commands_sent =
commands_applied + late_commands + lost_commands + rejected_commands + pending_commands;
held_periods, missed_deadlines, overruns): these are events of normal operation, never a
warning.</li>
<li>Discard: no measurement within timeout; the outputs keep the last one. The driver's
watchdog zeroes the torque if commands stay away.</li>
<li>Error: the driver faulted (watchdog, deflection limit, e-stop, sensor), closed the
session, or is gone. The torque is zero; fmiXReset and a new initialization re-arm the robot.</li>
</ul>
<p>Safety lives in the driver (docs/hil-protocol.md): torque, torque-rate and spring-deflection
limits, the watchdog and the e-stop hold whatever this FMU or the network does.</p>
"#;

/// The process's claim on the robot: an abstract Unix socket named after the process id. A
/// static flag would not do, because a master that imports the FMU twice loads two copies of
/// the library (from two unpacked folders), each with its own statics; the socket name is one
/// per process whichever copy binds it, and the kernel releases it with the process.
struct ProcessSlot {
    _socket: std::os::unix::net::UnixDatagram,
}

impl ProcessSlot {
    fn claim() -> std::io::Result<ProcessSlot> {
        use std::os::linux::net::SocketAddrExt;
        let name = format!("flexjoint-hil-adapter-{}", std::process::id());
        let addr = std::os::unix::net::SocketAddr::from_abstract_name(name.as_bytes())?;
        std::os::unix::net::UnixDatagram::bind_addr(&addr).map(|s| ProcessSlot { _socket: s })
    }
}

fn instantiate(_: &InstanceArgs<'_>, _: &dyn Logger) -> Result<Box<dyn Model>, ModelError> {
    let slot = ProcessSlot::claim().map_err(|e| {
        let why = if e.kind() == std::io::ErrorKind::AddrInUse {
            "another instance exists in this process".to_owned()
        } else {
            e.to_string()
        };
        ModelError::error(
            model::category::ERROR,
            format!(
                "FlexibleJointArmHIL is instantiated once per process (it drives one robot): \
                 {why}; free the other instance first"
            ),
        )
    })?;
    Ok(Box::new(HilFmu {
        cfg: None,
        adapter: None,
        notes: NoteLimiter::default(),
        _slot: slot,
    }))
}

/// Link events reach the log at most once per [`NOTE_INTERVAL`], each line saying how many
/// were not logged since the one before.
#[derive(Default)]
struct NoteLimiter {
    last: Option<Instant>,
    suppressed: u64,
}

impl NoteLimiter {
    fn note(&mut self, log: &dyn Logger, msg: &str) {
        let now = Instant::now();
        if self
            .last
            .is_some_and(|l| now.duration_since(l) < NOTE_INTERVAL)
        {
            self.suppressed += 1;
            return;
        }
        let line = if self.suppressed > 0 {
            format!(
                "{msg} ({} more link event{} since the last line; the link-diagnostic outputs \
                 count every one)",
                self.suppressed,
                if self.suppressed == 1 { "" } else { "s" }
            )
        } else {
            msg.to_owned()
        };
        log.log(Status::Ok, LOG_HIL, &line);
        self.last = Some(now);
        self.suppressed = 0;
    }
}

/// One instance of the adapter.
pub struct HilFmu {
    cfg: Option<AdapterConfig>,
    adapter: Option<HilAdapter>,
    notes: NoteLimiter,
    /// Released after the adapter (fields drop in order), so that the robot is disarmed first.
    _slot: ProcessSlot,
}

/// The link's authentication as the log shows it: the key's fingerprint, which the driver prints
/// in its first line, so that an operator can see both ends hold the same key
/// (docs/hil-protocol.md, "The key").
fn key_words(auth: &Auth) -> String {
    match auth {
        Auth::Key(k) => format!(
            "authenticated (HMAC-SHA-256), key fingerprint {}",
            k.fingerprint()
        ),
        Auth::Insecure => "INSECURE (no key)".into(),
    }
}

fn error(msg: impl Into<String>) -> ModelError {
    ModelError::error(model::category::ERROR, msg)
}

impl HilFmu {
    fn config(&self) -> Result<AdapterConfig, ModelError> {
        self.cfg
            .clone()
            .ok_or_else(|| error("the adapter's parameters were never checked"))
    }

    /// Opens the session on first need, so that outputs read during initialization are the
    /// robot's actual pose.
    fn connected(&mut self) -> Result<&mut HilAdapter, ModelError> {
        if self.adapter.is_none() {
            let cfg = self.config()?;
            let (host, port) = (cfg.host.clone(), cfg.port);
            let key = key_words(&cfg.auth);
            let a = HilAdapter::connect(cfg).map_err(|e| {
                error(format!(
                    "cannot open a session with the driver at {host}:{port} ({key}): {e}"
                ))
            })?;
            self.adapter = Some(a);
        }
        Ok(self.adapter.as_mut().expect("just set"))
    }
}

impl Model for HilFmu {
    fn parameters_changed(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let v = &*ctx.values;
        let host = v.string(DRIVER_HOST).trim().to_owned();
        if host.is_empty() {
            return Err(error(
                "driver_host is empty; name the driver's host or address",
            ));
        }
        let port = v.integer(DRIVER_PORT);
        let port = u16::try_from(port)
            .ok()
            .filter(|p| *p != 0)
            .ok_or_else(|| error(format!("driver_port = {port}: must be 1 to 65535")))?;
        let timeout = v.real(TIMEOUT);
        if !(1e-3..=60.0).contains(&timeout) {
            return Err(error(format!(
                "timeout = {timeout} s: must be between 0.001 and 60 s"
            )));
        }
        let min_delay = v.integer(MIN_COMMAND_DELAY);
        let min_delay = u16::try_from(min_delay)
            .ok()
            .filter(|d| *d <= crate::hil::driver::MAX_DELAY_LIMIT)
            .ok_or_else(|| {
                error(format!(
                    "min_command_delay = {min_delay}: must be 0 to {}",
                    crate::hil::driver::MAX_DELAY_LIMIT
                ))
            })?;
        let key_file = v.string(KEY_FILE).trim().to_owned();
        let auth = match (key_file.is_empty(), v.boolean(INSECURE)) {
            (false, true) => {
                return Err(error(
                    "key_file and insecure = true exclude each other: clear one",
                ))
            }
            (false, false) => Auth::Key(
                Psk::from_file(std::path::Path::new(&key_file))
                    .map_err(|e| error(format!("key_file: {e}")))?,
            ),
            (true, true) => Auth::Insecure,
            (true, false) => {
                return Err(error(
                    "key_file is empty: name the driver's key file (the file given to \
                     `flexjoint driver --key-file`, made by `flexjoint keygen PATH`), or set \
                     insecure = true for a simulated driver started with --insecure",
                ))
            }
        };
        let cfg = AdapterConfig {
            host,
            port,
            timeout: Duration::from_secs_f64(timeout),
            realtime: v.boolean(REALTIME),
            auth,
            min_delay,
        };
        if self.cfg.as_ref() != Some(&cfg) {
            self.adapter = None;
        }
        self.cfg = Some(cfg);
        Ok(())
    }

    fn exit_initialization(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let t = ctx.time;
        // A failed initialization arms nothing; the FMI layer adds where the instance is left
        // and which calls lead on, in the master's version's words.
        let failed = |e: ModelError| {
            error(format!(
                "initialization failed and nothing was armed (the torque is zero): {}",
                e.message
            ))
        };
        let a = self.connected().map_err(failed)?;
        a.set_push(ctx.values.real2(F_EXT));
        a.arm(t)
            .map_err(|e| failed(error(format!("cannot arm the robot: {e}"))))?;
        let info = a.driver_info();
        ctx.log.log(
            Status::Ok,
            LOG_HIL,
            &format!(
                "armed: driver period {} µs, watchdog {} ms, lease {} ms, limits u_max {:?} \
                 N.m, du_max {:?} N.m/s, deflection {:?} rad, f_ext {:?} N, virtual push {}; \
                 driver loop SCHED_FIFO {}, memory locked {}, CPU {}, spin {} µs; link {}; \
                 round trip {:.3} ms (longest of {} probes), command delay {} period(s) (the \
                 driver's budget {})",
                info.period.as_micros(),
                info.watchdog.as_millis(),
                info.lease.as_millis(),
                info.limits.u_max,
                info.limits.du_max,
                info.limits.deflection_max,
                info.limits.f_ext_max,
                info.virtual_push,
                info.host.realtime,
                info.host.memory_locked,
                info.host.cpu.map_or("any".into(), |c| c.to_string()),
                info.host.spin_ns / 1000,
                key_words(&a.config().auth),
                a.link_stats().arming_rtt * 1e3,
                crate::hil::adapter::RTT_PROBES,
                a.link_stats().command_delay,
                info.max_delay
            ),
        );
        Ok(())
    }

    fn update_outputs(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let f_ext = ctx.values.real2(F_EXT);
        let a = self.connected()?;
        a.set_push(f_ext);
        if a.last_measurement().is_none() {
            a.refresh()
                .map_err(|e| error(format!("no measurement from the driver: {e}")))?;
        }
        let y = a.outputs();
        super::arm::io::set_outputs(ctx.values, &y.signals, y.p);
        let v = &mut *ctx.values;
        let l = a.link_stats();
        let int = |x: u64| i32::try_from(x).unwrap_or(i32::MAX);
        v.set_integer(LATE_COMMANDS, int(l.late_commands));
        v.set_integer(HELD_PERIODS, int(l.held_periods.into()));
        v.set_integer(MISSED_DEADLINES, int(l.missed_deadlines.into()));
        v.set_integer(OVERRUNS, int(l.overruns));
        v.set_real(LINK_RTT, l.link_rtt);
        v.set_integer(COMMAND_DELAY, int(l.command_delay));
        v.set_real(ARMING_RTT, l.arming_rtt);
        v.set_integer(COMMANDS_SENT, int(l.commands_sent));
        v.set_integer(COMMANDS_APPLIED, int(l.commands_applied));
        v.set_integer(LOST_COMMANDS, int(l.lost_commands));
        v.set_integer(REJECTED_COMMANDS, int(l.rejected_commands));
        v.set_integer(PENDING_COMMANDS, int(l.pending_commands));
        Ok(())
    }

    fn do_step(&mut self, ctx: &mut Context<'_>, h: f64) -> Result<StepOutcome, ModelError> {
        let u = ctx.values.real2(U);
        let f_ext = ctx.values.real2(F_EXT);
        let a = self.connected()?;
        a.set_push(f_ext);
        match a.do_step(ctx.time, h, u) {
            StepStatus::Ok => Ok(StepOutcome::Complete),
            // Expected events of normal operation (docs/status-policy.md): the step's result is
            // the robot's, so the status is OK; the log and the outputs tell what happened.
            StepStatus::Noted(msg) => {
                self.notes.note(ctx.log, &msg);
                Ok(StepOutcome::Complete)
            }
            StepStatus::Discard(msg) => Err(ModelError::discard(model::category::DISCARD, msg)),
            StepStatus::Error(msg) => Err(error(format!(
                "{msg} (reset the instance and initialize it again to re-arm the robot)"
            ))),
        }
    }

    fn restore_state(&mut self, _: &mut Context<'_>, _: &mut Reader<'_>) -> Result<(), ModelError> {
        Err(error(
            "FlexibleJointArmHIL cannot restore a state: the robot does not go back in time",
        ))
    }

    fn reset(&mut self, _: &mut Context<'_>) -> Result<(), ModelError> {
        // Dropping the adapter closes the session (Bye: torque zero, the robot free); the next
        // initialization opens a new session and re-arms.
        self.adapter = None;
        self.cfg = None;
        self.notes = NoteLimiter::default();
        Ok(())
    }

    fn terminate(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        // The robot is free for another client at once, rather than after the lease; the last
        // measurement stays for the outputs a master may still read.
        if let Some(a) = self.adapter.as_mut() {
            if let Err(e) = a.close() {
                ctx.log.log(
                    Status::Ok,
                    LOG_HIL,
                    &format!("closing the session: {e}; the driver's lease closes it"),
                );
            }
        }
        Ok(())
    }
}
