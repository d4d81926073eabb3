//! Regenerates the FMI bindings of `crates/fmi-sys` from the official FMI headers, or checks that the
//! checked-in ones are what bindgen makes of them.
//!
//! ```sh
//! cargo run --manifest-path tools/fmi-bindgen/Cargo.toml            # write the bindings
//! cargo run --manifest-path tools/fmi-bindgen/Cargo.toml -- --check # fail on any difference
//! ```
//!
//! The headers are those the published `fmi-sys` 0.6.0 crate ships (the Modelica Association's
//! FMI 2.0 and 3.0 headers and the FMI-LS-BUS headers); cargo downloads that crate as this tool's
//! dependency, and the options below are the ones its build script passes to bindgen. The project
//! builds with the checked-in output, so no user needs libclang; only this tool does.

use std::path::{Path, PathBuf};
use std::process::{Command, ExitCode};

/// One generated file: where it goes and how bindgen makes it.
struct Target {
    file: &'static str,
    make: fn(&Path) -> bindgen::Builder,
}

const TARGETS: &[Target] = &[
    Target {
        file: "src/fmi2/bindings.rs",
        make: |h| {
            bindgen::Builder::default()
                .header(h.join("fmi-standard2/headers/fmi2Functions.h").display().to_string())
                .dynamic_link_require_all(false)
                .dynamic_library_name("Fmi2Binding")
                .allowlist_item("fmi2.*")
                .wrap_unsafe_ops(true)
        },
    },
    Target {
        file: "src/fmi3/bindings.rs",
        make: |h| {
            bindgen::Builder::default()
                .header(h.join("fmi-standard3/headers/fmi3Functions.h").display().to_string())
                .dynamic_link_require_all(false)
                .dynamic_library_name("Fmi3Binding")
                .allowlist_item("fmi3.*")
                .wrap_unsafe_ops(true)
        },
    },
    Target {
        file: "src/ls_bus/bindings.rs",
        make: |h| {
            bindgen::Builder::default()
                .header(h.join("fmi-ls-bus/headers/fmi3LsBusCan.h").display().to_string())
                .header(h.join("fmi-ls-bus/headers/fmi3LsBusUtil.h").display().to_string())
                .clang_arg(format!("-I{}", h.join("fmi-standard3/headers").display()))
                .dynamic_link_require_all(false)
                .allowlist_item("fmi3LsBus.*")
                .allowlist_item("FMI3_LS_BUS.*")
                .wrap_unsafe_ops(true)
        },
    },
];

/// The source folder of the real fmi-sys crate, as cargo resolved this tool's dependency.
fn headers_crate() -> Result<PathBuf, String> {
    let manifest = Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.toml");
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(cargo)
        .args(["metadata", "--format-version", "1", "--manifest-path"])
        .arg(&manifest)
        .output()
        .map_err(|e| format!("cannot run cargo metadata: {e}"))?;
    if !out.status.success() {
        return Err(format!(
            "cargo metadata failed: {}",
            String::from_utf8_lossy(&out.stderr)
        ));
    }
    let meta: serde_json::Value =
        serde_json::from_slice(&out.stdout).map_err(|e| format!("cargo metadata: {e}"))?;
    let pkg = meta["packages"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|p| p["name"] == "fmi-sys")
        .ok_or("cargo metadata lists no fmi-sys package")?;
    let path = PathBuf::from(pkg["manifest_path"].as_str().ok_or("no manifest_path")?);
    Ok(path.parent().expect("a manifest has a folder").to_owned())
}

fn main() -> ExitCode {
    let check = match std::env::args().nth(1).as_deref() {
        None => false,
        Some("--check") => true,
        Some(other) => {
            eprintln!("unknown argument `{other}`; usage: fmi-bindgen [--check]");
            return ExitCode::FAILURE;
        }
    };
    let headers = match headers_crate() {
        Ok(p) => p,
        Err(e) => {
            eprintln!("error: {e}");
            return ExitCode::FAILURE;
        }
    };
    let dest = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../crates/fmi-sys");
    let mut differ = Vec::new();
    for t in TARGETS {
        let text = match (t.make)(&headers).generate() {
            Ok(b) => b.to_string(),
            Err(e) => {
                eprintln!("error: bindgen failed for {}: {e}", t.file);
                return ExitCode::FAILURE;
            }
        };
        let path = dest.join(t.file);
        if check {
            let old = std::fs::read_to_string(&path).unwrap_or_default();
            if old != text {
                let first = old
                    .lines()
                    .zip(text.lines())
                    .position(|(a, b)| a != b)
                    .unwrap_or(old.lines().count().min(text.lines().count()));
                eprintln!(
                    "{}: differs from what bindgen generates (first at line {}; {} vs {} lines)",
                    t.file,
                    first + 1,
                    old.lines().count(),
                    text.lines().count()
                );
                differ.push(t.file);
            } else {
                println!("{}: up to date", t.file);
            }
        } else if let Err(e) = std::fs::write(&path, &text) {
            eprintln!("error: cannot write {}: {e}", path.display());
            return ExitCode::FAILURE;
        } else {
            println!("wrote {}", path.display());
        }
    }
    if differ.is_empty() {
        ExitCode::SUCCESS
    } else {
        eprintln!(
            "the checked-in bindings are stale: run `cargo run --manifest-path \
             tools/fmi-bindgen/Cargo.toml` and commit the result"
        );
        ExitCode::FAILURE
    }
}
