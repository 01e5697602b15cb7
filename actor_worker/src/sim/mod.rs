//! The Go2 simulator on rapier: robot description, actuators, one world per environment.

mod state;

pub use state::{RobotState, BODY_PARTS, LEG_PARTS};
