//! A co-simulation master for the controller and plant FMUs, importing them through the `fmi`
//! crate exactly as a tool would: unzip, load the binary, instantiate, set parameters by name,
//! initialize, then step at the communication step in the chosen coupling order.

use super::results::{self, Record};
use super::scenario::RunSpec;
use crate::closed_loop::gains_at;
use crate::closed_loop::Coupling;
use crate::control::{ControllerParams, EstimatorParams, Gains, Inputs, Path};
use crate::model::{ArmParams, Signals};
use crate::plant::{PlantParams, SensorParams};
use fmi::fmi2::import::Fmi2Import;
use fmi::fmi2::instance::{CoSimulation, Common, InstanceCS};
use fmi::traits::FmiImport;
use fmi_schema::fmi2::ScalarVariableElement;
use std::collections::HashMap;
use std::path::Path as FsPath;

/// A parameter value for an FMU variable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Value {
    Real(f64),
    Integer(i32),
    Boolean(bool),
}

impl std::fmt::Display for Value {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Value::Real(v) => write!(f, "{v}"),
            Value::Integer(v) => write!(f, "{v}"),
            Value::Boolean(v) => write!(f, "{v}"),
        }
    }
}

fn pair(out: &mut Vec<(String, Value)>, name: &str, v: [f64; 2]) {
    for (i, x) in v.iter().enumerate() {
        out.push((format!("{name}[{}]", i + 1), Value::Real(*x)));
    }
}

fn arm_parameters(out: &mut Vec<(String, Value)>, a: &ArmParams) {
    pair(out, "l", a.l);
    pair(out, "m", a.m);
    pair(out, "lc", a.lc);
    pair(out, "I", a.inertia);
    out.push(("m_elbow".into(), Value::Real(a.m_elbow)));
    out.push(("m_tip".into(), Value::Real(a.m_tip)));
    out.push(("g".into(), Value::Real(a.g)));
    pair(out, "K", a.k);
    pair(out, "I_M", a.i_m);
}

/// The controller FMU's parameters (docs/interface.md names) for these settings.
pub fn controller_parameters(c: &ControllerParams) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    arm_parameters(&mut out, &c.arm);
    pair(&mut out, "D_d", c.gains.d_d);
    pair(&mut out, "K_d", c.gains.k_d);
    pair(&mut out, "K_tau", c.gains.k_tau);
    pair(&mut out, "K_theta", c.gains.k_theta);
    if let Path::Cosine(line) = &c.path {
        pair(&mut out, "p_o", line.p_o);
        pair(&mut out, "p_f", line.p_f);
        out.push(("t_f".into(), Value::Real(line.t_f)));
    }
    pair(&mut out, "u_max", c.u_max);
    out
}

/// The controller FMU's tunable gains (for a gain schedule while stepping).
pub fn gain_parameters(g: &Gains) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    pair(&mut out, "D_d", g.d_d);
    pair(&mut out, "K_d", g.k_d);
    pair(&mut out, "K_tau", g.k_tau);
    pair(&mut out, "K_theta", g.k_theta);
    out
}

/// The controller FMU's estimator and gain-filter parameters, where they differ from the
/// defaults (so that a run without them sets what it always set).
pub fn online_parameters(e: &EstimatorParams, gain_time_constant: f64) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    if *e != EstimatorParams::default() {
        out.push(("estimate_velocities".into(), Value::Boolean(e.velocities)));
        out.push(("estimate_dF".into(), Value::Boolean(e.force_rate)));
        out.push(("estimator_cutoff_link".into(), Value::Real(e.cutoff_link)));
        out.push(("estimator_cutoff_motor".into(), Value::Real(e.cutoff_motor)));
        out.push(("estimator_cutoff_dF".into(), Value::Real(e.cutoff_force)));
    }
    if gain_time_constant != crate::control::DEFAULT_GAIN_TIME_CONSTANT {
        out.push(("gain_time_constant".into(), Value::Real(gain_time_constant)));
    }
    out
}

/// What the controller FMU cannot know of this run's loop (docs/coupling.md): how this master
/// couples (0 same step, 1 one step later) and the plant's sensor delay, for its
/// stability_radius (docs/control-law.md (37)).
pub fn loop_parameters(spec: &RunSpec) -> Vec<(String, Value)> {
    let coupling = match spec.coupling {
        Coupling::DirectFeedthrough => 0,
        Coupling::OneStepDelay => 1,
    };
    vec![
        ("coupling_delay_steps".into(), Value::Integer(coupling)),
        (
            "sensor_delay_steps".into(),
            Value::Integer(i32::from(spec.sensor.delay)),
        ),
    ]
}

/// The plant FMU's sensor parameters, where the sensors are not ideal.
pub fn sensor_parameters(s: &SensorParams) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    if *s == SensorParams::ideal() {
        return out;
    }
    pair(&mut out, "enc_link", s.link_counts);
    pair(&mut out, "enc_motor", s.motor_counts);
    out.push((
        "velocity_from_counts".into(),
        Value::Boolean(s.velocity_from_counts),
    ));
    out.push(("F_noise".into(), Value::Real(s.force_noise)));
    pair(&mut out, "F_bias", s.force_bias);
    out.push(("F_bandwidth".into(), Value::Real(s.force_bandwidth)));
    out.push(("sensor_delay".into(), Value::Boolean(s.delay)));
    out.push(("sensor_seed".into(), Value::Integer(s.seed as u32 as i32)));
    out
}

/// The plant FMU's parameters (docs/interface.md names) for these settings.
pub fn plant_parameters(p: &PlantParams) -> Vec<(String, Value)> {
    let mut out = Vec::new();
    arm_parameters(&mut out, &p.arm);
    pair(&mut out, "theta_0", p.theta_0);
    pair(&mut out, "b_m", p.b_m);
    out.push(("wall".into(), Value::Boolean(p.wall.is_some())));
    if let Some(w) = &p.wall {
        pair(&mut out, "wall_p", w.point);
        pair(&mut out, "wall_n", w.normal);
        out.push(("wall_k".into(), Value::Real(w.k)));
        out.push(("wall_c".into(), Value::Real(w.c)));
    }
    out.push(("substeps".into(), Value::Integer(p.substeps as i32)));
    if p.rotor2_on_link1 {
        out.push(("rotor2_on_link1".into(), Value::Boolean(true)));
    }
    out
}

#[derive(Debug, thiserror::Error)]
pub enum CosimError {
    #[error("cannot load {path}: {source} (build the FMUs with `cargo run --release -- fmu`)")]
    Load { path: String, source: fmi::Error },
    #[error("{fmu}: no variable `{name}` in its modelDescription.xml")]
    UnknownVariable { fmu: String, name: String },
    #[error("{fmu}: {call} failed at t = {t:.4} s: {status} (see the FMU's log above)")]
    Call {
        fmu: String,
        call: &'static str,
        t: f64,
        status: String,
    },
}

/// An FMU unpacked and its library loaded, with its variables by name: what does not change
/// from one run to the next, made once ([`Pair`] keeps one of each FMU for a worker's runs).
pub struct Fmu {
    name: String,
    shown: String,
    import: Fmi2Import,
    vars: HashMap<String, (u32, Kind)>,
}

impl Fmu {
    /// Unpacks the FMU at `path` and reads its model description.
    pub fn open(path: &FsPath) -> Result<Self, CosimError> {
        let shown = path.display().to_string();
        let import: Fmi2Import =
            fmi::import::from_path(path).map_err(|source| CosimError::Load {
                path: shown.clone(),
                source,
            })?;
        let vars = import
            .model_description()
            .get_model_variables()
            .map(|v| {
                let kind = match v.elem {
                    ScalarVariableElement::Real(_) => Kind::Real,
                    ScalarVariableElement::Integer(_) => Kind::Integer,
                    ScalarVariableElement::Boolean(_) => Kind::Boolean,
                    _ => Kind::Other,
                };
                (v.name.clone(), (v.value_reference, kind))
            })
            .collect();
        Ok(Fmu {
            name: import.model_description().model_name.clone(),
            shown,
            import,
            vars,
        })
    }

    fn instantiate(&self, instance_name: &str) -> Result<InstanceCS, CosimError> {
        // The FMUs log every call they answer when logging is on; ask for that only when this
        // process keeps info lines (RUST_LOG=info), since formatting 40,000 lines a run that a
        // filter drops costs time. Warnings and errors come either way.
        let logging_on = log::max_level() >= log::LevelFilter::Info;
        self.import
            .instantiate_cs(instance_name, false, logging_on)
            .map_err(|source| CosimError::Load {
                path: self.shown.clone(),
                source,
            })
    }
}

/// One instantiated FMU with its variables by name.
pub struct Slave {
    name: String,
    instance_name: String,
    // Declared before `fmu`: the instance is freed before the import's directory goes.
    instance: InstanceCS,
    fmu: std::sync::Arc<Fmu>,
    /// Whether a run has used the instance since it was made or reset.
    used: bool,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Kind {
    Real,
    Integer,
    Boolean,
    Other,
}

impl Slave {
    /// Unpacks, loads and instantiates the FMU at `path`.
    pub fn load(path: &FsPath, instance_name: &str) -> Result<Self, CosimError> {
        Self::of(std::sync::Arc::new(Fmu::open(path)?), instance_name)
    }

    /// A new instance of an FMU already loaded.
    pub fn of(fmu: std::sync::Arc<Fmu>, instance_name: &str) -> Result<Self, CosimError> {
        Ok(Slave {
            name: fmu.name.clone(),
            instance_name: instance_name.to_owned(),
            instance: fmu.instantiate(instance_name)?,
            fmu,
            used: false,
        })
    }

    /// Makes the instance as new for the next run: `fmi2Reset` (every variable back to its
    /// start value), or, where the FMU refuses the reset (after an error it may), a new instance
    /// from the library already loaded. Nothing is unpacked or loaded again.
    pub fn renew(&mut self) -> Result<(), CosimError> {
        if !std::mem::take(&mut self.used) {
            return Ok(());
        }
        if self.instance.reset().is_err() {
            log::info!(
                "{}: fmi2Reset refused, instantiating anew from the loaded library",
                self.name
            );
            // The new instance is made before the old one is freed, so the library stays loaded.
            let fresh = self.fmu.instantiate(&self.instance_name)?;
            self.instance = fresh;
        }
        Ok(())
    }

    fn fail<E: std::fmt::Debug>(&self, call: &'static str, t: f64, e: E) -> CosimError {
        CosimError::Call {
            fmu: self.name.clone(),
            call,
            t,
            status: format!("{e:?}"),
        }
    }

    /// Value references of `names`, in order.
    pub fn vrs(&self, names: &[&str]) -> Result<Vec<u32>, CosimError> {
        names
            .iter()
            .map(|n| {
                self.fmu
                    .vars
                    .get(*n)
                    .map(|v| v.0)
                    .ok_or_else(|| CosimError::UnknownVariable {
                        fmu: self.name.clone(),
                        name: n.to_string(),
                    })
            })
            .collect()
    }

    pub fn set(&mut self, name: &str, value: Value) -> Result<(), CosimError> {
        let &(vr, kind) = self
            .fmu
            .vars
            .get(name)
            .ok_or_else(|| CosimError::UnknownVariable {
                fmu: self.name.clone(),
                name: name.to_string(),
            })?;
        let r = match (value, kind) {
            (Value::Real(v), Kind::Real) => self.instance.set_real(&[vr], &[v]),
            (Value::Integer(v), Kind::Integer) => self.instance.set_integer(&[vr], &[v]),
            (Value::Boolean(v), Kind::Boolean) => self.instance.set_boolean(&[vr], &[v as i32]),
            (v, k) => {
                return Err(self.fail("set", 0.0, format!("{name} is {k:?}, given {v}")));
            }
        };
        r.map(|_| ()).map_err(|e| self.fail("fmi2Set", 0.0, e))
    }

    pub fn setup(&mut self, params: &[(String, Value)], stop: f64) -> Result<(), CosimError> {
        self.used = true;
        self.instance
            .setup_experiment(None, 0.0, Some(stop))
            .map_err(|e| self.fail("fmi2SetupExperiment", 0.0, e))?;
        for (name, value) in params {
            self.set(name, *value)?;
        }
        self.instance
            .enter_initialization_mode()
            .map_err(|e| self.fail("fmi2EnterInitializationMode", 0.0, e))?;
        Ok(())
    }

    pub fn exit_init(&mut self) -> Result<(), CosimError> {
        self.instance
            .exit_initialization_mode()
            .map(|_| ())
            .map_err(|e| self.fail("fmi2ExitInitializationMode", 0.0, e))
    }

    pub fn get(&mut self, vrs: &[u32], out: &mut [f64], t: f64) -> Result<(), CosimError> {
        self.instance
            .get_real(vrs, out)
            .map(|_| ())
            .map_err(|e| self.fail("fmi2GetReal", t, e))
    }

    pub fn put(&mut self, vrs: &[u32], values: &[f64], t: f64) -> Result<(), CosimError> {
        self.instance
            .set_real(vrs, values)
            .map(|_| ())
            .map_err(|e| self.fail("fmi2SetReal", t, e))
    }

    /// Sets a String parameter (FlexibleJointArmHIL's `driver_host`, `key_file`).
    pub fn set_string(&mut self, name: &str, value: &str) -> Result<(), CosimError> {
        let vr = self.vrs(&[name])?[0];
        let v = std::ffi::CString::new(value)
            .map_err(|_| self.fail("fmi2SetString", 0.0, format!("{name}: a NUL byte")))?;
        self.instance
            .set_string(&[vr], &[v])
            .map_err(|e| self.fail("fmi2SetString", 0.0, e))
    }

    pub fn get_integers(&mut self, vrs: &[u32], out: &mut [i32], t: f64) -> Result<(), CosimError> {
        self.instance
            .get_integer(vrs, out)
            .map(|_| ())
            .map_err(|e| self.fail("fmi2GetInteger", t, e))
    }

    pub fn get_bool(&mut self, vr: u32, t: f64) -> Result<bool, CosimError> {
        let mut v = [0];
        self.instance
            .get_boolean(&[vr], &mut v)
            .map_err(|e| self.fail("fmi2GetBoolean", t, e))?;
        Ok(v[0] != 0)
    }

    pub fn step(&mut self, t: f64, h: f64) -> Result<(), CosimError> {
        self.instance
            .do_step(t, h, true)
            .map(|_| ())
            .map_err(|e| self.fail("fmi2DoStep", t, e))
    }

    pub fn terminate(&mut self) {
        let _ = self.instance.terminate();
    }
}

/// The plant's outputs that feed the controller, in the controller's input order; the input of
/// the same name takes each (docs/interface.md keeps the names equal on both sides).
pub const PLANT_OUT_TO_CONTROLLER: &[&str] = Signals::NAMES.split_at(10).0;
/// The controller's measured inputs, named as the plant's outputs.
pub const CONTROLLER_IN: &[&str] = PLANT_OUT_TO_CONTROLLER;
/// The plant's measured force rate, which the runner also feeds to the controller's input of
/// the same name (0 where the sensor gives none: unknown to the law).
pub const FORCE_RATE: &[&str] = Signals::NAMES.split_at(10).1;
const CONTROLLER_OUT: [&str; 11] = [
    "u[1]", "u[2]", "p_d[1]", "p_d[2]", "tau_d[1]", "tau_d[2]", "e_tau[1]", "e_tau[2]", "V",
    "p[1]", "p[2]",
];

/// The controller and plant FMUs of one folder, each unpacked and loaded once, with one instance
/// of each that every run renews ([`Slave::renew`]): what a sweep worker keeps for all its runs.
pub struct Pair {
    ctl: Slave,
    plant: Slave,
    wiring: Wiring,
    /// Wall time of unpacking, loading and instantiating both (s).
    pub load_time: f64,
}

impl Pair {
    pub fn load(fmu_dir: &FsPath) -> Result<Self, CosimError> {
        let start = std::time::Instant::now();
        // The two are unpacked side by side (the copying and parsing of one does not wait for
        // the other's); each is instantiated here.
        let (ctl, plant) = std::thread::scope(|s| {
            let plant = s.spawn(|| Fmu::open(&fmu_dir.join("FlexibleJointArm.fmu")));
            let ctl = Fmu::open(&fmu_dir.join("ImpedanceController.fmu"));
            (ctl, plant.join().expect("unpacking an FMU does not panic"))
        });
        let ctl = Slave::of(std::sync::Arc::new(ctl?), "controller")?;
        let plant = Slave::of(std::sync::Arc::new(plant?), "plant")?;
        Ok(Pair {
            wiring: Wiring::of(&ctl, &plant)?,
            ctl,
            plant,
            load_time: start.elapsed().as_secs_f64(),
        })
    }

    /// Runs the scenario on the renewed instances. On a failed call the records so far are
    /// returned with the error. The last value is the time spent renewing, setting up and
    /// initializing the instances (s).
    pub fn run(&mut self, spec: &RunSpec) -> (Vec<Record>, Option<CosimError>, f64) {
        let mut records = Vec::new();
        let mut setup = 0.0;
        let err = self.run_into(spec, &mut records, &mut setup).err();
        (records, err, setup)
    }

    fn run_into(
        &mut self,
        spec: &RunSpec,
        records: &mut Vec<Record>,
        setup: &mut f64,
    ) -> Result<(), CosimError> {
        let start = std::time::Instant::now();
        let (ctl, plant) = (&mut self.ctl, &mut self.plant);
        ctl.renew()?;
        plant.renew()?;
        let mut ctl_params = controller_parameters(&spec.controller);
        ctl_params.extend(online_parameters(&spec.estimator, spec.gain_time_constant));
        ctl_params.extend(loop_parameters(spec));
        let mut plant_params = plant_parameters(&spec.plant);
        plant_params.extend(sensor_parameters(&spec.sensor));
        ctl.setup(&ctl_params, spec.duration)?;
        plant.setup(&plant_params, spec.duration)?;
        ctl.exit_init()?;
        plant.exit_init()?;
        *setup = start.elapsed().as_secs_f64();
        co_simulate_wired(spec, ctl, plant, &self.wiring, records)?;
        ctl.terminate();
        plant.terminate();
        Ok(())
    }
}

/// Runs the scenario through the two FMUs in `fmu_dir`, loaded for this run alone. On a failed
/// call the records so far are returned with the error. The last value is the time spent
/// loading and initializing (s).
pub fn run(spec: &RunSpec, fmu_dir: &FsPath) -> (Vec<Record>, Option<CosimError>, f64) {
    match Pair::load(fmu_dir) {
        Ok(mut pair) => {
            let (records, err, setup) = pair.run(spec);
            (records, err, pair.load_time + setup)
        }
        Err(e) => (Vec::new(), Some(e), 0.0),
    }
}

/// The connections of the loop as value references, looked up once per pair of FMUs: the
/// plant's outputs to the controller's inputs, the controller's torque to the plant, the push,
/// and what is recorded.
pub struct Wiring {
    plant_out: Vec<u32>,
    plant_in: Vec<u32>,
    ctl_in: Vec<u32>,
    ctl_out: Vec<u32>,
    saturated: u32,
}

impl Wiring {
    pub fn of(ctl: &Slave, plant: &Slave) -> Result<Self, CosimError> {
        let mut plant_out: Vec<&str> = PLANT_OUT_TO_CONTROLLER.to_vec();
        plant_out.extend_from_slice(FORCE_RATE);
        plant_out.extend(["p[1]", "p[2]"]);
        let mut ctl_in: Vec<&str> = CONTROLLER_IN.to_vec();
        ctl_in.extend_from_slice(FORCE_RATE);
        Ok(Wiring {
            plant_out: plant.vrs(&plant_out)?,
            plant_in: plant.vrs(&["u[1]", "u[2]", "F_ext[1]", "F_ext[2]"])?,
            ctl_in: ctl.vrs(&ctl_in)?,
            ctl_out: ctl.vrs(&CONTROLLER_OUT)?,
            saturated: ctl.vrs(&["saturated"])?[0],
        })
    }
}

/// Steps the initialized controller and plant-like FMU (the plant, or FlexibleJointArmHIL) over
/// the scenario, recording each communication point.
pub fn co_simulate(
    spec: &RunSpec,
    ctl: &mut Slave,
    plant: &mut Slave,
    records: &mut Vec<Record>,
) -> Result<(), CosimError> {
    let wiring = Wiring::of(ctl, plant)?;
    co_simulate_wired(spec, ctl, plant, &wiring, records)
}

/// [`co_simulate`] with the connections already looked up.
pub fn co_simulate_wired(
    spec: &RunSpec,
    ctl: &mut Slave,
    plant: &mut Slave,
    wiring: &Wiring,
    records: &mut Vec<Record>,
) -> Result<(), CosimError> {
    let Wiring {
        plant_out,
        plant_in,
        ctl_in,
        ctl_out,
        saturated,
    } = wiring;
    let saturated = *saturated;

    let n = (spec.duration / spec.step).round() as usize;
    records.reserve(n);
    let mut y = [0.0; 14];
    let mut c = [0.0; 11];
    let mut previous_u: Option<[f64; 2]> = None;
    let base = spec.controller.gains;
    let mut targets = base;
    for k in 0..n {
        let t = k as f64 * spec.step;
        // A gain schedule's new targets are tunable parameters set at their communication point.
        let now = gains_at(&base, &spec.gain_schedule, t);
        if now != targets {
            for (name, value) in gain_parameters(&now) {
                ctl.set(&name, value)?;
            }
            targets = now;
        }
        let (f_ext, _) = spec.push.at(t);
        // The push is the plant's input at t; its sensor output F depends on it directly.
        plant.put(&plant_in[2..], &f_ext, t)?;
        plant.get(plant_out, &mut y, t)?;
        // The plant's first twelve outputs are the controller's inputs, in their order.
        let measured = Inputs::from_array(std::array::from_fn(|i| y[i]));
        ctl.put(ctl_in, &y[..12], t)?;
        ctl.get(ctl_out, &mut c, t)?;
        let u = [c[0], c[1]];
        let applied = match spec.coupling {
            Coupling::DirectFeedthrough => u,
            Coupling::OneStepDelay => previous_u.unwrap_or(u),
        };
        previous_u = Some(u);
        plant.put(&plant_in[..2], &applied, t)?;
        records.push(Record {
            t,
            signals: results::unrecorded_rate(measured),
            p: [y[12], y[13]],
            f_ext,
            u,
            p_d: [c[2], c[3]],
            tau_d: [c[4], c[5]],
            e_tau: [c[6], c[7]],
            v: c[8],
            saturated: ctl.get_bool(saturated, t)?,
        });
        ctl.step(t, spec.step)?;
        plant.step(t, spec.step)?;
    }
    Ok(())
}
