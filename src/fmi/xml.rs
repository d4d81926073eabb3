//! `modelDescription.xml` for FMI 2.0 and FMI 3.0 Co-Simulation, written from the same variable
//! table: the same scalar variables, names, value references, units, start values, causalities
//! and dependencies (FMI 3.0 adds the independent variable `time` at value reference 0, and its
//! `ModelStructure` names variables by value reference where FMI 2.0 uses indices).
//!
//! Deterministic (no generation date): the checked-in copy at the repository root is compared
//! byte for byte with this output by the tests.

use super::table::{
    Capabilities, Causality, Initial, ModelDescription, Type, Value, Variability, Variable,
};
use std::fmt::Write as _;

/// Escapes text for an XML attribute value.
pub fn escape(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for ch in s.chars() {
        match ch {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&apos;"),
            '\n' => out.push_str("&#10;"),
            c => out.push(c),
        }
    }
    out
}

/// A Real as XML Schema `double`: Rust's shortest round-trip form, which reads back exactly.
pub fn real(x: f64) -> String {
    format!("{x:?}")
}

pub fn causality_name(c: Causality) -> &'static str {
    match c {
        Causality::Parameter => "parameter",
        Causality::CalculatedParameter => "calculatedParameter",
        Causality::Input => "input",
        Causality::Output => "output",
        Causality::Local => "local",
    }
}

pub fn variability_name(v: Variability) -> &'static str {
    match v {
        Variability::Constant => "constant",
        Variability::Fixed => "fixed",
        Variability::Tunable => "tunable",
        Variability::Discrete => "discrete",
        Variability::Continuous => "continuous",
    }
}

pub fn initial_name(i: Initial) -> &'static str {
    match i {
        Initial::Exact => "exact",
        Initial::Approx => "approx",
        Initial::Calculated => "calculated",
    }
}

/// The start value as the XML attribute text.
pub fn start_text(v: &Variable) -> String {
    match &v.start {
        Value::Real(x) => real(*x),
        Value::Integer(x) => x.to_string(),
        Value::Boolean(x) => x.to_string(),
        Value::String(s) => escape(s),
    }
}

fn index_of(desc: &ModelDescription, vr: u32) -> usize {
    desc.variables
        .iter()
        .position(|v| v.vr == vr)
        .expect("dependencies were checked by ModelDescription::finish")
        + 1
}

fn flag(s: &mut String, name: &str, on: bool) {
    if on {
        let _ = write!(s, "\n    {name}=\"true\"");
    }
}

/// The initial unknowns (outputs with initial approx or calculated, and calculated parameters)
/// with what they depend on during initialization: the inputs they depend on at a communication
/// point, and the parameters (every one set exactly, a superset where an output uses only some).
/// Left out (None: all knowns) only where the output's input dependencies are not declared.
/// Without the list a master must assume that every initial unknown depends on every input, and
/// builds algebraic loops at initialization that do not exist.
fn initial_unknowns(desc: &ModelDescription) -> Vec<(&Variable, Option<Vec<u32>>)> {
    let parameters: Vec<u32> = desc
        .variables
        .iter()
        .filter(|v| {
            v.causality == Causality::Parameter && v.effective_initial() == Some(Initial::Exact)
        })
        .map(|v| v.vr)
        .collect();
    desc.variables
        .iter()
        .filter(|v| {
            (v.causality == Causality::Output && v.effective_initial() != Some(Initial::Exact))
                || v.causality == Causality::CalculatedParameter
        })
        .map(|v| {
            let deps = v.depends_on.as_ref().map(|inputs| {
                let mut all: Vec<u32> = inputs.iter().chain(&parameters).copied().collect();
                all.sort_unstable();
                all.dedup();
                all
            });
            (v, deps)
        })
        .collect()
}

/// The root element's opening tag and the start of `<CoSimulation`, alike in both versions but
/// for the version, the attribute of the token, what follows `variableNamingConvention` (`tail`)
/// and how a description's text is written (`text`).
fn open_description(
    s: &mut String,
    desc: &ModelDescription,
    fmi_version: &str,
    token: &str,
    tail: &str,
    text: fn(&str) -> String,
) {
    let _ = write!(
        s,
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n\
         <fmiModelDescription\n  fmiVersion=\"{fmi_version}\"\n  modelName=\"{}\"\n  \
         {token}=\"{}\"\n  description=\"{}\"\n  version=\"{}\"\n  \
         generationTool=\"flexjoint {}\"\n  license=\"{}\"\n  \
         variableNamingConvention=\"structured\"{tail}>\n",
        escape(desc.model_name),
        desc.guid,
        escape(&text(desc.description)),
        env!("CARGO_PKG_VERSION"),
        env!("CARGO_PKG_VERSION"),
        env!("CARGO_PKG_LICENSE"),
    );
    let _ = write!(
        s,
        "  <CoSimulation\n    modelIdentifier=\"{}\"",
        escape(desc.model_identifier)
    );
}

/// The capability flags both versions declare in this order; `fmu_state` is how the version
/// spells "FMU state" (`FMUstate`, `FMUState`).
fn state_and_derivative_flags(s: &mut String, c: &Capabilities, fmu_state: &str) {
    flag(
        s,
        "canBeInstantiatedOnlyOncePerProcess",
        c.can_be_instantiated_only_once_per_process,
    );
    flag(
        s,
        &format!("canGetAndSet{fmu_state}"),
        c.can_get_and_set_fmu_state,
    );
    flag(
        s,
        &format!("canSerialize{fmu_state}"),
        c.can_serialize_fmu_state,
    );
    flag(
        s,
        "providesDirectionalDerivative",
        c.provides_directional_derivative,
    );
}

fn max_output_derivative_order(s: &mut String, c: &Capabilities) {
    if c.max_output_derivative_order > 0 {
        let _ = write!(
            s,
            "\n    maxOutputDerivativeOrder=\"{}\"",
            c.max_output_derivative_order
        );
    }
}

/// The log categories' names and descriptions, escaped, the descriptions written by `text`.
fn escaped_categories(
    desc: &ModelDescription,
    text: fn(&str) -> String,
) -> impl Iterator<Item = (String, String)> + '_ {
    desc.log_categories
        .iter()
        .map(move |c| (escape(c.name), escape(&text(c.description))))
}

/// `UnitDefinitions`, `LogCategories` and `DefaultExperiment`, the same in both versions but for
/// how a description's text is written (`text`).
fn units_categories_experiment(s: &mut String, desc: &ModelDescription, text: fn(&str) -> String) {
    s.push_str("  <UnitDefinitions>\n");
    for u in &desc.units {
        let mut base = String::new();
        for (name, e) in [("kg", u.kg), ("m", u.m), ("s", u.s), ("rad", u.rad)] {
            if e != 0 {
                let _ = write!(base, " {name}=\"{e}\"");
            }
        }
        if u.factor != 1.0 {
            let _ = write!(base, " factor=\"{}\"", real(u.factor));
        }
        let _ = writeln!(
            s,
            "    <Unit name=\"{}\"><BaseUnit{base}/></Unit>",
            escape(u.name)
        );
    }
    s.push_str("  </UnitDefinitions>\n");
    s.push_str("  <LogCategories>\n");
    for (name, description) in escaped_categories(desc, text) {
        let _ = writeln!(
            s,
            "    <Category name=\"{name}\" description=\"{description}\"/>"
        );
    }
    s.push_str("  </LogCategories>\n");
    let e = &desc.default_experiment;
    let _ = writeln!(
        s,
        "  <DefaultExperiment startTime=\"{}\" stopTime=\"{}\" stepSize=\"{}\"/>",
        real(e.start_time),
        real(e.stop_time),
        real(e.step_size)
    );
}

/// A variable's attributes from `name` to `initial`, the same in both versions but for how its
/// description is written (`text`).
fn variable_attributes(s: &mut String, v: &Variable, text: fn(&str) -> String) {
    let _ = write!(
        s,
        " name=\"{}\" valueReference=\"{}\" description=\"{}\" causality=\"{}\" \
         variability=\"{}\"",
        escape(&v.name),
        v.vr,
        escape(&text(&v.description)),
        causality_name(v.causality),
        variability_name(v.variability)
    );
    if let Some(init) = v.initial {
        let _ = write!(s, " initial=\"{}\"", initial_name(init));
    }
}

/// The unit and bounds of a variable's type element, the same in both versions.
fn unit_and_bounds(s: &mut String, v: &Variable) {
    if let Some(u) = v.unit {
        let _ = write!(s, " unit=\"{}\"", escape(u));
    }
    // Integer bounds are integers in the schema (`min="1"`, not `1.0`).
    if let Some(m) = v.min {
        let _ = write!(s, " min=\"{}\"", bound_text(v.ty(), m));
    }
    if let Some(m) = v.max {
        let _ = write!(s, " max=\"{}\"", bound_text(v.ty(), m));
    }
}

/// One entry of `ModelStructure`: `open` (the element and the variable it names), then the
/// variables it depends on, each named by `id`.
fn structure_entry(s: &mut String, open: &str, deps: Option<&[u32]>, id: impl Fn(u32) -> String) {
    s.push_str(open);
    if let Some(deps) = deps {
        let list: Vec<String> = deps.iter().map(|&d| id(d)).collect();
        let _ = write!(s, " dependencies=\"{}\"", list.join(" "));
    }
    s.push_str("/>\n");
}

/// The FMI 2.0 model description.
pub fn fmi2_model_description(desc: &ModelDescription) -> String {
    let mut s = String::new();
    // The table's texts are in FMI 2.0's words already.
    let as_written = str::to_owned;
    let events = "\n  numberOfEventIndicators=\"0\"";
    open_description(&mut s, desc, "2.0", "guid", events, as_written);
    let c = &desc.capabilities;
    flag(
        &mut s,
        "canHandleVariableCommunicationStepSize",
        c.can_handle_variable_communication_step_size,
    );
    flag(&mut s, "canInterpolateInputs", c.can_interpolate_inputs);
    max_output_derivative_order(&mut s, c);
    state_and_derivative_flags(&mut s, c, "FMUstate");
    s.push_str("/>\n");

    units_categories_experiment(&mut s, desc, as_written);

    s.push_str("  <ModelVariables>\n");
    for (i, v) in desc.variables.iter().enumerate() {
        let _ = write!(s, "    <!-- {} -->\n    <ScalarVariable", i + 1);
        variable_attributes(&mut s, v, as_written);
        let _ = write!(s, ">\n      <{}", v.ty().fmi2_name());
        unit_and_bounds(&mut s, v);
        if v.declares_start() {
            let _ = write!(s, " start=\"{}\"", start_text(v));
        }
        s.push_str("/>\n    </ScalarVariable>\n");
    }
    s.push_str("  </ModelVariables>\n");

    s.push_str("  <ModelStructure>\n");
    let index = |vr| index_of(desc, vr).to_string();
    let unknown = |vr| format!("      <Unknown index=\"{}\"", index(vr));
    let outputs: Vec<&Variable> = desc.outputs().collect();
    if !outputs.is_empty() {
        s.push_str("    <Outputs>\n");
        for v in &outputs {
            structure_entry(&mut s, &unknown(v.vr), v.depends_on.as_deref(), index);
        }
        s.push_str("    </Outputs>\n");
    }
    let initial = initial_unknowns(desc);
    if !initial.is_empty() {
        s.push_str("    <InitialUnknowns>\n");
        for (v, deps) in initial {
            structure_entry(&mut s, &unknown(v.vr), deps.as_deref(), index);
        }
        s.push_str("    </InitialUnknowns>\n");
    }
    s.push_str("  </ModelStructure>\n</fmiModelDescription>\n");
    s
}

/// The FMI 3.0 element name of a table type.
/// A bound as the attribute text of its type (Integer/Int32 bounds are integers in both schemas).
fn bound_text(ty: Type, x: f64) -> String {
    match ty {
        Type::Integer => format!("{}", x as i64),
        _ => real(x),
    }
}

/// A table text (description) in FMI 3.0's words: the function and status names of FMI 2.0
/// become their FMI 3.0 counterparts, and a parenthetical about `fmi2SetRealInputDerivatives`,
/// which FMI 3.0 has no counterpart of (an input derivative is an ordinary input there), is left
/// out. The table stays the one source; only its FMI 2.0 vocabulary is translated.
pub fn fmi3_text(s: &str) -> String {
    let mut out = s.to_owned();
    while let Some(i) = out.find("SetRealInputDerivatives") {
        let (Some(open), Some(close)) = (out[..i].rfind('('), out[i..].find(')')) else {
            break;
        };
        let start = if out[..open].ends_with(' ') {
            open - 1
        } else {
            open
        };
        out.replace_range(start..i + close + 1, "");
    }
    out.replace("fmi2", "fmi3")
}

/// The FMI 3.0 Co-Simulation model description: the variables of the FMI 2.0 one, as scalars
/// with the same names and value references (module docs of `fmi::fmi3`: why not arrays).
pub fn fmi3_model_description(desc: &ModelDescription) -> String {
    let mut s = String::new();
    open_description(&mut s, desc, "3.0", "instantiationToken", "", fmi3_text);
    let c = &desc.capabilities;
    // canInterpolateInputs has no FMI 3.0 counterpart: a model that takes input derivatives
    // declares them as ordinary inputs too, which FMI 3.0 masters set directly.
    state_and_derivative_flags(&mut s, c, "FMUState");
    flag(
        &mut s,
        "canHandleVariableCommunicationStepSize",
        c.can_handle_variable_communication_step_size,
    );
    max_output_derivative_order(&mut s, c);
    s.push_str("/>\n");

    units_categories_experiment(&mut s, desc, fmi3_text);

    s.push_str("  <ModelVariables>\n");
    // The unit only where the table declares seconds (UnitDefinitions must hold every unit used).
    let time_unit = if desc.units.iter().any(|u| u.name == "s") {
        " unit=\"s\""
    } else {
        ""
    };
    let _ = writeln!(
        s,
        "    <Float64 name=\"time\" valueReference=\"{}\" description=\"Simulation time\" \
         causality=\"independent\" variability=\"continuous\"{time_unit}/>",
        super::fmi3::VR_TIME
    );
    for v in &desc.variables {
        let ty = v.ty().fmi3_name();
        let _ = write!(s, "    <{ty}");
        variable_attributes(&mut s, v, fmi3_text);
        unit_and_bounds(&mut s, v);
        match (&v.start, v.declares_start()) {
            // FMI 3.0 gives a String its start as a child element (strings may hold anything).
            (Value::String(x), true) => {
                let _ = write!(
                    s,
                    ">\n      <Start value=\"{}\"/>\n    </{ty}>\n",
                    escape(x)
                );
            }
            (_, true) => {
                let _ = writeln!(s, " start=\"{}\"/>", start_text(v));
            }
            (_, false) => s.push_str("/>\n"),
        }
    }
    s.push_str("  </ModelVariables>\n");

    s.push_str("  <ModelStructure>\n");
    let by_vr = |vr: u32| vr.to_string();
    for v in desc.outputs() {
        let open = format!("    <Output valueReference=\"{}\"", v.vr);
        structure_entry(&mut s, &open, v.depends_on.as_deref(), by_vr);
    }
    for (v, deps) in initial_unknowns(desc) {
        let open = format!("    <InitialUnknown valueReference=\"{}\"", v.vr);
        structure_entry(&mut s, &open, deps.as_deref(), by_vr);
    }
    s.push_str("  </ModelStructure>\n</fmiModelDescription>\n");
    s
}

/// `documentation/index.html`: what the model is, its variables and its equations.
pub fn documentation_html(desc: &ModelDescription) -> String {
    documentation(desc, "FMI 2.0", Type::fmi2_name, str::to_owned)
}

/// `documentation/index.html` of the FMI 3.0 FMU: the same page, with FMI 3.0's type names.
pub fn fmi3_documentation_html(desc: &ModelDescription) -> String {
    documentation(desc, "FMI 3.0", Type::fmi3_name, fmi3_text)
}

fn documentation(
    desc: &ModelDescription,
    version: &str,
    type_name: fn(Type) -> &'static str,
    text: fn(&str) -> String,
) -> String {
    let mut s = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n\
         <title>{0}</title>\n<style>body{{font-family:sans-serif;max-width:60em;margin:auto}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #ccc;padding:2px 6px;\
         text-align:left}}pre{{background:#f4f4f4;padding:1em;overflow-x:auto}}</style>\n\
         </head>\n<body>\n<h1>{0}</h1>\n<p>{1}</p>\n\
         <p>{7} Co-Simulation, generated by flexjoint {2}. {8} <code>{3}</code>. Default \
         experiment: {4} s to {5} s, step {6} s.</p>\n",
        escape(desc.model_name),
        escape(&text(desc.description)),
        env!("CARGO_PKG_VERSION"),
        desc.guid,
        real(desc.default_experiment.start_time),
        real(desc.default_experiment.stop_time),
        real(desc.default_experiment.step_size),
        version,
        if version == "FMI 2.0" {
            "GUID"
        } else {
            "Instantiation token"
        },
    );
    s.push_str(&text(desc.equations_html));
    s.push_str(
        "<h2>Variables</h2>\n<table>\n<tr><th>name</th><th>causality</th><th>variability</th>\
         <th>type</th><th>unit</th><th>start</th><th>description</th></tr>\n",
    );
    for v in &desc.variables {
        let start = if v.declares_start() {
            start_text(v)
        } else {
            String::new()
        };
        let _ = writeln!(
            s,
            "<tr><td><code>{}</code></td><td>{}</td><td>{}</td><td>{}</td><td>{}</td>\
             <td>{}</td><td>{}</td></tr>",
            escape(&v.name),
            causality_name(v.causality),
            variability_name(v.variability),
            type_name(v.ty()),
            v.unit.map(escape).unwrap_or_default(),
            start,
            escape(&text(&v.description))
        );
    }
    s.push_str("</table>\n<h2>Log categories</h2>\n<ul>\n");
    for (name, description) in escaped_categories(desc, text) {
        let _ = writeln!(s, "<li><code>{name}</code>: {description}</li>");
    }
    s.push_str("</ul>\n</body>\n</html>\n");
    s
}

/// Escapes text for a Markdown table cell.
fn md_cell(s: &str) -> String {
    s.replace('|', "\\|").replace('\n', " ")
}

/// The variable table of one model as a Markdown section for `docs/interface.md`: every variable
/// with its value reference, causality, variability, type (FMI 2.0 / FMI 3.0), unit, start, bounds,
/// the inputs an output depends on, and its description.
pub fn interface_markdown(desc: &ModelDescription) -> String {
    let mut s = format!(
        "### {}\n\n{}\n\nGUID / instantiation token `{}`; default experiment {} s to {} s, step {} s.\n\n\
         | vr | name | causality | variability | type | unit | start | range | depends on | description |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
        desc.model_name,
        md_cell(desc.description),
        desc.guid,
        real(desc.default_experiment.start_time),
        real(desc.default_experiment.stop_time),
        real(desc.default_experiment.step_size),
    );
    let name_of = |vr: u32| {
        desc.variable(vr)
            .map_or_else(|| format!("vr {vr}"), |v| format!("`{}`", v.name))
    };
    for v in &desc.variables {
        let start = if v.declares_start() {
            start_text(v)
        } else {
            String::new()
        };
        let range = match (v.min, v.max) {
            (None, None) => String::new(),
            (min, max) => format!(
                "{} … {}",
                min.map_or("−∞".to_owned(), real),
                max.map_or("∞".to_owned(), real)
            ),
        };
        let deps = match (&v.causality, &v.depends_on) {
            (Causality::Output, None) => "all inputs".to_owned(),
            (Causality::Output, Some(d)) if d.is_empty() => "none".to_owned(),
            (Causality::Output, Some(d)) => d
                .iter()
                .map(|&vr| name_of(vr))
                .collect::<Vec<_>>()
                .join(", "),
            _ => String::new(),
        };
        let _ = writeln!(
            s,
            "| {} | `{}` | {} | {} | {} / {} | {} | {} | {} | {} | {} |",
            v.vr,
            md_cell(&v.name),
            causality_name(v.causality),
            variability_name(v.variability),
            v.ty().fmi2_name(),
            v.ty().fmi3_name(),
            v.unit.unwrap_or(""),
            md_cell(&start),
            range,
            deps,
            md_cell(&v.description)
        );
    }
    s.push_str("\nLog categories: ");
    let cats: Vec<String> = desc
        .log_categories
        .iter()
        .map(|c| format!("`{}` ({})", c.name, md_cell(c.description)))
        .collect();
    s.push_str(&cats.join("; "));
    s.push_str(".\n");
    s
}
