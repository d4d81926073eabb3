//! The SSP file (System Structure and Parameterization 1.0, the FMI companion standard) that
//! wires the controller FMU to the plant FMU with their shipped parameters, so that a user opens
//! the whole closed loop in their own tool (fmpy, libcosim, OMSimulator, …). The shipped gains
//! are the paper's with K_theta[2] = 2, which is stable at 1 ms whichever way a master orders
//! the two FMUs; the paper's exact gains are the `paper` scenario's.

use super::cosim::{
    controller_parameters, plant_parameters, Value, CONTROLLER_IN, PLANT_OUT_TO_CONTROLLER,
};
use crate::control::ControllerParams;
use crate::plant::PlantParams;
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};

/// The file name the `fmu` command writes next to the FMUs.
pub const FILE_NAME: &str = "FlexibleJointImpedance.ssp";

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn parameter_binding(out: &mut String, set_name: &str, params: &[(String, Value)]) {
    out.push_str("        <ssd:ParameterBindings>\n          <ssd:ParameterBinding>\n");
    out.push_str("            <ssd:ParameterValues>\n");
    let _ = writeln!(
        out,
        "              <ssv:ParameterSet version=\"1.0\" name=\"{}\">\n                <ssv:Parameters>",
        escape(set_name)
    );
    for (name, value) in params {
        let v = match value {
            Value::Real(x) => format!("<ssv:Real value=\"{x:?}\"/>"),
            Value::Integer(x) => format!("<ssv:Integer value=\"{x}\"/>"),
            Value::Boolean(x) => format!("<ssv:Boolean value=\"{x}\"/>"),
        };
        let _ = writeln!(
            out,
            "                  <ssv:Parameter name=\"{}\">{v}</ssv:Parameter>",
            escape(name)
        );
    }
    out.push_str("                </ssv:Parameters>\n              </ssv:ParameterSet>\n");
    out.push_str("            </ssd:ParameterValues>\n          </ssd:ParameterBinding>\n");
    out.push_str("        </ssd:ParameterBindings>\n");
}

fn connectors(out: &mut String, list: &[(&str, &str)]) {
    out.push_str("        <ssd:Connectors>\n");
    for (name, kind) in list {
        let _ = writeln!(
            out,
            "          <ssd:Connector name=\"{}\" kind=\"{kind}\"><ssc:Real/></ssd:Connector>",
            escape(name)
        );
    }
    out.push_str("        </ssd:Connectors>\n");
}

/// One FMU of the system, from `resources/<fmu>`, with its connectors and shipped parameters.
fn component(
    out: &mut String,
    name: &str,
    fmu: &str,
    ports: &[(&str, &str)],
    params: &[(String, Value)],
) {
    let _ = writeln!(
        out,
        "      <ssd:Component name=\"{name}\" type=\"application/x-fmu-sharedlibrary\" \
         source=\"resources/{fmu}\">"
    );
    connectors(out, ports);
    parameter_binding(out, "shipped", params);
    out.push_str("      </ssd:Component>\n");
}

/// `SystemStructure.ssd`: the two components, their connections, the parameters as inline
/// parameter bindings, and the default experiment (0 to 5 s).
pub fn system_structure(controller: &ControllerParams, plant: &PlantParams) -> String {
    let mut s = String::new();
    s.push_str("<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n");
    s.push_str(
        "<ssd:SystemStructureDescription version=\"1.0\" name=\"FlexibleJointImpedance\"\n    \
         xmlns:ssc=\"http://ssp-standard.org/SSP1/SystemStructureCommon\"\n    \
         xmlns:ssd=\"http://ssp-standard.org/SSP1/SystemStructureDescription\"\n    \
         xmlns:ssv=\"http://ssp-standard.org/SSP1/SystemStructureParameterValues\"\n    \
         xmlns:oms=\"https://raw.githubusercontent.com/OpenModelica/OMSimulator/master/schema/oms.xsd\"\n    \
         generationTool=\"flexjoint\">\n",
    );
    s.push_str(
        "  <ssd:System name=\"ClosedLoop\" description=\"The backstepping impedance controller \
         (Jiang and Irie 2020, corrected) on the flexible-joint arm, with the paper's \
         parameters but K_theta[2] = 2: the controller has direct feedthrough, so a master that \
         honours it (Gauss-Seidel, plant first) gives the sampled loop of the paper, and a \
         Jacobi master adds a one-step delay, which these gains also hold (K_theta[2] below \
         I_M[2]/h = 3.0; the paper's 4.5 needs direct feedthrough)\">\n    <ssd:Elements>\n",
    );
    let mut ctl_conn: Vec<(&str, &str)> = CONTROLLER_IN.iter().map(|n| (*n, "input")).collect();
    ctl_conn
        .extend(["u[1]", "u[2]", "p[1]", "p[2]", "p_d[1]", "p_d[2]", "V"].map(|n| (n, "output")));
    component(
        &mut s,
        "controller",
        "ImpedanceController.fmu",
        &ctl_conn,
        &controller_parameters(controller),
    );

    let mut plant_conn: Vec<(&str, &str)> = vec![("u[1]", "input"), ("u[2]", "input")];
    plant_conn.extend(PLANT_OUT_TO_CONTROLLER.iter().map(|n| (*n, "output")));
    component(
        &mut s,
        "plant",
        "FlexibleJointArm.fmu",
        &plant_conn,
        &plant_parameters(plant),
    );
    s.push_str("    </ssd:Elements>\n    <ssd:Connections>\n");
    for (from, to) in PLANT_OUT_TO_CONTROLLER.iter().zip(CONTROLLER_IN) {
        let _ = writeln!(
            s,
            "      <ssd:Connection startElement=\"plant\" startConnector=\"{from}\" \
             endElement=\"controller\" endConnector=\"{to}\"/>"
        );
    }
    for u in ["u[1]", "u[2]"] {
        let _ = writeln!(
            s,
            "      <ssd:Connection startElement=\"controller\" startConnector=\"{u}\" \
             endElement=\"plant\" endConnector=\"{u}\"/>"
        );
    }
    s.push_str("    </ssd:Connections>\n");
    // OMSimulator reads the system's type and master from its vendor annotation (SSP allows
    // any); without one its command line refuses the file. Other tools ignore it.
    s.push_str(
        "    <ssd:Annotations>\n      <ssc:Annotation type=\"org.openmodelica\">\n        \
         <oms:Annotations>\n          <oms:SimulationInformation>\n            \
         <oms:FixedStepMaster description=\"oms-ma\" stepSize=\"0.001\" \
         absoluteTolerance=\"0.0001\" relativeTolerance=\"0.0001\"/>\n          \
         </oms:SimulationInformation>\n        </oms:Annotations>\n      </ssc:Annotation>\n    \
         </ssd:Annotations>\n",
    );
    s.push_str("  </ssd:System>\n");
    // OMSimulator warns that content is "wrong/deprecated" when the default experiment carries
    // no annotation of its own; SSP allows one there too.
    s.push_str(
        "  <ssd:DefaultExperiment startTime=\"0.0\" stopTime=\"5.0\">\n    <ssd:Annotations>\n      \
         <ssc:Annotation type=\"org.openmodelica\">\n        <oms:Annotations>\n          \
         <oms:SimulationInformation resultFile=\"\" loggingInterval=\"0\" bufferSize=\"1\"/>\n        \
         </oms:Annotations>\n      </ssc:Annotation>\n    </ssd:Annotations>\n  \
         </ssd:DefaultExperiment>\n",
    );
    s.push_str("</ssd:SystemStructureDescription>\n");
    s
}

/// Writes `<fmu_dir>/FlexibleJointImpedance.ssp` from the FMUs already in `fmu_dir`.
pub fn write(fmu_dir: &Path) -> Result<PathBuf, Box<dyn std::error::Error>> {
    let path = fmu_dir.join(FILE_NAME);
    let file = std::fs::File::create(&path)
        .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    let mut zip = zip::ZipWriter::new(file);
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated)
        .last_modified_time(zip::DateTime::default());
    zip.start_file("SystemStructure.ssd", opts)?;
    zip.write_all(
        system_structure(
            &crate::fmus::controller::default_params(),
            &PlantParams::default(),
        )
        .as_bytes(),
    )?;
    for fmu in ["ImpedanceController.fmu", "FlexibleJointArm.fmu"] {
        let src = fmu_dir.join(fmu);
        let data = std::fs::read(&src).map_err(|e| {
            format!(
                "{}: {e} (package the FMUs first: cargo run --release -- fmu)",
                src.display()
            )
        })?;
        // FMUs are archives already: store them as they are.
        let stored = opts.compression_method(zip::CompressionMethod::Stored);
        zip.start_file(format!("resources/{fmu}"), stored)?;
        zip.write_all(&data)?;
    }
    zip.finish()?;
    Ok(path)
}
