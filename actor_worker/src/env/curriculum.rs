//! The terrain curriculum (legged_gym's `_update_terrain_curriculum`, paper §III-D): every
//! environment keeps a level on its terrain kind; at the end of each episode it moves up when
//! the robot crossed its course and down when it walked less than half of what it was asked.
//! [`common::curriculum`] maps the curriculum's other parts: the level → difficulty scale,
//! the level counts on the wire, the learner's run-wide copy, the regularization curriculum.

use super::slot::{EnvSlot, Shared};
use crate::terrain::{TerrainKind, Traversal};
use common::layout::POLICY_DT_S;
use rand::Rng;

/// What an episode's walk did to its level.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LevelChange {
    /// Crossed the course: one level harder (past the last level: a random level).
    Promoted,
    /// Walked too little: one level easier (not below 0).
    Demoted,
    /// Neither.
    Kept,
}

/// The rule: `walked_m` is the base's displacement along the course direction over the
/// episode, `course_length_m` the distance that crosses the obstacle, `commanded_m` the
/// commanded speed × the maximum episode length (legged_gym's measure, so falling early
/// counts as walking little).
///
/// Promote when `walked_m ≥ course_length_m`. Demote when not promoted and `walked_m` is below
/// half of min(`commanded_m`, `course_length_m`): legged_gym demotes below half the commanded
/// distance on 8 m tiles; our courses end 2–3 m from the spawn point, so the commanded
/// distance is capped at the course. A zero command never demotes. With `demote_fall`
/// (`sim.curriculum_demote_on_fall` and an episode that ended by falling), not crossing
/// demotes however far the robot got.
pub fn level_change(
    walked_m: f32,
    course_length_m: f32,
    commanded_m: f32,
    demote_fall: bool,
) -> LevelChange {
    if walked_m >= course_length_m {
        LevelChange::Promoted
    } else if demote_fall || walked_m < 0.5 * commanded_m.min(course_length_m) {
        LevelChange::Demoted
    } else {
        LevelChange::Kept
    }
}

/// The next level of `num_levels` after `change`. Like legged_gym, a robot promoted past
/// the hardest level goes to a uniformly random level, so that solved terrains keep being
/// sampled without the batch piling up at the top.
pub fn next_level(
    level: usize,
    num_levels: usize,
    change: LevelChange,
    rng: &mut impl Rng,
) -> usize {
    match change {
        LevelChange::Promoted if level + 1 >= num_levels => rng.random_range(0..num_levels.max(1)),
        LevelChange::Promoted => level + 1,
        LevelChange::Demoted => level.saturating_sub(1),
        LevelChange::Kept => level,
    }
}

/// The key of a terrain kind's curriculum counts: its name, or `"<kind>/<traversal>"` with
/// `sim.curriculum_per_traversal`.
pub fn curriculum_key(kind: TerrainKind, traversal: Option<Traversal>) -> String {
    match traversal {
        Some(traversal) => format!("{}/{}", kind.name(), traversal.name()),
        None => kind.name().to_owned(),
    }
}

/// The curriculum step at the end of an episode (crawl mix only) in which the base moved
/// `walked_m` along the course (`fell`: it ended by a fall, not the time limit): the level
/// the next course is built at; returns the verdict.
/// The commanded distance is the commanded speed × the time the episode was given. No
/// verdict (`None`) off the crawl mix, on pinned courses and while the curriculum is paused.
pub(super) fn update_curriculum(
    slot: &mut EnvSlot,
    shared: &Shared,
    walked_m: f32,
    fell: bool,
) -> Option<LevelChange> {
    if !shared.crawl || slot.pinned.is_some() || slot.curriculum_paused_steps > 0 {
        return None;
    }
    let given_s = slot.episode_limit_steps as f32 * POLICY_DT_S;
    let commanded_m = slot.course_speed_m_s * given_s;
    let demote_fall = fell && shared.sim.curriculum_demote_on_fall;
    let change = level_change(walked_m, slot.course.length_m, commanded_m, demote_fall);
    slot.level = next_level(
        slot.level,
        shared.sim.total_curriculum_levels(),
        change,
        &mut slot.rng,
    );
    Some(change)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn crossing_promotes_and_stalling_demotes() {
        // A 2.5 m course, commanded 0.5 m/s for 20 s (10 m).
        assert_eq!(level_change(2.6, 2.5, 10.0, false), LevelChange::Promoted);
        assert_eq!(level_change(1.0, 2.5, 10.0, false), LevelChange::Demoted);
        assert_eq!(level_change(1.3, 2.5, 10.0, false), LevelChange::Kept);
        assert_eq!(level_change(-0.5, 2.5, 10.0, false), LevelChange::Demoted);
        // Standing still under a zero command keeps the level; a slow command asks less.
        assert_eq!(level_change(0.0, 2.5, 0.0, false), LevelChange::Kept);
        assert_eq!(level_change(1.1, 2.5, 2.0, false), LevelChange::Kept);
        assert_eq!(level_change(0.6, 2.5, 1.0, false), LevelChange::Kept);
    }

    #[test]
    fn a_fall_before_the_exit_demotes_only_when_asked() {
        // Fell 1.3 m into a 2.5 m course: kept by the distance rule, demoted on request.
        assert_eq!(level_change(1.3, 2.5, 10.0, false), LevelChange::Kept);
        assert_eq!(level_change(1.3, 2.5, 10.0, true), LevelChange::Demoted);
        // A fall past the exit still counts as crossing.
        assert_eq!(level_change(2.6, 2.5, 10.0, true), LevelChange::Promoted);
    }

    #[test]
    fn levels_move_by_one_and_wrap_randomly_past_the_top() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(next_level(3, 10, LevelChange::Promoted, &mut rng), 4);
        assert_eq!(next_level(3, 10, LevelChange::Demoted, &mut rng), 2);
        assert_eq!(next_level(0, 10, LevelChange::Demoted, &mut rng), 0);
        assert_eq!(next_level(5, 10, LevelChange::Kept, &mut rng), 5);
        let tops: Vec<usize> = (0..200)
            .map(|_| next_level(9, 10, LevelChange::Promoted, &mut rng))
            .collect();
        assert!(tops.iter().all(|l| *l < 10));
        assert!(tops.iter().any(|l| *l < 5) && tops.iter().any(|l| *l >= 5));
    }
}
