//! The joint PD loop (SPEC §2): τ = Kp(q* − q) − Kd·q̇, limited to the motor torque limits.
//!
//! Two ways to apply it are implemented, selected by [`common::config::SimConfig::actuator`]:
//!
//! - [`ActuatorModel::ExplicitTorque`] (default): the torque is computed from the state at the
//!   start of every physics substep and applied as a joint torque for that substep, clamped to
//!   the limits. This is what legged_gym and Isaac Lab do, what the Go2's policy-side PD of
//!   those frameworks assumes, and what makes the reported torque (the torque penalty of
//!   Table I) exactly the torque that acted.
//! - [`ActuatorModel::ImplicitMotor`]: rapier's force-based joint motor (`MotorModel::ForceBased`,
//!   stiffness Kp, damping Kd, maximal force = torque limit), solved implicitly with the
//!   contacts. Closer to a motor driver's own high-rate PD and unconditionally stable for any
//!   gains, but the torque it applies is only known approximately (re-evaluated after the
//!   step) and the motor costs solver work every iteration.
//!
//! Why explicit is the default (measured on the Go2, dt 5 ms, Kp 20, Kd 0.5, one solver
//! iteration, 2026-12-14):
//! - Stability: the explicit loop holds the stance (base settles at 0.269 m, feet carry the
//!   weight to 0.1 %) and survives random targets and 0.3 m drops. The implicit motor, solved
//!   by one projected Gauss–Seidel sweep together with the contacts, does not converge on the
//!   coupled leg–base dynamics: the stance creeps (hip abduction drifts ~0.8 rad, the base
//!   sinks to 0.16 m within 5 s at 1 iteration; still drifting at 4 iterations), so it needs
//!   many iterations to be usable.
//! - Speed (valgrind instruction counts, deterministic): explicit costs 0.73 M instructions per
//!   substep, the implicit motor 8 % more at one iteration and 3.4× as much at the four it
//!   would need (each iteration re-solves every constraint); wall clock on the 2-core machine
//!   ≈ 19,800 vs 18,100 substeps/s (best of 12).
//! - Fidelity to the training setup: legged_gym and Isaac Lab apply exactly this clamped
//!   explicit PD, so the torque the reward penalises is the torque that acted.

pub use common::config::ActuatorModel;
use common::layout::NUM_JOINTS;

/// Joint PD gains, per joint so domain randomization (Table III: ×0.8–1.2) can scale them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdGains {
    /// Stiffness Kp per joint (N·m/rad).
    pub kp_n_m_per_rad: [f32; NUM_JOINTS],
    /// Damping Kd per joint (N·m·s/rad).
    pub kd_n_m_s_per_rad: [f32; NUM_JOINTS],
}

impl PdGains {
    /// The same gains on every joint.
    pub fn uniform(kp_n_m_per_rad: f32, kd_n_m_s_per_rad: f32) -> Self {
        Self {
            kp_n_m_per_rad: [kp_n_m_per_rad; NUM_JOINTS],
            kd_n_m_s_per_rad: [kd_n_m_s_per_rad; NUM_JOINTS],
        }
    }
}

/// τ = clamp(Kp(q* − q) − Kd·q̇, −τ_max, τ_max) for every joint (N·m).
pub fn pd_torques(
    gains: &PdGains,
    torque_limits_n_m: &[f32; NUM_JOINTS],
    targets_rad: &[f32; NUM_JOINTS],
    joint_pos_rad: &[f32; NUM_JOINTS],
    joint_vel_rad_s: &[f32; NUM_JOINTS],
) -> [f32; NUM_JOINTS] {
    std::array::from_fn(|i| {
        let torque = gains.kp_n_m_per_rad[i] * (targets_rad[i] - joint_pos_rad[i])
            - gains.kd_n_m_s_per_rad[i] * joint_vel_rad_s[i];
        torque.clamp(-torque_limits_n_m[i], torque_limits_n_m[i])
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pd_torque_by_hand_and_clamped() {
        let gains = PdGains::uniform(20.0, 0.5);
        let limits = [23.7; NUM_JOINTS];
        let mut targets = [0.0; NUM_JOINTS];
        let mut pos = [0.0; NUM_JOINTS];
        let mut vel = [0.0; NUM_JOINTS];
        targets[0] = 0.5; // 20 × 0.5 − 0.5 × 2 = 9
        vel[0] = 2.0;
        targets[1] = 3.0; // 60 → clamped to 23.7
        pos[2] = 2.0; // −40 → −23.7
        vel[3] = -4.0; // +2
        let torques = pd_torques(&gains, &limits, &targets, &pos, &vel);
        assert!((torques[0] - 9.0).abs() < 1e-6);
        assert_eq!(torques[1], 23.7);
        assert_eq!(torques[2], -23.7);
        assert!((torques[3] - 2.0).abs() < 1e-6);
        assert_eq!(torques[4], 0.0);
    }
}
