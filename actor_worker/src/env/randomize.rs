//! Domain randomization (Table III) and random pushes (SPEC §2).
//!
//! [`RobotRandomization`] holds one episode's draw of every robot row of Table III; it is
//! sampled at each reset (with `sim.domain_randomization`) and applied to the world before the
//! episode starts. Terrain rows (stair width, tunnel start and length) are drawn by the
//! generators in [`crate::terrain`]. [`PushSchedule`] applies random external forces whose
//! force and point reach the critic through [`crate::sim::RobotState`].
//!
//! | row | range | where it goes |
//! |---|---|---|
//! | base mass | −1..+3 kg added | [`Go2World::set_body_mass_properties`] (inertia kept) |
//! | base CoM | ±0.01 m per axis | same |
//! | link mass, inertia | ×0.8–1.2 each, per link | same, every leg link |
//! | link CoM | ±0.005 m per axis, per link | same |
//! | foot friction | 0.4–1.0 | [`Go2World::set_foot_friction`] |
//! | joint friction | 0–0.001 N·m, per joint | [`Go2World::set_joint_dynamics`] |
//! | joint armature | 0–0.001 kg·m², per joint | same |
//! | PD gains | Kp, Kd ×0.8–1.2, per joint | [`Go2World::set_pd_gains`] |
//! | observation delay | 0–0.02 s | [`delay_observation`] in the environment |

use crate::sim::{Go2World, PdGains, RobotDescription};
use common::config::SimConfig;
use common::layout::{NUM_JOINTS, POLICY_DT_S, PROPRIO_DIM, PROPRIO_SEGMENTS};
use rand::Rng;

/// Added base mass (kg).
pub const BASE_MASS_OFFSET_RANGE_KG: [f32; 2] = [-1.0, 3.0];
/// Base centre-of-mass shift per axis (m).
pub const BASE_COM_OFFSET_M: f32 = 0.01;
/// Link mass factor.
pub const LINK_MASS_SCALE_RANGE: [f32; 2] = [0.8, 1.2];
/// Link centre-of-mass shift per axis (m).
pub const LINK_COM_OFFSET_M: f32 = 0.005;
/// Link inertia factor.
pub const LINK_INERTIA_SCALE_RANGE: [f32; 2] = [0.8, 1.2];
/// Foot friction coefficient (terrain is 1, coefficients multiply).
pub const FOOT_FRICTION_RANGE: [f32; 2] = [0.4, 1.0];
/// Joint dry friction (N·m).
pub const JOINT_FRICTION_RANGE_N_M: [f32; 2] = [0.0, 0.001];
/// Joint armature (kg·m²).
pub const JOINT_ARMATURE_RANGE_KG_M2: [f32; 2] = [0.0, 0.001];
/// PD gain factor (of Kp = 20, Kd = 0.5).
pub const PD_GAIN_SCALE_RANGE: [f32; 2] = [0.8, 1.2];
/// Observation delay (s).
pub const OBSERVATION_DELAY_RANGE_S: [f32; 2] = [0.0, 0.02];
/// Push points are drawn in this box about the base origin (m, base frame): the Go2 trunk.
pub const PUSH_POINT_HALF_EXTENTS_M: [f32; 3] = [0.15, 0.04, 0.05];

fn uniform(rng: &mut impl Rng, range: [f32; 2]) -> f32 {
    if range[1] > range[0] {
        rng.random_range(range[0]..=range[1])
    } else {
        range[0]
    }
}

fn symmetric(rng: &mut impl Rng, half: f32) -> [f32; 3] {
    std::array::from_fn(|_| uniform(rng, [-half, half]))
}

/// One episode's robot parameters (Table III).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotRandomization {
    /// Mass added to the base (kg).
    pub base_mass_offset_kg: f32,
    /// Shift of the base centre of mass (m, base frame).
    pub base_com_offset_m: [f32; 3],
    /// Mass factor of each joint's child link, Unitree order.
    pub link_mass_scale: [f32; NUM_JOINTS],
    /// Centre-of-mass shift of each link (m, link frame).
    pub link_com_offset_m: [[f32; 3]; NUM_JOINTS],
    /// Inertia factor of each link.
    pub link_inertia_scale: [f32; NUM_JOINTS],
    /// Foot friction coefficient.
    pub foot_friction: f32,
    /// Joint dry friction (N·m).
    pub joint_friction_n_m: [f32; NUM_JOINTS],
    /// Joint armature (kg·m²).
    pub joint_armature_kg_m2: [f32; NUM_JOINTS],
    /// Kp factor per joint.
    pub kp_scale: [f32; NUM_JOINTS],
    /// Kd factor per joint.
    pub kd_scale: [f32; NUM_JOINTS],
    /// Delay of the proprioceptive observation (s).
    pub observation_delay_s: f32,
}

impl RobotRandomization {
    /// The description's own values (what a world is built with): no offsets, unit factors,
    /// `config.contact_friction` on the feet, the description's joint friction and armature.
    pub fn nominal(robot: &RobotDescription, config: &SimConfig) -> Self {
        let mut friction = [0.0; NUM_JOINTS];
        let mut armature = [0.0; NUM_JOINTS];
        for (i, joint) in robot.joints().enumerate() {
            friction[i] = joint.friction_n_m;
            armature[i] = joint.armature_kg_m2;
        }
        Self {
            base_mass_offset_kg: 0.0,
            base_com_offset_m: [0.0; 3],
            link_mass_scale: [1.0; NUM_JOINTS],
            link_com_offset_m: [[0.0; 3]; NUM_JOINTS],
            link_inertia_scale: [1.0; NUM_JOINTS],
            foot_friction: config.contact_friction,
            joint_friction_n_m: friction,
            joint_armature_kg_m2: armature,
            kp_scale: [1.0; NUM_JOINTS],
            kd_scale: [1.0; NUM_JOINTS],
            observation_delay_s: 0.0,
        }
    }

    /// A draw from the ranges of Table III.
    pub fn sample(rng: &mut impl Rng) -> Self {
        Self {
            base_mass_offset_kg: uniform(rng, BASE_MASS_OFFSET_RANGE_KG),
            base_com_offset_m: symmetric(rng, BASE_COM_OFFSET_M),
            link_mass_scale: std::array::from_fn(|_| uniform(rng, LINK_MASS_SCALE_RANGE)),
            link_com_offset_m: std::array::from_fn(|_| symmetric(rng, LINK_COM_OFFSET_M)),
            link_inertia_scale: std::array::from_fn(|_| uniform(rng, LINK_INERTIA_SCALE_RANGE)),
            foot_friction: uniform(rng, FOOT_FRICTION_RANGE),
            joint_friction_n_m: std::array::from_fn(|_| uniform(rng, JOINT_FRICTION_RANGE_N_M)),
            joint_armature_kg_m2: std::array::from_fn(|_| uniform(rng, JOINT_ARMATURE_RANGE_KG_M2)),
            kp_scale: std::array::from_fn(|_| uniform(rng, PD_GAIN_SCALE_RANGE)),
            kd_scale: std::array::from_fn(|_| uniform(rng, PD_GAIN_SCALE_RANGE)),
            observation_delay_s: uniform(rng, OBSERVATION_DELAY_RANGE_S),
        }
    }

    /// Sets every parameter on `world` (built from `robot` with `config`); applying
    /// [`RobotRandomization::nominal`] restores the world as built.
    pub fn apply(&self, world: &mut Go2World, robot: &RobotDescription, config: &SimConfig) {
        let base = &robot.base;
        let add = |a: [f32; 3], b: [f32; 3]| std::array::from_fn(|i| a[i] + b[i]);
        world.set_body_mass_properties(
            0,
            (base.mass_kg + self.base_mass_offset_kg).max(0.1 * base.mass_kg),
            add(base.com_m, self.base_com_offset_m),
            base.inertia_kg_m2,
        );
        let mut damping = [0.0; NUM_JOINTS];
        for (i, joint) in robot.joints().enumerate() {
            let link = &joint.link;
            world.set_body_mass_properties(
                i + 1,
                link.mass_kg * self.link_mass_scale[i],
                add(link.com_m, self.link_com_offset_m[i]),
                link.inertia_kg_m2.map(|v| v * self.link_inertia_scale[i]),
            );
            damping[i] = joint.damping_n_m_s_per_rad;
        }
        world.set_foot_friction(self.foot_friction);
        world.set_joint_dynamics(
            &damping,
            &self.joint_friction_n_m,
            &self.joint_armature_kg_m2,
        );
        let mut gains = PdGains::uniform(config.kp_n_m_per_rad, config.kd_n_m_s_per_rad);
        for i in 0..NUM_JOINTS {
            gains.kp_n_m_per_rad[i] *= self.kp_scale[i];
            gains.kd_n_m_s_per_rad[i] *= self.kd_scale[i];
        }
        world.set_pd_gains(gains);
    }
}

/// The observation the policy sees `delay_s` after the fact, at policy-step resolution:
/// the measured part of o_p (angular velocity, gravity, joint positions and velocities) is
/// interpolated linearly between the previous step's `previous` and this step's `current`
/// (delay 0 → `current`, one policy step 0.02 s → `previous`); the last action is the policy's
/// own and is never delayed.
pub fn delay_observation(
    current: &[f32; PROPRIO_DIM],
    previous: &[f32; PROPRIO_DIM],
    delay_s: f32,
    out: &mut [f32; PROPRIO_DIM],
) {
    let weight = (delay_s / POLICY_DT_S).clamp(0.0, 1.0);
    let measured = PROPRIO_SEGMENTS[4].start;
    for i in 0..PROPRIO_DIM {
        out[i] = if i < measured {
            current[i] + weight * (previous[i] - current[i])
        } else {
            current[i]
        };
    }
}

/// Random pushes: every `push_interval_s` a force (horizontal components uniform in
/// ±`push_max_force_n`, vertical in ± a third of it) at a random point of the trunk, held
/// for `push_duration_s`. The first push of an episode comes after a random part of the
/// interval so that environments are not pushed in step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PushSchedule {
    interval_steps: u32,
    duration_steps: u32,
    max_force_n: f32,
    steps_until_push: u32,
    steps_left: u32,
}

impl PushSchedule {
    /// The schedule of `config` (pushes off when its interval or force is 0).
    pub fn new(config: &SimConfig) -> Self {
        let steps = |seconds: f32| (seconds / POLICY_DT_S).round() as u32;
        Self {
            interval_steps: steps(config.push_interval_s),
            duration_steps: steps(config.push_duration_s).max(1),
            max_force_n: config.push_max_force_n,
            steps_until_push: u32::MAX,
            steps_left: 0,
        }
    }

    /// Starts an episode's schedule.
    pub fn reset(&mut self, rng: &mut impl Rng) {
        self.steps_left = 0;
        self.steps_until_push = if self.interval_steps == 0 || self.max_force_n <= 0.0 {
            u32::MAX
        } else {
            rng.random_range(1..=self.interval_steps)
        };
    }

    /// Advances one policy step (call before stepping the physics): starts or ends a push on
    /// `world`.
    pub fn advance(&mut self, world: &mut Go2World, rng: &mut impl Rng) {
        if self.steps_left > 0 {
            self.steps_left -= 1;
            if self.steps_left == 0 {
                world.set_external_force([0.0; 3], [0.0; 3]);
            }
        }
        if self.steps_until_push == u32::MAX {
            return;
        }
        self.steps_until_push = self.steps_until_push.saturating_sub(1);
        if self.steps_until_push == 0 {
            let horizontal = self.max_force_n;
            let force = [
                uniform(rng, [-horizontal, horizontal]),
                uniform(rng, [-horizontal, horizontal]),
                uniform(rng, [-horizontal / 3.0, horizontal / 3.0]),
            ];
            let [hx, hy, hz] = PUSH_POINT_HALF_EXTENTS_M;
            let point = [
                uniform(rng, [-hx, hx]),
                uniform(rng, [-hy, hy]),
                uniform(rng, [-hz, hz]),
            ];
            world.set_external_force(force, point);
            self.steps_left = self.duration_steps;
            self.steps_until_push = self.interval_steps;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::standing_base_height_m;
    use crate::sim::{TerrainCollider, GRAVITY_M_S2};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn standing(randomization: &RobotRandomization) -> (Go2World, RobotDescription) {
        let robot = RobotDescription::go2();
        let config = SimConfig::default();
        let mut world = Go2World::new(&robot, &config, &[TerrainCollider::flat_ground()])
            .expect("world builds");
        randomization.apply(&mut world, &robot, &config);
        let pose = robot.default_joint_pos_rad();
        world.reset(
            [0.0, 0.0, standing_base_height_m(&robot, &pose)],
            0.0,
            &pose,
        );
        (world, robot)
    }

    /// Mean vertical foot force over the last 25 of 75 standing steps (N).
    fn standing_foot_load_n(world: &mut Go2World, robot: &RobotDescription) -> [f32; 4] {
        let pose = robot.default_joint_pos_rad();
        let mut sums = [0.0; 4];
        for step in 0..75 {
            world.step(&pose);
            if step >= 50 {
                for (sum, force) in sums
                    .iter_mut()
                    .zip(&world.state().foot_contact_force_world_n)
                {
                    *sum += force[2] / 25.0;
                }
            }
        }
        sums
    }

    fn nominal() -> RobotRandomization {
        RobotRandomization::nominal(&RobotDescription::go2(), &SimConfig::default())
    }

    #[test]
    fn samples_stay_in_the_table_iii_ranges() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let inside = |v: f32, range: [f32; 2]| v >= range[0] && v <= range[1];
        for _ in 0..200 {
            let r = RobotRandomization::sample(&mut rng);
            assert!(inside(r.base_mass_offset_kg, BASE_MASS_OFFSET_RANGE_KG));
            assert!(r
                .base_com_offset_m
                .iter()
                .all(|v| v.abs() <= BASE_COM_OFFSET_M));
            assert!(r
                .link_mass_scale
                .iter()
                .all(|v| inside(*v, LINK_MASS_SCALE_RANGE)));
            assert!(r
                .link_com_offset_m
                .iter()
                .flatten()
                .all(|v| v.abs() <= LINK_COM_OFFSET_M));
            assert!(r
                .link_inertia_scale
                .iter()
                .all(|v| inside(*v, LINK_INERTIA_SCALE_RANGE)));
            assert!(inside(r.foot_friction, FOOT_FRICTION_RANGE));
            assert!(r
                .joint_friction_n_m
                .iter()
                .all(|v| inside(*v, JOINT_FRICTION_RANGE_N_M)));
            assert!(r
                .joint_armature_kg_m2
                .iter()
                .all(|v| inside(*v, JOINT_ARMATURE_RANGE_KG_M2)));
            assert!(r
                .kp_scale
                .iter()
                .chain(&r.kd_scale)
                .all(|v| inside(*v, PD_GAIN_SCALE_RANGE)));
            assert!(inside(r.observation_delay_s, OBSERVATION_DELAY_RANGE_S));
        }
    }

    #[test]
    fn a_heavier_base_raises_the_standing_foot_forces() {
        let (mut light, robot) = standing(&nominal());
        let heavy_draw = RobotRandomization {
            base_mass_offset_kg: 3.0,
            ..nominal()
        };
        let (mut heavy, _) = standing(&heavy_draw);
        let light_load: f32 = standing_foot_load_n(&mut light, &robot).iter().sum();
        let heavy_load: f32 = standing_foot_load_n(&mut heavy, &robot).iter().sum();
        let expected = 3.0 * GRAVITY_M_S2;
        assert!(
            (heavy_load - light_load - expected).abs() < 0.15 * expected,
            "{light_load} N → {heavy_load} N"
        );
    }

    #[test]
    fn heavier_links_raise_the_standing_foot_forces() {
        let (mut nominal_world, robot) = standing(&nominal());
        let (mut heavy, _) = standing(&RobotRandomization {
            link_mass_scale: [1.2; NUM_JOINTS],
            ..nominal()
        });
        let legs_kg: f32 = robot.joints().map(|j| j.link.mass_kg).sum();
        let before: f32 = standing_foot_load_n(&mut nominal_world, &robot)
            .iter()
            .sum();
        let after: f32 = standing_foot_load_n(&mut heavy, &robot).iter().sum();
        let expected = 0.2 * legs_kg * GRAVITY_M_S2;
        assert!(
            (after - before - expected).abs() < 0.25 * expected,
            "{before} N → {after} N, expected +{expected}"
        );
    }

    #[test]
    fn a_forward_base_com_loads_the_front_feet() {
        let (mut centred, robot) = standing(&nominal());
        let (mut forward, _) = standing(&RobotRandomization {
            base_com_offset_m: [0.01, 0.0, 0.0],
            ..nominal()
        });
        let front = |load: [f32; 4]| load[0] + load[1];
        let before = front(standing_foot_load_n(&mut centred, &robot));
        let after = front(standing_foot_load_n(&mut forward, &robot));
        assert!(after > before + 0.5, "front feet {before} N → {after} N");
        let com = forward.body_mass_properties(0).expect("base").local_com;
        assert!((com.x - robot.base.com_m[0] - 0.01).abs() < 1e-6);
    }

    #[test]
    fn link_com_and_inertia_reach_the_rigid_bodies() {
        let mut draw = nominal();
        draw.link_com_offset_m[4] = [0.005, -0.005, 0.002];
        draw.link_inertia_scale[4] = 1.2;
        draw.link_mass_scale[4] = 0.8;
        let (world, robot) = standing(&draw);
        let link = &robot.joints().nth(4).expect("FL thigh").link;
        let properties = world.body_mass_properties(5).expect("FL thigh body");
        assert!((properties.mass() - 0.8 * link.mass_kg).abs() < 1e-5);
        let com = properties.local_com.to_array();
        for (axis, value) in com.iter().enumerate() {
            let expected = link.com_m[axis] + draw.link_com_offset_m[4][axis];
            assert!((value - expected).abs() < 1e-6);
        }
        let inertia = properties.reconstruct_inertia_matrix();
        let [ixx, iyy, izz, ..] = link.inertia_kg_m2;
        let diagonal = [inertia.x_axis.x, inertia.y_axis.y, inertia.z_axis.z];
        for (value, nominal) in diagonal.iter().zip([ixx, iyy, izz]) {
            assert!((value - 1.2 * nominal).abs() < 1e-4 * nominal.max(1e-6) + 1e-9);
        }
    }

    #[test]
    fn friction_armature_and_gains_reach_the_world() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let draw = RobotRandomization::sample(&mut rng);
        let (world, _) = standing(&draw);
        let (friction, armature) = world.joint_friction_and_armature();
        assert_eq!(friction, draw.joint_friction_n_m);
        assert_eq!(armature, draw.joint_armature_kg_m2);
        let gains = world.pd_gains();
        for i in 0..NUM_JOINTS {
            assert!((gains.kp_n_m_per_rad[i] - 20.0 * draw.kp_scale[i]).abs() < 1e-5);
            assert!((gains.kd_n_m_s_per_rad[i] - 0.5 * draw.kd_scale[i]).abs() < 1e-6);
        }
        let feet = world
            .physics()
            .colliders
            .iter()
            .filter(|(_, c)| c.friction() == draw.foot_friction)
            .count();
        assert_eq!(feet, 4, "the four feet carry the sampled friction");
    }

    #[test]
    fn low_foot_friction_lets_pushed_feet_slide_further() {
        let slide = |friction: f32| {
            let (mut world, robot) = standing(&RobotRandomization {
                foot_friction: friction,
                ..nominal()
            });
            let pose = robot.default_joint_pos_rad();
            for _ in 0..25 {
                world.step(&pose);
            }
            let feet_x = |world: &Go2World| -> f32 {
                world
                    .foot_positions_world_m()
                    .iter()
                    .map(|f| f[0])
                    .sum::<f32>()
                    / 4.0
            };
            let before = feet_x(&world);
            // 90 N against a 15 kg robot: above μ·m·g at μ = 0.4, below it at μ = 1.
            world.set_external_force([90.0, 0.0, 0.0], [0.0; 3]);
            for _ in 0..25 {
                world.step(&pose);
            }
            feet_x(&world) - before
        };
        let (grippy, slippery) = (slide(1.0), slide(0.4));
        assert!(
            slippery > grippy + 0.01,
            "μ 1.0: {grippy} m, μ 0.4: {slippery} m"
        );
    }

    #[test]
    fn observation_delay_interpolates_the_measured_part_only() {
        let current = [1.0; PROPRIO_DIM];
        let previous = [0.0; PROPRIO_DIM];
        let mut out = [0.0; PROPRIO_DIM];
        delay_observation(&current, &previous, 0.01, &mut out);
        assert!(out[..30].iter().all(|v| (*v - 0.5).abs() < 1e-6));
        assert!(out[30..].iter().all(|v| *v == 1.0));
        delay_observation(&current, &previous, 0.02, &mut out);
        assert!(out[..30].iter().all(|v| *v == 0.0));
        delay_observation(&current, &previous, 0.0, &mut out);
        assert_eq!(out, current);
    }

    #[test]
    fn pushes_come_on_schedule_and_reach_the_state() {
        let config = SimConfig {
            push_interval_s: 0.2,
            push_duration_s: 0.04,
            push_max_force_n: 30.0,
            ..SimConfig::default()
        };
        let (mut world, robot) = standing(&nominal());
        let mut schedule = PushSchedule::new(&config);
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        schedule.reset(&mut rng);
        let pose = robot.default_joint_pos_rad();
        let mut pushed_steps = 0;
        for _ in 0..50 {
            schedule.advance(&mut world, &mut rng);
            world.step(&pose);
            let state = world.state();
            if state.external_force_world_n != [0.0; 3] {
                pushed_steps += 1;
                let [fx, fy, fz] = state.external_force_world_n;
                assert!(fx.abs() <= 30.0 && fy.abs() <= 30.0 && fz.abs() <= 10.0);
                let [px, py, pz] = state.external_force_point_base_m;
                assert!(px.abs() <= 0.15 && py.abs() <= 0.04 && pz.abs() <= 0.05);
            }
        }
        // 1 s = 5 intervals of 10 steps, 2 steps pushed each.
        assert!(
            (8..=10).contains(&pushed_steps),
            "{pushed_steps} pushed steps"
        );
    }
}
