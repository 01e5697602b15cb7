//! Velocity commands (v_x, v_y, ω_z in the base frame) and how they are sampled (SPEC §2, §9):
//! free commands on flat ground, commands along the course on crawl and pinned courses, and
//! legged_gym's heading control that holds the yaw there.

use super::slot::{EnvSlot, Shared};
use crate::terrain::Traversal;
use common::config::SimConfig;
use common::layout::{COMMAND_DIM, COMMAND_SEGMENTS};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A velocity command in the base frame.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// Planar velocity (v_x forward, v_y left) (m/s).
    pub lin_vel_xy_m_s: [f32; 2],
    /// Yaw rate ω_z (rad/s).
    pub ang_vel_z_rad_s: f32,
}

impl Command {
    /// Commanded planar speed ‖v_cmd‖ (m/s).
    pub fn lin_speed_m_s(&self) -> f32 {
        self.lin_vel_xy_m_s[0].hypot(self.lin_vel_xy_m_s[1])
    }

    /// Physical values in [`COMMAND_SEGMENTS`] order (v_x, v_y, ω_z).
    pub fn to_array(&self) -> [f32; COMMAND_DIM] {
        [
            self.lin_vel_xy_m_s[0],
            self.lin_vel_xy_m_s[1],
            self.ang_vel_z_rad_s,
        ]
    }

    /// Writes the command as the networks see it (scaled per [`COMMAND_SEGMENTS`]).
    pub fn write_observation(&self, out: &mut [f32; COMMAND_DIM]) {
        common::layout::apply_scales(&COMMAND_SEGMENTS, &self.to_array(), out);
    }
}

/// Draws commands: each component uniform in its configured range; then, with probability
/// `zero_command_fraction`, the whole command is zero (a standing env, as Isaac Lab's
/// `rel_standing_envs`); otherwise a planar part slower than `command_min_lin_vel_m_s` is set
/// to zero (legged_gym) while ω_z is kept, so turning on the spot is still trained.
#[derive(Debug, Clone, PartialEq)]
pub struct CommandSampler {
    lin_vel_x_m_s: [f32; 2],
    lin_vel_y_m_s: [f32; 2],
    ang_vel_z_rad_s: [f32; 2],
    zero_fraction: f32,
    min_lin_vel_m_s: f32,
}

fn uniform(rng: &mut impl Rng, range: [f32; 2]) -> f32 {
    if range[1] > range[0] {
        rng.random_range(range[0]..range[1])
    } else {
        range[0]
    }
}

impl CommandSampler {
    /// A sampler with the ranges of `config` (validated by [`SimConfig::validate`]).
    pub fn new(config: &SimConfig) -> Self {
        Self {
            lin_vel_x_m_s: config.command_lin_vel_x_m_s,
            lin_vel_y_m_s: config.command_lin_vel_y_m_s,
            ang_vel_z_rad_s: config.command_ang_vel_z_rad_s,
            zero_fraction: config.zero_command_fraction,
            min_lin_vel_m_s: config.command_min_lin_vel_m_s,
        }
    }

    /// Draws one command. Under a given configuration every draw consumes the same number of
    /// random values, so that an env's stream does not depend on which branch a draw took.
    pub fn sample(&self, rng: &mut impl Rng) -> Command {
        let standing = rng.random::<f32>() < self.zero_fraction;
        let mut command = Command {
            lin_vel_xy_m_s: [
                uniform(rng, self.lin_vel_x_m_s),
                uniform(rng, self.lin_vel_y_m_s),
            ],
            ang_vel_z_rad_s: uniform(rng, self.ang_vel_z_rad_s),
        };
        if standing {
            command = Command::default();
        } else if command.lin_speed_m_s() < self.min_lin_vel_m_s {
            command.lin_vel_xy_m_s = [0.0, 0.0];
        }
        command
    }
}

// ---- Course commands and heading control (crawl and pinned courses).

/// Gain of the heading control on crawl courses: ω_z command = gain × yaw error (legged_gym).
pub const HEADING_GAIN: f32 = 0.5;

/// A command for a crawl course: with probability `zero_command_fraction` none, else a speed
/// along the traversal axis pointing through the course: from `course_speed_m_s` where set,
/// else from the |v_x| range forward/backward and the |v_y| range sideways, at least
/// `command_min_lin_vel_m_s`. ω_z comes from the heading control.
pub(super) fn course_command(
    traversal: Traversal,
    sim: &SimConfig,
    rng: &mut ChaCha8Rng,
) -> (Command, f32) {
    if rng.random::<f32>() < sim.zero_command_fraction {
        return (Command::default(), 0.0);
    }
    let [slowest, fastest] = sim.course_speed_m_s.unwrap_or_else(|| {
        let range = match traversal {
            Traversal::Forward | Traversal::Backward => sim.command_lin_vel_x_m_s,
            Traversal::LeftSideFirst | Traversal::RightSideFirst => sim.command_lin_vel_y_m_s,
        };
        let fastest = range[0].abs().max(range[1].abs());
        [sim.command_min_lin_vel_m_s.min(fastest), fastest]
    });
    let speed = if fastest > slowest {
        rng.random_range(slowest..=fastest)
    } else {
        fastest
    };
    let [dx, dy] = traversal.command_direction_base();
    let command = Command {
        lin_vel_xy_m_s: [speed * dx, speed * dy],
        ang_vel_z_rad_s: 0.0,
    };
    (command, speed)
}

/// A new command for `slot` (course-directed on crawl and pinned courses).
pub(super) fn sample_command(slot: &mut EnvSlot, shared: &Shared) {
    if let Some(pinned) = slot.pinned {
        let [dx, dy] = pinned.traversal.command_direction_base();
        slot.command = Command {
            lin_vel_xy_m_s: [pinned.speed_m_s * dx, pinned.speed_m_s * dy],
            ang_vel_z_rad_s: 0.0,
        };
        slot.course_speed_m_s = pinned.speed_m_s;
        return;
    }
    match slot.traversal {
        Some(traversal) => {
            let (command, speed) = course_command(traversal, &shared.sim, &mut slot.rng);
            slot.command = command;
            slot.course_speed_m_s = speed;
        }
        None => slot.command = shared.sampler.sample(&mut slot.rng),
    }
}

/// `angle_rad` wrapped to [−π, π).
pub(super) fn wrapped_rad(angle_rad: f32) -> f32 {
    (angle_rad + std::f32::consts::PI).rem_euclid(std::f32::consts::TAU) - std::f32::consts::PI
}

/// legged_gym's heading command on crawl courses: ω_z = 0.5 × (target yaw − yaw), wrapped
/// and clipped to the ω_z range.
pub(super) fn hold_heading(slot: &mut EnvSlot, shared: &Shared, yaw_rad: f32) {
    let Some(traversal) = slot.traversal else {
        return;
    };
    let error = wrapped_rad(traversal.yaw_rad() - yaw_rad);
    let [low, high] = shared.sim.command_ang_vel_z_rad_s;
    slot.command.ang_vel_z_rad_s = (HEADING_GAIN * error).clamp(low.min(0.0), high.max(0.0));
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn samples_stay_in_range_and_small_commands_are_zeroed() {
        let config = SimConfig {
            zero_command_fraction: 0.25,
            ..SimConfig::default()
        };
        let sampler = CommandSampler::new(&config);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut standing = 0;
        let draws = 4000;
        for _ in 0..draws {
            let command = sampler.sample(&mut rng);
            let [vx, vy] = command.lin_vel_xy_m_s;
            assert!((-1.0..1.0).contains(&vx) && (-0.5..0.5).contains(&vy));
            assert!((-1.0..1.0).contains(&command.ang_vel_z_rad_s));
            let speed = command.lin_speed_m_s();
            assert!(
                speed == 0.0 || speed >= 0.1,
                "small command {speed} not zeroed"
            );
            if command == Command::default() {
                standing += 1;
            }
        }
        let share = standing as f32 / draws as f32;
        assert!((0.22..0.28).contains(&share), "standing share {share}");
    }

    #[test]
    fn observation_is_scaled_per_layout() {
        let command = Command {
            lin_vel_xy_m_s: [0.5, -0.25],
            ang_vel_z_rad_s: 1.0,
        };
        let mut out = [0.0; COMMAND_DIM];
        command.write_observation(&mut out);
        assert_eq!(out, [1.0, -0.5, 0.25]);
    }

    #[test]
    fn degenerate_ranges_give_their_value() {
        let config = SimConfig {
            command_lin_vel_x_m_s: [0.6, 0.6],
            command_lin_vel_y_m_s: [0.0, 0.0],
            command_ang_vel_z_rad_s: [0.0, 0.0],
            zero_command_fraction: 0.0,
            ..SimConfig::default()
        };
        let command = CommandSampler::new(&config).sample(&mut ChaCha8Rng::seed_from_u64(1));
        assert_eq!(
            command,
            Command {
                lin_vel_xy_m_s: [0.6, 0.0],
                ang_vel_z_rad_s: 0.0
            }
        );
    }
}
