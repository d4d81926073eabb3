//! flexjoint: the backstepping impedance controller for flexible-joint arms of Jiang and Irie
//! (2020), corrected as docs/control-law.md writes it, as FMI Co-Simulation FMUs, with an exact
//! reference plant, a Rapier plant, a hardware-in-the-loop link and a runner.
//!
//! The modules, each importing only those above it (ARCHITECTURE.md):
//!
//! - [`model`]: the arm's dynamics, written once over a generic scalar;
//! - [`control`]: the law;
//! - [`plant`]: the exact reference plant and the Rapier arm;
//! - [`closed_loop`]: the pure-Rust reference loop every other test compares against;
//! - [`hil`]: the HIL link: protocol, adapter, driver with its safety, simulated robot;
//! - [`fmi`]: the FMI layer, generic and safe, knowing no model;
//! - [`fmus`]: the project's FMUs on top of it;
//! - [`abi`]: the exported C functions (the FMI side's only `unsafe`);
//! - [`runner`]: the main job, scenarios and sweeps.
#![deny(unsafe_code)]

pub mod abi;
pub mod closed_loop;
pub mod control;
pub mod fmi;
pub mod fmus;
pub mod hil;
pub mod model;
pub mod plant;
pub mod runner;
