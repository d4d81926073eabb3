//! The variable table: the one source of truth from which every model description (FMI 2.0 and
//! FMI 3.0), the documentation pages and the run-time checks are generated.
//!
//! Nothing here is specific to one FMI version: the names of causality, variability and initial
//! follow FMI 2.0, which FMI 3.0 keeps (FMI 3.0 adds `structuralParameter` and array dimensions,
//! which this table can grow without touching the models that do not use them).

use std::fmt::Write as _;

/// A value reference. Value references are unique over all types (FMI 3.0 demands it, FMI 2.0
/// allows it) and dense from [`FIRST_VR`], so a value store is a plain vector indexed by them.
pub type Vr = u32;

/// The first value reference of a table. 0 is left free for FMI 3.0's independent variable `time`,
/// so that both descriptions of a model share every other value reference.
pub const FIRST_VR: Vr = 1;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Causality {
    Parameter,
    CalculatedParameter,
    Input,
    Output,
    Local,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variability {
    Constant,
    Fixed,
    Tunable,
    Discrete,
    Continuous,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Initial {
    Exact,
    Approx,
    Calculated,
}

/// A value of one of the four FMI 2.0 base types.
#[derive(Debug, Clone, PartialEq)]
pub enum Value {
    Real(f64),
    Integer(i32),
    Boolean(bool),
    String(String),
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Type {
    Real,
    Integer,
    Boolean,
    String,
}

impl Value {
    pub fn ty(&self) -> Type {
        match self {
            Value::Real(_) => Type::Real,
            Value::Integer(_) => Type::Integer,
            Value::Boolean(_) => Type::Boolean,
            Value::String(_) => Type::String,
        }
    }
}

impl Type {
    /// The element name in FMI 2.0 (`Real`, `Integer`, …).
    pub fn fmi2_name(self) -> &'static str {
        match self {
            Type::Real => "Real",
            Type::Integer => "Integer",
            Type::Boolean => "Boolean",
            Type::String => "String",
        }
    }

    /// The element name in FMI 3.0 (`Float64`, `Int32`, …).
    pub fn fmi3_name(self) -> &'static str {
        match self {
            Type::Real => "Float64",
            Type::Integer => "Int32",
            Type::Boolean => "Boolean",
            Type::String => "String",
        }
    }
}

/// One variable of a model.
#[derive(Debug, Clone, PartialEq)]
pub struct Variable {
    pub vr: Vr,
    /// Structured name (`theta[1]`), as docs/interface.md fixes it.
    pub name: String,
    pub description: String,
    pub causality: Causality,
    pub variability: Variability,
    /// `None` = the standard's default for the causality/variability pair (and no attribute).
    pub initial: Option<Initial>,
    /// The start value. For a calculated output it is only the value held before the first
    /// computation and is not declared in the model description.
    pub start: Value,
    /// Unit name, declared in [`ModelDescription::units`] (Real only).
    pub unit: Option<&'static str>,
    pub min: Option<f64>,
    pub max: Option<f64>,
    /// For outputs: the inputs it depends on at the same communication point (direct
    /// feedthrough). `Some(vec![])` means it depends on none; `None` means on all (the standard's
    /// default when `dependencies` is absent).
    pub depends_on: Option<Vec<Vr>>,
}

impl Variable {
    pub fn ty(&self) -> Type {
        self.start.ty()
    }

    /// Whether the start value is written to the model description (FMI 2.0 table of
    /// causality × variability × initial: calculated variables have none).
    pub fn declares_start(&self) -> bool {
        self.effective_initial() != Some(Initial::Calculated)
    }

    /// `initial`, or the standard's default for this causality and variability.
    pub fn effective_initial(&self) -> Option<Initial> {
        if self.initial.is_some() {
            return self.initial;
        }
        use Causality as C;
        use Variability as V;
        match (self.causality, self.variability) {
            (C::Parameter, _) => Some(Initial::Exact),
            (C::CalculatedParameter, _) => Some(Initial::Calculated),
            (C::Output | C::Local, V::Constant) => Some(Initial::Exact),
            (C::Output | C::Local, _) => Some(Initial::Calculated),
            (C::Input, _) => None,
        }
    }

    /// Whether a master may set it in the instantiated state and in initialization mode.
    pub fn settable_before_init(&self) -> bool {
        self.variability != Variability::Constant
            && (matches!(self.causality, Causality::Parameter | Causality::Input)
                || (self.causality == Causality::Local
                    && self.effective_initial() != Some(Initial::Calculated))
                || (self.causality == Causality::Output
                    && self.effective_initial() == Some(Initial::Exact)))
    }

    /// Whether a master may set it after initialization (inputs and tunable parameters).
    pub fn settable_after_init(&self) -> bool {
        self.causality == Causality::Input
            || (self.causality == Causality::Parameter && self.variability == Variability::Tunable)
    }

    /// Whether the model computes it (outputs, calculated parameters and locals).
    pub fn is_computed(&self) -> bool {
        matches!(
            self.causality,
            Causality::Output | Causality::CalculatedParameter | Causality::Local
        )
    }
}

/// A unit in SI base units (FMI 2.0 `BaseUnit`, FMI 3.0 likewise), with `factor`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unit {
    pub name: &'static str,
    /// Exponents of kg, m, s, A, K, mol, cd, rad.
    pub kg: i8,
    pub m: i8,
    pub s: i8,
    pub rad: i8,
    pub factor: f64,
}

impl Unit {
    pub const fn si(name: &'static str, kg: i8, m: i8, s: i8, rad: i8) -> Self {
        Unit {
            name,
            kg,
            m,
            s,
            rad,
            factor: 1.0,
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct LogCategory {
    pub name: &'static str,
    pub description: &'static str,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DefaultExperiment {
    pub start_time: f64,
    pub stop_time: f64,
    pub step_size: f64,
}

/// The capability flags. Only true flags are written (false is the standard's default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Capabilities {
    pub can_handle_variable_communication_step_size: bool,
    /// The model accepts input derivatives (`fmi2SetRealInputDerivatives`).
    pub can_interpolate_inputs: bool,
    pub max_output_derivative_order: u32,
    pub can_get_and_set_fmu_state: bool,
    pub can_serialize_fmu_state: bool,
    pub provides_directional_derivative: bool,
    pub can_be_instantiated_only_once_per_process: bool,
}

/// Everything a model description says about one model.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelDescription {
    pub model_name: &'static str,
    /// The FMU's file stem and the name of its shared library.
    pub model_identifier: &'static str,
    pub description: &'static str,
    /// GUID (FMI 2.0) / instantiation token (FMI 3.0): a hash of the table, see [`Self::guid`].
    pub guid: String,
    pub units: Vec<Unit>,
    pub log_categories: Vec<LogCategory>,
    pub default_experiment: DefaultExperiment,
    pub capabilities: Capabilities,
    pub variables: Vec<Variable>,
    /// HTML fragment with the model's equations for `documentation/index.html`.
    pub equations_html: &'static str,
}

/// Why a table is malformed. Only a programming error of a model binding gives one; the tests of
/// every model build its table, so none reaches a user.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("variable table of {model}: {reason}")]
pub struct TableError {
    pub model: &'static str,
    pub reason: String,
}

impl ModelDescription {
    /// Checks the table and computes its GUID ([`super::model::cached`] keeps the result for
    /// Rust callers; each instance made through the C ABI owns one).
    pub fn finish(mut self) -> Result<Self, TableError> {
        let err = |reason: String| TableError {
            model: self.model_name,
            reason,
        };
        for (i, v) in self.variables.iter().enumerate() {
            if v.vr != FIRST_VR + i as Vr {
                return Err(err(format!(
                    "`{}` has value reference {}, expected {} (dense, in table order)",
                    v.name,
                    v.vr,
                    FIRST_VR + i as Vr
                )));
            }
            if self.variables[..i].iter().any(|w| w.name == v.name) {
                return Err(err(format!("`{}` is declared twice", v.name)));
            }
            if v.description.is_empty() {
                return Err(err(format!("`{}` has no description", v.name)));
            }
            if let Some(u) = v.unit {
                if v.ty() != Type::Real {
                    return Err(err(format!("`{}` is not Real but has a unit", v.name)));
                }
                if !self.units.iter().any(|d| d.name == u) {
                    return Err(err(format!("unit `{u}` of `{}` is not declared", v.name)));
                }
            }
            if let Some(deps) = &v.depends_on {
                if v.causality != Causality::Output {
                    return Err(err(format!(
                        "`{}` has dependencies but is no output",
                        v.name
                    )));
                }
                for d in deps {
                    let ok = self
                        .variables
                        .get(d.wrapping_sub(FIRST_VR) as usize)
                        .is_some_and(|w| w.causality == Causality::Input);
                    if !ok {
                        return Err(err(format!(
                            "`{}` depends on value reference {d}, which is no input",
                            v.name
                        )));
                    }
                }
            }
            if let Value::Real(x) = v.start {
                if v.declares_start() && !x.is_finite() {
                    return Err(err(format!("`{}` has a non-finite start", v.name)));
                }
            }
        }
        self.guid = guid_of(&self.canonical());
        Ok(self)
    }

    pub fn variable(&self, vr: Vr) -> Option<&Variable> {
        self.variables.get(vr.checked_sub(FIRST_VR)? as usize)
    }

    pub fn by_name(&self, name: &str) -> Option<&Variable> {
        self.variables.iter().find(|v| v.name == name)
    }

    /// Index of a log category by name.
    pub fn log_category(&self, name: &str) -> Option<usize> {
        self.log_categories.iter().position(|c| c.name == name)
    }

    pub fn outputs(&self) -> impl Iterator<Item = &Variable> {
        self.variables
            .iter()
            .filter(|v| v.causality == Causality::Output)
    }

    /// Everything that a master relies on, in a fixed text form: any change to it changes the
    /// GUID, so an FMU whose binary and model description disagree is refused at instantiation.
    fn canonical(&self) -> String {
        let mut s = format!(
            "{}|{}|{:?}|{:?}\n",
            self.model_name, self.model_identifier, self.capabilities, self.default_experiment
        );
        for u in &self.units {
            let _ = writeln!(s, "{u:?}");
        }
        for c in &self.log_categories {
            let _ = writeln!(s, "{}", c.name);
        }
        for v in &self.variables {
            let _ = writeln!(
                s,
                "{}|{}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}",
                v.vr,
                v.name,
                v.causality,
                v.variability,
                v.initial,
                v.start,
                v.unit,
                v.min,
                v.max,
                v.depends_on
            );
        }
        s
    }
}

/// A GUID-formatted 128-bit FNV-1a hash: stable across builds, platforms and compiler versions
/// (`std`'s hashers promise none of that).
fn guid_of(text: &str) -> String {
    let mut h: u128 = 0x6c62272e07bb014262b821756295c58d;
    for b in text.bytes() {
        h ^= b as u128;
        h = h.wrapping_mul(0x0000000001000000000000000000013b);
    }
    let x = format!("{h:032x}");
    format!(
        "{{{}-{}-{}-{}-{}}}",
        &x[0..8],
        &x[8..12],
        &x[12..16],
        &x[16..20],
        &x[20..32]
    )
}

/// Declares a model's value references as constants, in table order from [`FIRST_VR`], each the
/// previous one plus the previous variable's width (2 for a pair `x[1]`, `x[2]`):
///
/// ```ignore
/// vr_layout! { pub THETA: 2, pub DTHETA: 2, pub V: 1, pub SATURATED: 1 }
/// ```
///
/// so that nothing is numbered by hand; the table builder checks each when the table is built.
/// A layout can start where another ends: `vr_layout! { from OTHER_END; pub A: 1, ... }`.
#[macro_export]
macro_rules! vr_layout {
    (@next $prev:ident + $pw:expr ;) => {};
    (@next $prev:ident + $pw:expr ; $(#[$m:meta])* $vis:vis $name:ident : $w:expr $(, $($rest:tt)*)?) => {
        $(#[$m])* $vis const $name: $crate::fmi::table::Vr = $prev + $pw;
        $crate::vr_layout!(@next $name + $w ; $($($rest)*)?);
    };
    (from $start:expr ; $(#[$m:meta])* $vis:vis $name:ident : $w:expr $(, $($rest:tt)*)?) => {
        $(#[$m])* $vis const $name: $crate::fmi::table::Vr = $start;
        $crate::vr_layout!(@next $name + $w ; $($($rest)*)?);
    };
    ($(#[$m:meta])* $vis:vis $name:ident : $w:expr $(, $($rest:tt)*)?) => {
        $crate::vr_layout!(from $crate::fmi::table::FIRST_VR ; $(#[$m])* $vis $name : $w $(, $($rest)*)?);
    };
}

/// The SI units the project's tables use, by name, in base units (kg, m, s, rad).
pub fn unit(name: &'static str) -> Unit {
    let (kg, m, s, rad) = match name {
        "1" => (0, 0, 0, 0),
        "rad" => (0, 0, 0, 1),
        "rad/s" => (0, 0, -1, 1),
        "N" => (1, 1, -2, 0),
        "N/s" => (1, 1, -3, 0),
        "N.m" => (1, 2, -2, 0),
        "m" => (0, 1, 0, 0),
        "kg" => (1, 0, 0, 0),
        "kg.m2" => (1, 2, 0, 0),
        "m/s2" => (0, 1, -2, 0),
        "N.m/rad" => (1, 2, -2, -1),
        "N.s/m" => (1, 0, -1, 0),
        "N/m" => (1, 0, -2, 0),
        "1/s" => (0, 0, -1, 0),
        "N.m.s/rad" => (1, 2, -1, -1),
        "s" => (0, 0, 1, 0),
        "Hz" => (0, 0, -1, 0),
        other => panic!("unit `{other}` is not in fmi::table::unit; add it there"),
    };
    Unit::si(name, kg, m, s, rad)
}

/// The units of a table, in the order given (the order of `UnitDefinitions`).
pub fn units(names: &[&'static str]) -> Vec<Unit> {
    names.iter().map(|&n| unit(n)).collect()
}

/// Helps a model write its table in order, assigning dense value references.
#[derive(Debug, Default)]
pub struct TableBuilder {
    vars: Vec<Variable>,
}

impl TableBuilder {
    pub fn new() -> Self {
        Self::default()
    }

    /// Value reference that the next variable gets.
    pub fn next_vr(&self) -> Vr {
        FIRST_VR + self.vars.len() as Vr
    }

    fn push(
        &mut self,
        name: &str,
        description: &str,
        causality: Causality,
        variability: Variability,
        start: Value,
        unit: Option<&'static str>,
    ) -> Vr {
        let vr = self.next_vr();
        self.vars.push(Variable {
            vr,
            name: name.to_owned(),
            description: description.to_owned(),
            causality,
            variability,
            initial: None,
            start,
            unit,
            min: None,
            max: None,
            depends_on: None,
        });
        vr
    }

    /// A continuous Real input with its start value.
    pub fn real_input(&mut self, name: &str, unit: &'static str, start: f64, desc: &str) -> Vr {
        self.push(
            name,
            desc,
            Causality::Input,
            Variability::Continuous,
            Value::Real(start),
            Some(unit),
        )
    }

    /// A Real parameter, fixed or tunable.
    pub fn real_parameter(
        &mut self,
        name: &str,
        unit: &'static str,
        start: f64,
        variability: Variability,
        desc: &str,
    ) -> Vr {
        self.parameter(name, variability, Value::Real(start), Some(unit), desc)
    }

    /// A continuous Real output computed by the model; `depends_on` as in [`Variable`].
    pub fn real_output(
        &mut self,
        name: &str,
        unit: Option<&'static str>,
        depends_on: Option<Vec<Vr>>,
        desc: &str,
    ) -> Vr {
        self.output(name, Value::Real(0.0), unit, depends_on, desc)
    }

    /// A discrete Boolean output.
    pub fn boolean_output(&mut self, name: &str, depends_on: Option<Vec<Vr>>, desc: &str) -> Vr {
        self.output(name, Value::Boolean(false), None, depends_on, desc)
    }

    /// A discrete Integer output (a counter), starting at 0.
    pub fn integer_output(&mut self, name: &str, depends_on: Option<Vec<Vr>>, desc: &str) -> Vr {
        self.output(name, Value::Integer(0), None, depends_on, desc)
    }

    /// An output of the type of `start`: continuous if a Real, discrete otherwise (only Reals
    /// may be continuous).
    fn output(
        &mut self,
        name: &str,
        start: Value,
        unit: Option<&'static str>,
        depends_on: Option<Vec<Vr>>,
        desc: &str,
    ) -> Vr {
        let variability = match start {
            Value::Real(_) => Variability::Continuous,
            _ => Variability::Discrete,
        };
        let vr = self.push(name, desc, Causality::Output, variability, start, unit);
        self.vars.last_mut().expect("just pushed").depends_on = depends_on;
        vr
    }

    /// A fixed parameter of any type (Integer, Boolean and String ones have no unit).
    pub fn fixed_parameter(
        &mut self,
        name: &str,
        start: Value,
        unit: Option<&'static str>,
        desc: &str,
    ) -> Vr {
        self.parameter(name, Variability::Fixed, start, unit, desc)
    }

    fn parameter(
        &mut self,
        name: &str,
        variability: Variability,
        start: Value,
        unit: Option<&'static str>,
        desc: &str,
    ) -> Vr {
        self.push(name, desc, Causality::Parameter, variability, start, unit)
    }

    /// Any variable, for the cases the helpers do not cover (an explicit `initial`). Its `vr` is
    /// overwritten with the next one.
    pub fn variable(&mut self, mut v: Variable) -> Vr {
        v.vr = self.next_vr();
        self.vars.push(v);
        self.vars.last().expect("just pushed").vr
    }

    /// Sets min/max of the last variable.
    pub fn bounds(&mut self, min: Option<f64>, max: Option<f64>) -> &mut Self {
        if let Some(v) = self.vars.last_mut() {
            v.min = min;
            v.max = max;
        }
        self
    }

    pub fn into_variables(self) -> Vec<Variable> {
        self.vars
    }
}

/// Checks, while a table is built, that a variable got the value reference its model's constant
/// says (the constants are what the model's code reads and writes).
pub fn expect(vr: Vr, want: Vr, name: &str) {
    assert_eq!(
        vr, want,
        "`{name}` got value reference {vr}, its constant says {want}"
    );
}

/// The two variables `name[1]`, `name[2]` made by `make`, at value references `want`, `want + 1`.
pub fn pair(
    b: &mut TableBuilder,
    want: Vr,
    name: &str,
    mut make: impl FnMut(&mut TableBuilder, &str, usize) -> Vr,
) {
    for i in 0..2 {
        let n = format!("{name}[{}]", i + 1);
        let vr = make(b, &n, i);
        expect(vr, want + i as Vr, &n);
    }
}

/// A Real parameter `name` at value reference `vr`: the one-variable counterpart of
/// [`parameter_pair`].
pub fn parameter(
    b: &mut TableBuilder,
    vr: Vr,
    name: &str,
    unit: &'static str,
    start: f64,
    variability: Variability,
    desc: &str,
) {
    expect(
        b.real_parameter(name, unit, start, variability, desc),
        vr,
        name,
    );
}

/// The Real parameters `name[1]`, `name[2]` at value references `vr`, `vr + 1`, starting at
/// `start`; `describe(i)` is the description of element `i`.
pub fn parameter_pair(
    b: &mut TableBuilder,
    vr: Vr,
    name: &str,
    unit: &'static str,
    start: [f64; 2],
    variability: Variability,
    describe: impl Fn(usize) -> String,
) {
    pair(b, vr, name, |b, n, i| {
        b.real_parameter(n, unit, start[i], variability, &describe(i))
    });
}

/// A fixed parameter `name` of the type of `start` at value reference `vr`; returns the builder,
/// for the parameter's bounds.
pub fn fixed_parameter<'b>(
    b: &'b mut TableBuilder,
    vr: Vr,
    name: &str,
    start: Value,
    unit: Option<&'static str>,
    desc: &str,
) -> &'b mut TableBuilder {
    expect(b.fixed_parameter(name, start, unit, desc), vr, name);
    b
}
