//! flexjoint: the backstepping impedance controller for flexible-joint arms of Jiang
//! and Irie (2020), corrected as docs/control-law.md writes it, with an exact
//! reference plant and closed loop.

pub mod closed_loop;
pub mod control;
pub mod fmi;
pub mod hil;
pub mod model;
pub mod plant;
pub mod runner;
