//! The Go2 simulator on rapier: robot description, actuators, one world per environment.
//!
//! - [`RobotDescription`]: the robot as data (`common/robots/go2.toml`, or a URDF via
//!   [`description_from_urdf`]).
//! - [`Go2World`]: one robot on static [`TerrainCollider`]s, a multibody articulation stepped
//!   at 200 Hz with the joint PD loop ([`pd_torques`], [`ActuatorModel`]) every substep.
//!   `articulation` builds its rapier world from the description; `contacts` books each
//!   substep's contact impulses on the robot's parts.
//! - [`RobotState`]: what a world reports after each policy step (the contract with `env`).
//! - [`physics_steps_per_s`]: the single-thread physics benchmark.

mod actuator;
mod articulation;
mod bench;
mod contacts;
mod description;
mod error;
#[cfg(test)]
mod reference_tests;
mod robot_file;
mod state;
mod terrain;
pub mod urdf;
mod world;

pub use actuator::{pd_torques, ActuatorModel, PdGains};
pub use bench::{physics_steps_per_s, physics_steps_per_s_with, BENCH_TARGET_AMPLITUDE_RAD};
pub use contacts::CONTACT_FORCE_THRESHOLD_N;
pub use description::{
    BodyPart, ColliderDescription, HomePose, JointDescription, LegDescription, LinkDescription,
    RobotDescription, ShapeDescription, GO2_DESCRIPTION_TOML,
};
pub use error::SimError;
pub use state::{RobotState, BODY_PARTS, LEG_PARTS};
pub use terrain::TerrainCollider;
pub use urdf::{description_from_urdf, UrdfMapping};
pub use world::{Go2World, GRAVITY_M_S2, TERRAIN_CONTACT_FREQUENCY_HZ};
