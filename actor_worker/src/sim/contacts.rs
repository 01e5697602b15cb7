//! Contact bookkeeping of a [`super::Go2World`]: which robot part each collider belongs to
//! (encoded in its `user_data`), and the per-part impulse sums and touch flags over one policy
//! step that become [`RobotState`]'s contact forces, collision states and leg contacts.

use super::description::BodyPart;
use super::state::{RobotState, BODY_PARTS, LEG_PARTS};
use common::layout::{NUM_LEGS, PHYSICS_DT_S, POLICY_DT_S};
use rapier3d::prelude::*;

/// A contact whose force exceeds this (N) sets its part's contact flag (legged_gym uses 0.1 N
/// on net contact forces). Speculative contacts that carry no force never count.
pub const CONTACT_FORCE_THRESHOLD_N: f32 = 0.1;

/// Where a contact on a robot collider is booked (encoded in the collider's `user_data`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum ContactSlot {
    Head,
    Trunk,
    Hip(usize),
    Thigh(usize),
    Calf(usize),
    Foot(usize),
}

impl ContactSlot {
    /// Number of slots: head, trunk, then 4 × hip, thigh, calf, foot.
    const COUNT: usize = 2 + 4 * NUM_LEGS;

    fn index(self) -> usize {
        match self {
            ContactSlot::Head => 0,
            ContactSlot::Trunk => 1,
            ContactSlot::Hip(leg) => 2 + leg,
            ContactSlot::Thigh(leg) => 2 + NUM_LEGS + leg,
            ContactSlot::Calf(leg) => 2 + 2 * NUM_LEGS + leg,
            ContactSlot::Foot(leg) => 2 + 3 * NUM_LEGS + leg,
        }
    }

    /// The slot of a collider of `part` on leg `leg` (`None`: the base).
    pub(super) fn new(part: BodyPart, leg: Option<usize>) -> Self {
        match (part, leg) {
            (BodyPart::Head, _) => ContactSlot::Head,
            (BodyPart::Trunk, _) | (_, None) => ContactSlot::Trunk,
            (BodyPart::Hip, Some(leg)) => ContactSlot::Hip(leg),
            (BodyPart::Thigh, Some(leg)) => ContactSlot::Thigh(leg),
            (BodyPart::Calf, Some(leg)) => ContactSlot::Calf(leg),
            (BodyPart::Foot, Some(leg)) => ContactSlot::Foot(leg),
        }
    }

    /// `user_data` of a robot collider: slot index + 1 (terrain colliders keep 0).
    pub(super) fn user_data(self) -> u128 {
        self.index() as u128 + 1
    }

    /// Decodes a collider's `user_data` into its contact slot (terrain colliders have none).
    pub(super) fn of_collider(user_data: u128) -> Option<Self> {
        let index = usize::try_from(user_data).ok()?.checked_sub(1)?;
        let slot = match index {
            0 => ContactSlot::Head,
            1 => ContactSlot::Trunk,
            i if i < 2 + NUM_LEGS => ContactSlot::Hip(i - 2),
            i if i < 2 + 2 * NUM_LEGS => ContactSlot::Thigh(i - 2 - NUM_LEGS),
            i if i < 2 + 3 * NUM_LEGS => ContactSlot::Calf(i - 2 - 2 * NUM_LEGS),
            i if i < Self::COUNT => ContactSlot::Foot(i - 2 - 3 * NUM_LEGS),
            _ => return None,
        };
        Some(slot)
    }
}

/// Contact impulses on the robot's parts summed over the substeps of one policy step, and
/// whether each part's force exceeded [`CONTACT_FORCE_THRESHOLD_N`] in any of them.
#[derive(Debug, Clone)]
pub(super) struct ContactSums {
    /// Impulse per slot (N·s, world frame, on the robot part).
    impulse: [Vector; ContactSlot::COUNT],
    /// Whether the slot's force exceeded the threshold in any substep.
    touched: [bool; ContactSlot::COUNT],
}

impl ContactSums {
    /// Empty sums.
    pub(super) fn new() -> Self {
        Self {
            impulse: [Vector::ZERO; ContactSlot::COUNT],
            touched: [false; ContactSlot::COUNT],
        }
    }

    /// Starts a new policy step.
    pub(super) fn clear(&mut self) {
        *self = Self::new();
    }

    /// Adds the last substep's contact impulses on robot colliders.
    pub(super) fn accumulate(&mut self, physics: &PhysicsWorld) {
        let threshold_impulse = CONTACT_FORCE_THRESHOLD_N * PHYSICS_DT_S;
        let colliders = &physics.colliders;
        for pair in physics.narrow_phase.contact_pairs() {
            let (Some(c1), Some(c2)) =
                (colliders.get(pair.collider1), colliders.get(pair.collider2))
            else {
                continue;
            };
            // Impulse on collider 1 (sign convention checked by the standing-weight test).
            let mut impulse_on_1 = Vector::ZERO;
            for manifold in pair.solver_manifolds() {
                for point in &manifold.points {
                    let data = &point.data;
                    let last = data.warmstart_tangent_impulse;
                    let total = data.tangent_impulse;
                    let last_norm = last.norm();
                    let friction = if last_norm > 0.0 {
                        data.warmstart_tangent_world * (total.norm() / last_norm)
                    } else {
                        Vector::ZERO
                    };
                    impulse_on_1 += friction - manifold.data.normal * data.impulse;
                }
            }
            if impulse_on_1 == Vector::ZERO {
                continue;
            }
            let touched = impulse_on_1.length() > threshold_impulse;
            for (collider, impulse) in [(c1, impulse_on_1), (c2, -impulse_on_1)] {
                if let Some(slot) = ContactSlot::of_collider(collider.user_data) {
                    self.impulse[slot.index()] += impulse;
                    self.touched[slot.index()] |= touched;
                }
            }
        }
    }

    /// Writes the step's mean contact forces (impulse over the policy dt), the leg parts'
    /// contact flags and the body parts' collision states into `state`.
    pub(super) fn write_into(&self, state: &mut RobotState) {
        let force = |slot: ContactSlot| (self.impulse[slot.index()] / POLICY_DT_S).to_array();
        let touched = |slot: ContactSlot| self.touched[slot.index()];
        for leg in 0..NUM_LEGS {
            state.foot_contact_force_world_n[leg] = force(ContactSlot::Foot(leg));
            let parts = [
                ContactSlot::Foot(leg),
                ContactSlot::Thigh(leg),
                ContactSlot::Calf(leg),
            ];
            let flags: [bool; LEG_PARTS] = parts.map(touched);
            state.leg_part_contacts[leg] = flags;
        }
        let body_slots: [ContactSlot; BODY_PARTS] = [
            ContactSlot::Head,
            ContactSlot::Trunk,
            ContactSlot::Hip(0),
            ContactSlot::Hip(1),
            ContactSlot::Hip(2),
            ContactSlot::Hip(3),
        ];
        state.body_contact_force_world_n = body_slots.map(force);
        state.body_collisions = body_slots.map(touched);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_slot_round_trips_through_user_data_and_terrain_has_none() {
        let mut slots = vec![ContactSlot::Head, ContactSlot::Trunk];
        for leg in 0..NUM_LEGS {
            slots.extend([
                ContactSlot::Hip(leg),
                ContactSlot::Thigh(leg),
                ContactSlot::Calf(leg),
                ContactSlot::Foot(leg),
            ]);
        }
        let mut indices: Vec<usize> = slots.iter().map(|slot| slot.index()).collect();
        indices.sort_unstable();
        assert_eq!(indices, (0..ContactSlot::COUNT).collect::<Vec<_>>());
        for slot in slots {
            assert_eq!(ContactSlot::of_collider(slot.user_data()), Some(slot));
        }
        assert_eq!(ContactSlot::of_collider(0), None);
        assert_eq!(
            ContactSlot::of_collider(ContactSlot::COUNT as u128 + 1),
            None
        );
    }
}
