//! What the PPL-rs processes share, and nothing else: the observation and action layout,
//! network inference, the run configuration, the wire messages and the Zenoh key space.
//!
//! `common` does no I/O of its own but behind features: `bus` opens a Zenoh session from the
//! config, `cli` holds what the command lines share, `mcap` writes recordings, `live_view` serves them on a Foxglove WebSocket; the role
//! crates do the rest.

#[cfg(feature = "bus")]
pub mod bus;
#[cfg(feature = "cli")]
pub mod cli;
pub mod config;
pub mod curriculum;
pub mod keys;
pub mod layout;
#[cfg(feature = "live_view")]
pub mod live_view;
#[cfg(feature = "mcap")]
pub mod mcap_file;
pub mod nn;
#[cfg(feature = "plot")]
pub mod plot;
pub mod proprioception;
pub mod robot;
pub mod symmetry;
pub mod tracking;
pub mod unitree;
pub mod wire;
