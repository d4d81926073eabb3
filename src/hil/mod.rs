//! Hardware in the loop: the wire protocol (docs/hil-protocol.md), the robot-side driver with its
//! safety logic and a simulated robot, and the adapter that the FlexibleJointArmHIL FMU drives.
//!
//! - [`protocol`]: the datagrams, their encoding and checks, shared by both ends;
//! - [`auth`]: the pre-shared key, the session keys and the tag of every datagram;
//! - [`adapter`]: the co-simulation end, one command and one measurement per step;
//! - [`driver`]: the robot end, its 1 kHz loop and every safety rule;
//! - [`sim`]: the simulated robot the driver runs without hardware;
//! - [`quanser`]: the Quanser backend: the paper's robot through a Quanser card and the HIL API,
//!   loaded at run time, with the card's own watchdog (`unsafe` in its `ffi` only);
//! - [`os`]: clocks, timers, the hybrid wait, scheduling, memory locking and pinning, hil's only
//!   `unsafe` and its only libc calls;
//! - [`cli`]: the `driver` and `keygen` subcommands.

pub mod adapter;
pub mod auth;
pub mod cli;
pub mod driver;
pub mod os;
pub mod protocol;
pub mod quanser;
pub mod sim;

pub use adapter::{AdapterConfig, HilAdapter, HilError, PlantOutputs, StepStatus};
pub use auth::{Auth, Psk};
pub use cli::{run_driver_cli, run_keygen, DriverArgs, SimPlantKind};
pub use driver::{DriverConfig, DriverHandle, Operator, RobotDriver};
pub use sim::{SimPlant, SimRobot};
