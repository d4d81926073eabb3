//! The files a user hands the project: key files, scenario files, sweep files, robot files. Any bytes give a
//! value or an error whose message names what to fix, never a panic; a key that parses writes
//! back the same key, and a scenario that parses has only finite, checked parameters.
#![no_main]

use flexjoint::hil::auth::Psk;
use flexjoint::hil::quanser::config::RobotFile;
use flexjoint::runner::scenario::Scenario;
use flexjoint::runner::sweep::Sweep;
use libfuzzer_sys::fuzz_target;
use std::path::Path;

fuzz_target!(|data: &[u8]| {
    let Some((&which, rest)) = data.split_first() else {
        return;
    };
    match which % 4 {
        0 => match Psk::parse_bytes(rest) {
            Ok(k) => assert_eq!(Psk::parse(&k.to_file_text()).unwrap(), k),
            Err(e) => assert!(!e.0.is_empty()),
        },
        1 => {
            let Ok(text) = std::str::from_utf8(rest) else {
                return;
            };
            match Scenario::parse(text, "fuzz.toml", None) {
                Ok(spec) => {
                    assert!(spec.duration.is_finite() && spec.duration > 0.0);
                    assert!(spec.step.is_finite() && spec.step > 0.0);
                }
                Err(e) => assert!(e.to_string().contains("fuzz.toml")),
            }
        }
        3 => {
            let Ok(text) = std::str::from_utf8(rest) else {
                return;
            };
            // A robot file is valid or refused with its path and the field to fix.
            match RobotFile::parse(text, "robot.toml") {
                Ok(file) => file.validate("robot.toml").expect("a parsed file is valid"),
                Err(e) => {
                    assert!(e.path == "robot.toml" && !e.field.is_empty() && !e.why.is_empty())
                }
            }
        }
        _ => {
            let Ok(text) = std::str::from_utf8(rest) else {
                return;
            };
            // `base` is read relative to the shipped sweeps, as a sweep beside them would.
            let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../scenarios/sweeps");
            match Sweep::parse(text, "fuzz.toml", &dir, None) {
                Ok(_) => {}
                Err(e) => assert!(!e.to_string().is_empty()),
            }
        }
    }
});
