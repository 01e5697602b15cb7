//! Deploy's side of the bus (SPEC §7): `LowState_` in and `LowCmd_` out on the robot's keys
//! (as zenoh-bridge-dds maps a Go2's `rt/lowstate` and `rt/lowcmd`), plus deploy's own inputs:
//! velocity commands, the e-stop and signed weights ([`common::keys::RobotKeys`]).
//!
//! Payloads: `LowState_` / `LowCmd_` are raw CDR ([`crate::unitree`]); a velocity command is
//! 12 bytes, v_x, v_y (m/s) and ω_z (rad/s) as `f32` little-endian
//! ([`encode_velocity_command`]); any sample on the e-stop key engages it; weights are the
//! signed envelope of [`crate::weights`].

use crate::controller::VelocityCommand;
use crate::unitree::{LowCmd, LowState};
use common::bus::{zenoh_error, LinkError};
use common::keys::RobotKeys;
use std::time::Instant;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::{CongestionControl, Priority};
use zenoh::sample::Sample;
use zenoh::{Session, Wait};

/// Bytes of a velocity-command payload.
pub const VELOCITY_COMMAND_LEN: usize = 12;

/// The velocity-command payload: v_x, v_y, ω_z as `f32` little-endian.
pub fn encode_velocity_command(command: &VelocityCommand) -> [u8; VELOCITY_COMMAND_LEN] {
    let mut bytes = [0; VELOCITY_COMMAND_LEN];
    for (chunk, value) in bytes.chunks_exact_mut(4).zip([
        command.lin_vel_x_m_s,
        command.lin_vel_y_m_s,
        command.ang_vel_z_rad_s,
    ]) {
        chunk.copy_from_slice(&value.to_le_bytes());
    }
    bytes
}

/// Reads a velocity-command payload; `None` unless it is exactly 12 bytes of finite values.
pub fn decode_velocity_command(bytes: &[u8]) -> Option<VelocityCommand> {
    let bytes: &[u8; VELOCITY_COMMAND_LEN] = bytes.try_into().ok()?;
    let value = |i: usize| {
        let v = f32::from_le_bytes([bytes[i], bytes[i + 1], bytes[i + 2], bytes[i + 3]]);
        v.is_finite().then_some(v)
    };
    Some(VelocityCommand {
        lin_vel_x_m_s: value(0)?,
        lin_vel_y_m_s: value(4)?,
        ang_vel_z_rad_s: value(8)?,
    })
}

/// What the link received, refused and sent.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct DeployLinkCounters {
    /// `LowState_` messages decoded and handed on.
    pub low_states: u64,
    /// `LowState_` messages skipped because a newer one was already queued.
    pub low_states_superseded: u64,
    /// `LowState_` payloads refused as malformed.
    pub low_states_malformed: u64,
    /// `LowState_` messages refused for a CRC mismatch (when checked).
    pub low_states_bad_crc: u64,
    /// Velocity commands accepted.
    pub velocity_commands: u64,
    /// Velocity-command payloads refused (wrong length, non-finite).
    pub velocity_commands_refused: u64,
    /// E-stop samples received.
    pub emergency_stops: u64,
    /// Weights payloads received (verified later by the policy store).
    pub weights_received: u64,
    /// `LowCmd_` messages published.
    pub low_cmds_published: u64,
}

/// Deploy's Zenoh entities.
pub struct DeployLink {
    low_cmd: Publisher<'static>,
    low_state: Subscriber<FifoChannelHandler<Sample>>,
    velocity_command: Subscriber<FifoChannelHandler<Sample>>,
    emergency_stop: Subscriber<FifoChannelHandler<Sample>>,
    weights: Subscriber<FifoChannelHandler<Sample>>,
    verify_low_state_crc: bool,
    counters: DeployLinkCounters,
}

impl DeployLink {
    /// Declares the publisher and subscribers on `keys`. `LowCmd_` goes out express (no
    /// batching) at real-time priority and is dropped rather than queued under congestion: a
    /// late command is worse than the next one. `verify_low_state_crc` refuses states whose
    /// CRC does not match.
    ///
    /// # Errors
    /// [`LinkError::Zenoh`] when a declaration fails.
    pub fn new(
        session: &Session,
        keys: &RobotKeys,
        verify_low_state_crc: bool,
    ) -> Result<Self, LinkError> {
        let low_cmd = session
            .declare_publisher(keys.low_cmd())
            .express(true)
            .priority(Priority::RealTime)
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(zenoh_error)?;
        let subscribe = |key: String| session.declare_subscriber(key).wait().map_err(zenoh_error);
        Ok(Self {
            low_cmd,
            low_state: subscribe(keys.low_state())?,
            velocity_command: subscribe(keys.velocity_command())?,
            emergency_stop: subscribe(keys.emergency_stop())?,
            weights: subscribe(keys.weights())?,
            verify_low_state_crc,
            counters: DeployLinkCounters::default(),
        })
    }

    fn decode_low_state(&mut self, sample: &Sample) -> Option<LowState> {
        let state = match LowState::from_cdr(&sample.payload().to_bytes()) {
            Ok(state) => state,
            Err(error) => {
                self.counters.low_states_malformed += 1;
                if self.counters.low_states_malformed % 1000 == 1 {
                    tracing::warn!(%error, count = self.counters.low_states_malformed, "refused a malformed LowState_");
                }
                return None;
            }
        };
        if self.verify_low_state_crc {
            if let Err(error) = state.verify_crc() {
                self.counters.low_states_bad_crc += 1;
                if self.counters.low_states_bad_crc % 1000 == 1 {
                    tracing::warn!(%error, count = self.counters.low_states_bad_crc, "refused a LowState_ with a bad CRC");
                }
                return None;
            }
        }
        Some(state)
    }

    /// Waits until `deadline` for a `LowState_` and returns the newest valid one queued (older
    /// ones are skipped and counted), or `None` if none came in time.
    pub fn wait_low_state(&mut self, deadline: Instant) -> Option<LowState> {
        let mut newest = None;
        if let Ok(Some(sample)) = self.low_state.recv_deadline(deadline) {
            newest = self.decode_low_state(&sample);
        }
        while let Ok(Some(sample)) = self.low_state.try_recv() {
            if let Some(state) = self.decode_low_state(&sample) {
                if newest.is_some() {
                    self.counters.low_states_superseded += 1;
                }
                newest = Some(state);
            }
        }
        if newest.is_some() {
            self.counters.low_states += 1;
        }
        newest
    }

    /// The newest valid velocity command received since the last call.
    pub fn newest_velocity_command(&mut self) -> Option<VelocityCommand> {
        let mut newest = None;
        while let Ok(Some(sample)) = self.velocity_command.try_recv() {
            match decode_velocity_command(&sample.payload().to_bytes()) {
                Some(command) => {
                    self.counters.velocity_commands += 1;
                    newest = Some(command);
                }
                None => {
                    self.counters.velocity_commands_refused += 1;
                    tracing::warn!(
                        "refused a velocity command: not 12 bytes of finite f32 (v_x, v_y, ω_z)"
                    );
                }
            }
        }
        newest
    }

    /// Whether an e-stop sample arrived since the last call.
    pub fn emergency_stop_requested(&mut self) -> bool {
        let mut requested = false;
        while let Ok(Some(_)) = self.emergency_stop.try_recv() {
            self.counters.emergency_stops += 1;
            requested = true;
        }
        requested
    }

    /// The weights payloads received since the last call, oldest first (unverified).
    pub fn received_weights(&mut self) -> Vec<Vec<u8>> {
        let mut received = Vec::new();
        while let Ok(Some(sample)) = self.weights.try_recv() {
            self.counters.weights_received += 1;
            received.push(sample.payload().to_bytes().into_owned());
        }
        received
    }

    /// Publishes `command` (CDR) on `[<scope>/]rt/lowcmd`.
    ///
    /// # Errors
    /// [`LinkError::Zenoh`] when the put fails.
    pub fn publish_low_cmd(&mut self, command: &LowCmd) -> Result<(), LinkError> {
        self.low_cmd
            .put(command.to_cdr())
            .wait()
            .map_err(zenoh_error)?;
        self.counters.low_cmds_published += 1;
        Ok(())
    }

    /// What was received and sent so far.
    pub fn counters(&self) -> DeployLinkCounters {
        self.counters
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn velocity_commands_round_trip_and_bad_payloads_are_refused() {
        let command = VelocityCommand {
            lin_vel_x_m_s: 0.5,
            lin_vel_y_m_s: -0.25,
            ang_vel_z_rad_s: 1.0,
        };
        let bytes = encode_velocity_command(&command);
        assert_eq!(&bytes[..4], &0.5f32.to_le_bytes());
        assert_eq!(decode_velocity_command(&bytes), Some(command));
        assert_eq!(decode_velocity_command(&bytes[..11]), None);
        assert_eq!(decode_velocity_command(&[0; 13]), None);
        let mut nan = bytes;
        nan[4..8].copy_from_slice(&f32::NAN.to_le_bytes());
        assert_eq!(decode_velocity_command(&nan), None);
    }
}
