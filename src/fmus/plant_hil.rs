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
    expect, units, Capabilities, DefaultExperiment, LogCategory, ModelDescription, TableBuilder,
    Value,
};
use crate::hil::adapter::{AdapterConfig, HilAdapter, StepStatus};
use std::sync::OnceLock;
use std::time::Duration;

pub const ENTRY: ModelEntry = ModelEntry {
    description,
    instantiate,
};

pub use super::arm::io::{DF, DTHETA, DTHETA_M, F, F_EXT, P, THETA, THETA_M, U};

// Value references, in table order after the plant interface.
crate::vr_layout! {
    from super::arm::io::END;
    pub DRIVER_HOST: 1,
    pub DRIVER_PORT: 1,
    pub TIMEOUT: 1,
    pub REALTIME: 1,
}

/// Log category of link events that do not fail a step (a command applied late, an overrun).
pub const LOG_HIL: &str = "logHil";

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
    expect(
        b.fixed_parameter(
            "driver_host",
            Value::String("127.0.0.1".into()),
            None,
            "host name or address of the robot's driver (flexjoint driver)",
        ),
        DRIVER_HOST,
        "driver_host",
    );
    expect(
        b.fixed_parameter(
            "driver_port",
            Value::Integer(47_000),
            None,
            "UDP port of the robot's driver",
        ),
        DRIVER_PORT,
        "driver_port",
    );
    b.bounds(Some(1.0), Some(65_535.0));
    expect(
        b.fixed_parameter(
            "timeout",
            Value::Real(0.1),
            Some("s"),
            "longest wait for the driver in any call, a whole doStep included; a step without \
             its measurement by then returns fmi2Discard; must exceed the step size",
        ),
        TIMEOUT,
        "timeout",
    );
    b.bounds(Some(1e-3), Some(60.0));
    expect(
        b.fixed_parameter(
            "realtime",
            Value::Boolean(true),
            None,
            "fmi2DoStep(t, h) returns no earlier than the wall-clock instant of t + h, counted \
             from arming",
        ),
        REALTIME,
        "realtime",
    );

    let units = units(&["rad", "rad/s", "N", "N/s", "N.m", "m", "s"]);

    let mut log_categories = model::standard_log_categories();
    log_categories.push(LogCategory {
        name: LOG_HIL,
        description: "HIL link events that do not fail a step: a command the driver did not \
                      apply in time, the co-simulation falling behind the robot",
    });

    ModelDescription {
        model_name: "FlexibleJointArmHIL",
        model_identifier: "FlexibleJointArmHIL",
        description: "Hardware-in-the-loop adapter: the FlexibleJointArm plant's inputs and \
                      outputs, served by the robot's driver over UDP (docs/hil-protocol.md)",
        guid: String::new(),
        units,
        log_categories,
        default_experiment: DefaultExperiment {
            start_time: 0.0,
            stop_time: 5.0,
            step_size: 0.001,
        },
        capabilities: Capabilities {
            can_handle_variable_communication_step_size: true,
            can_interpolate_inputs: false,
            max_output_derivative_order: 0,
            can_get_and_set_fmu_state: false,
            can_serialize_fmu_state: false,
            provides_directional_derivative: false,
            can_be_instantiated_only_once_per_process: true,
        },
        variables: b.into_variables(),
        equations_html: EQUATIONS_HTML,
    }
}

const EQUATIONS_HTML: &str = r#"<h2>How it works</h2>
<p>No equations: the robot is the model. At fmi2ExitInitializationMode the adapter opens a session
with the driver named by driver_host and driver_port (Hello, Welcome), arms the robot and takes its
first measurement as the outputs at the start time. Each fmi2DoStep(t, h) sends u and F_ext as the
command answering the measurement of t, then waits for the measurement of the driver tick at
t + h. h must be a multiple of the driver's period (1 ms by default).</p>
<ul>
<li>fmi2OK: the measurement of t + h arrived. If the command was not applied in time, or the
co-simulation fell behind the robot, a line under logHil says so.</li>
<li>fmi2Discard: no measurement within timeout; the outputs keep the last one. The driver's
watchdog zeroes the torque if commands stay away.</li>
<li>fmi2Error: the driver faulted (watchdog, deflection limit, e-stop, sensor) or is gone. The
torque is zero; fmi2Reset and a new initialization re-arm the robot.</li>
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
        _slot: slot,
    }))
}

/// One instance of the adapter.
pub struct HilFmu {
    cfg: Option<AdapterConfig>,
    adapter: Option<HilAdapter>,
    /// Released after the adapter (fields drop in order), so that the robot is disarmed first.
    _slot: ProcessSlot,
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
            let a = HilAdapter::connect(cfg).map_err(|e| {
                error(format!(
                    "cannot open a session with the driver at {host}:{port}: {e}; is \
                     `flexjoint driver` running there?"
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
        let cfg = AdapterConfig {
            host,
            port,
            timeout: Duration::from_secs_f64(timeout),
            realtime: v.boolean(REALTIME),
        };
        if self.cfg.as_ref() != Some(&cfg) {
            self.adapter = None;
        }
        self.cfg = Some(cfg);
        Ok(())
    }

    fn exit_initialization(&mut self, ctx: &mut Context<'_>) -> Result<(), ModelError> {
        let t = ctx.time;
        let a = self.connected()?;
        a.set_push(ctx.values.real2(F_EXT));
        a.arm(t)
            .map_err(|e| error(format!("cannot arm the robot: {e}")))?;
        let info = a.driver_info();
        ctx.log.log(
            Status::Ok,
            LOG_HIL,
            &format!(
                "armed: driver period {} µs, watchdog {} ms, limits u_max {:?} N.m, \
                 du_max {:?} N.m/s, deflection {:?} rad, virtual push {}",
                info.period.as_micros(),
                info.watchdog.as_millis(),
                info.limits.u_max,
                info.limits.du_max,
                info.limits.deflection_max,
                info.virtual_push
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
        let v = &mut *ctx.values;
        v.set_real2(THETA, y.theta);
        v.set_real2(DTHETA, y.dtheta);
        v.set_real2(THETA_M, y.theta_m);
        v.set_real2(DTHETA_M, y.dtheta_m);
        v.set_real2(F, y.f);
        v.set_real2(DF, [0.0; 2]);
        v.set_real2(P, y.p);
        Ok(())
    }

    fn do_step(&mut self, ctx: &mut Context<'_>, h: f64) -> Result<StepOutcome, ModelError> {
        let u = ctx.values.real2(U);
        let f_ext = ctx.values.real2(F_EXT);
        let a = self.connected()?;
        a.set_push(f_ext);
        match a.do_step(ctx.time, h, u) {
            StepStatus::Ok => Ok(StepOutcome::Complete),
            StepStatus::Warning(msg) => {
                ctx.log.log(Status::Warning, LOG_HIL, &msg);
                Ok(StepOutcome::Complete)
            }
            StepStatus::Discard(msg) => Err(ModelError::discard(model::category::DISCARD, msg)),
            StepStatus::Error(msg) => Err(error(format!(
                "{msg} (fmi2Reset and a new initialization re-arm the robot)"
            ))),
        }
    }

    fn restore_state(&mut self, _: &mut Context<'_>, _: &mut Reader<'_>) -> Result<(), ModelError> {
        Err(error(
            "FlexibleJointArmHIL cannot restore a state: the robot does not go back in time",
        ))
    }

    fn reset(&mut self, _: &mut Context<'_>) -> Result<(), ModelError> {
        // Dropping the adapter disarms; the next initialization opens a new session and re-arms.
        self.adapter = None;
        self.cfg = None;
        Ok(())
    }

    fn terminate(&mut self, _: &mut Context<'_>) -> Result<(), ModelError> {
        if let Some(a) = self.adapter.as_mut() {
            a.disarm();
        }
        Ok(())
    }
}
