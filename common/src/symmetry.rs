//! Left–right mirror symmetry of the Go2 about its sagittal (x–z) plane, on every vector of
//! [`crate::layout`] (issue 16, SPEC §9; Mittal et al., "Symmetry considerations for
//! learning task symmetric robot policies", ICRA 2024, as in rsl_rl's symmetry module).
//!
//! Mirroring the world through the plane y = 0 maps a state of the robot to another state
//! the same physics allows: the right legs become the left ones (FR ↔ FL, RR ↔ RL), every
//! polar vector flips its y component (v_y, projected gravity y, forces, points), every
//! axial vector flips x and z (ω_x, ω_z), and hip abduction angles change sign (the Go2's
//! default hip angles are ±0.1 rad, so offsets from the default flip too). The polar scans'
//! azimuth β goes to −β. Each vector's mirror is a signed permutation, `out[i] = sign[i] ×
//! in[source[i]]`, and mirroring twice gives the input back (tested). That the tables agree
//! with the physics is tested in `actor_worker` by simulating a state and its mirror.

use crate::layout::{
    COLLISION_DIM, COMMAND_DIM, ESTIMATE_COLLISION_LOGITS, ESTIMATE_DIM, ESTIMATE_VELOCITY,
    HISTORY_LEN, NUM_JOINTS, NUM_LEGS, PRIVILEGED_DIM, PRIVILEGED_SEGMENTS, PROPRIO_DIM,
    PROPRIO_SEGMENTS, SCAN_AZIMUTH_STEPS, SCAN_HALF_DIM, SCAN_POLAR_STEPS,
};

/// `out[i] = sign[i] × in[source[i]]` over rows of `len()` values.
#[derive(Debug, Clone, PartialEq)]
pub struct SignedPermutation {
    source: Vec<usize>,
    sign: Vec<f32>,
}

impl SignedPermutation {
    fn identity(len: usize) -> Self {
        Self {
            source: (0..len).collect(),
            sign: vec![1.0; len],
        }
    }

    /// Values per row.
    pub fn len(&self) -> usize {
        self.source.len()
    }

    /// Whether rows are empty.
    pub fn is_empty(&self) -> bool {
        self.source.is_empty()
    }

    /// The source index and sign of output `index`.
    pub fn entry(&self, index: usize) -> (usize, f32) {
        (self.source[index], self.sign[index])
    }

    /// Sets `out[start + k] = sign × in[start + from[k]]` for a block.
    fn block(&mut self, start: usize, from: &[usize], sign: &[f32]) {
        for (k, (&f, &s)) in from.iter().zip(sign).enumerate() {
            self.source[start + k] = start + f;
            self.sign[start + k] = s;
        }
    }

    /// This mirror applied to every row of `input` into `output` (both `rows × len()`).
    ///
    /// # Panics
    /// If the lengths are not whole rows of equal count (a programming error).
    pub fn apply_rows(&self, input: &[f32], output: &mut [f32]) {
        let width = self.len();
        assert_eq!(input.len(), output.len(), "mirror input and output lengths");
        assert_eq!(input.len() % width.max(1), 0, "mirror rows");
        for (row_in, row_out) in input
            .chunks_exact(width)
            .zip(output.chunks_exact_mut(width))
        {
            for ((out, &source), &sign) in row_out.iter_mut().zip(&self.source).zip(&self.sign) {
                *out = sign * row_in[source];
            }
        }
    }

    /// Every row of `input` mirrored, as a new vector.
    pub fn mirrored_rows(&self, input: &[f32]) -> Vec<f32> {
        let mut output = vec![0.0; input.len()];
        self.apply_rows(input, &mut output);
        output
    }

    /// Mirrors, in place, each row of `data` (rows of `len()` values) whose `flags` entry is
    /// set; `scratch` holds one row.
    ///
    /// # Panics
    /// If `data` is not one row per flag (a programming error).
    pub fn mirror_rows_where(&self, data: &mut [f32], flags: &[bool], scratch: &mut Vec<f32>) {
        let width = self.len();
        assert_eq!(data.len(), flags.len() * width, "one row per flag");
        for (row, _) in data
            .chunks_exact_mut(width.max(1))
            .zip(flags)
            .filter(|(_, &flag)| flag)
        {
            scratch.clear();
            scratch.extend_from_slice(row);
            for ((out, &source), &sign) in row.iter_mut().zip(&self.source).zip(&self.sign) {
                *out = sign * scratch[source];
            }
        }
    }

    /// `self` repeated `times` over consecutive blocks (a history of frames).
    fn repeated(&self, times: usize) -> Self {
        let width = self.len();
        let mut out = Self::identity(width * times);
        for t in 0..times {
            for i in 0..width {
                out.source[t * width + i] = t * width + self.source[i];
                out.sign[t * width + i] = self.sign[i];
            }
        }
        out
    }
}

/// The leg each leg mirrors to, in Unitree order FR, FL, RR, RL.
pub const MIRROR_LEG: [usize; NUM_LEGS] = [1, 0, 3, 2];

/// Joint vectors (positions, offsets, velocities, actions, targets): legs swapped, hip
/// abduction negated.
pub fn joint_mirror() -> SignedPermutation {
    let mut mirror = SignedPermutation::identity(NUM_JOINTS);
    for (leg, &other) in MIRROR_LEG.iter().enumerate() {
        for joint in 0..3 {
            let index = leg * 3 + joint;
            mirror.source[index] = other * 3 + joint;
            mirror.sign[index] = if joint == 0 { -1.0 } else { 1.0 };
        }
    }
    mirror
}

const POLAR: [f32; 3] = [1.0, -1.0, 1.0];
const AXIAL: [f32; 3] = [-1.0, 1.0, -1.0];
const SAME: [usize; 3] = [0, 1, 2];

/// o_p: ω axial, gravity polar, joint offsets, joint velocities and last action as joints.
pub fn proprio_mirror() -> SignedPermutation {
    let mut mirror = SignedPermutation::identity(PROPRIO_DIM);
    mirror.block(PROPRIO_SEGMENTS[0].start, &SAME, &AXIAL);
    mirror.block(PROPRIO_SEGMENTS[1].start, &SAME, &POLAR);
    let joints = joint_mirror();
    for segment in &PROPRIO_SEGMENTS[2..] {
        mirror.block(segment.start, &joints.source, &joints.sign);
    }
    mirror
}

/// o_H: every frame as o_p.
pub fn history_mirror() -> SignedPermutation {
    proprio_mirror().repeated(HISTORY_LEN)
}

/// The command (v_x, v_y, ω_z).
pub fn command_mirror() -> SignedPermutation {
    let mut mirror = SignedPermutation::identity(COMMAND_DIM);
    mirror.block(0, &SAME, &[1.0, -1.0, -1.0]);
    mirror
}

/// Collision states: head and base stay, the hips swap sides.
pub fn collision_mirror() -> SignedPermutation {
    let mut mirror = SignedPermutation::identity(COLLISION_DIM);
    let from: Vec<usize> = [0, 1]
        .into_iter()
        .chain(MIRROR_LEG.iter().map(|&leg| 2 + leg))
        .collect();
    mirror.block(0, &from, &[1.0; COLLISION_DIM]);
    mirror
}

/// The privileged state: velocity polar, collision states, height, per-foot contact forces
/// (legs swapped, polar), external force (polar) and its point (polar).
pub fn privileged_mirror() -> SignedPermutation {
    let mut mirror = SignedPermutation::identity(PRIVILEGED_DIM);
    mirror.block(PRIVILEGED_SEGMENTS[0].start, &SAME, &POLAR);
    let collisions = collision_mirror();
    mirror.block(
        PRIVILEGED_SEGMENTS[1].start,
        &collisions.source,
        &collisions.sign,
    );
    let feet = PRIVILEGED_SEGMENTS[3].start;
    for (leg, &other) in MIRROR_LEG.iter().enumerate() {
        let from: Vec<usize> = (0..3).map(|k| other * 3 + k).collect();
        let start = feet + leg * 3;
        for (k, (&f, &s)) in from.iter().zip(&POLAR).enumerate() {
            mirror.source[start + k] = feet + f;
            mirror.sign[start + k] = s;
        }
    }
    mirror.block(PRIVILEGED_SEGMENTS[4].start, &SAME, &POLAR);
    mirror.block(PRIVILEGED_SEGMENTS[5].start, &SAME, &POLAR);
    mirror
}

/// One half of the polar scan: azimuth index k (β = 15°·k) goes to (24 − k) mod 24, the
/// polar angle stays; ranges keep their sign.
pub fn scan_mirror() -> SignedPermutation {
    let mut mirror = SignedPermutation::identity(SCAN_HALF_DIM);
    for polar in 0..SCAN_POLAR_STEPS {
        for azimuth in 0..SCAN_AZIMUTH_STEPS {
            let from = (SCAN_AZIMUTH_STEPS - azimuth) % SCAN_AZIMUTH_STEPS;
            mirror.source[polar * SCAN_AZIMUTH_STEPS + azimuth] = polar * SCAN_AZIMUTH_STEPS + from;
        }
    }
    mirror
}

/// The estimator's output: v̂ polar, the collision logits as the collision states, ẑ
/// unchanged. ẑ is a learned feature with no known mirror: a canonicalized policy
/// (`network.mirror_canonicalization`) returns it in the frame the networks saw.
pub fn estimate_mirror() -> SignedPermutation {
    let mut mirror = SignedPermutation::identity(ESTIMATE_DIM);
    mirror.block(ESTIMATE_VELOCITY.start, &SAME, &POLAR);
    let collisions = collision_mirror();
    mirror.block(
        ESTIMATE_COLLISION_LOGITS.start,
        &collisions.source,
        &collisions.sign,
    );
    mirror
}

/// Whether a (scaled or physical) command row `(v_x, v_y, ω_z)` points to the robot's right
/// (v_y < 0): the half a canonicalized policy (`network.mirror_canonicalization`) mirrors
/// into the left one. Forward, backward and zero commands (v_y = 0) stay as they are, so on
/// the crawl courses only right-side-first traversals are mirrored. A command crossing
/// v_y = 0 switches between the networks and their mirror image; the step is the networks'
/// asymmetry at v_y = 0.
///
/// # Panics
/// If `command` is shorter than [`COMMAND_DIM`] (a programming error).
pub fn is_right_half(command: &[f32]) -> bool {
    assert!(command.len() >= COMMAND_DIM, "command row");
    command[1] < 0.0
}

/// Every mirror the learner's data augmentation needs, built once.
#[derive(Debug, Clone, PartialEq)]
pub struct Mirror {
    /// o_p (42).
    pub proprio: SignedPermutation,
    /// o_H (210).
    pub history: SignedPermutation,
    /// Command (3).
    pub command: SignedPermutation,
    /// Privileged state (28).
    pub privileged: SignedPermutation,
    /// Actions (12).
    pub actions: SignedPermutation,
    /// One polar scan half (720).
    pub scan: SignedPermutation,
    /// The estimator's output (29), ẑ unchanged ([`estimate_mirror`]).
    pub estimate: SignedPermutation,
}

impl Mirror {
    /// The Go2's mirror tables.
    pub fn go2() -> Self {
        Self {
            proprio: proprio_mirror(),
            history: history_mirror(),
            command: command_mirror(),
            privileged: privileged_mirror(),
            actions: joint_mirror(),
            scan: scan_mirror(),
            estimate: estimate_mirror(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all() -> Vec<(&'static str, SignedPermutation)> {
        let m = Mirror::go2();
        vec![
            ("proprio", m.proprio),
            ("history", m.history),
            ("command", m.command),
            ("privileged", m.privileged),
            ("actions", m.actions),
            ("scan", m.scan),
            ("estimate", m.estimate),
            ("collision", collision_mirror()),
        ]
    }

    #[test]
    fn every_mirror_is_a_signed_permutation_and_an_involution() {
        for (name, mirror) in all() {
            let n = mirror.len();
            let mut seen = vec![false; n];
            for i in 0..n {
                let (source, sign) = mirror.entry(i);
                assert!(source < n && !seen[source], "{name}: {i} ← {source}");
                seen[source] = true;
                assert!(sign == 1.0 || sign == -1.0, "{name}: sign {sign}");
            }
            let input: Vec<f32> = (0..3 * n).map(|i| i as f32 * 0.37 - 5.0).collect();
            let twice = mirror.mirrored_rows(&mirror.mirrored_rows(&input));
            assert_eq!(twice, input, "{name} mirrored twice");
            // Not the identity: each mirror changes something.
            assert_ne!(mirror.mirrored_rows(&input), input, "{name}");
        }
    }

    #[test]
    fn mirrors_say_what_the_layout_means() {
        let joints = joint_mirror();
        // FR hip ← −FL hip, FR thigh ← FL thigh, RL calf ← RR calf.
        assert_eq!(joints.entry(0), (3, -1.0));
        assert_eq!(joints.entry(1), (4, 1.0));
        assert_eq!(joints.entry(11), (8, 1.0));
        let command = command_mirror().mirrored_rows(&[0.5, 0.2, -0.3]);
        assert_eq!(command, vec![0.5, -0.2, 0.3]);
        let collisions = collision_mirror().mirrored_rows(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
        assert_eq!(collisions, vec![1.0, 2.0, 4.0, 3.0, 6.0, 5.0]);
        // A ray 90° to the left reads what the ray 90° to the right read.
        let scan = scan_mirror();
        assert_eq!(scan.entry(6), (18, 1.0));
        assert_eq!(scan.entry(SCAN_AZIMUTH_STEPS), (SCAN_AZIMUTH_STEPS, 1.0));
        let proprio =
            proprio_mirror().mirrored_rows(&(0..42).map(|i| i as f32).collect::<Vec<_>>());
        assert_eq!(&proprio[..6], &[-0.0, 1.0, -2.0, 3.0, -4.0, 5.0]);
        // v̂_y flips, the hips' collision logits swap, ẑ stays.
        let estimate =
            estimate_mirror().mirrored_rows(&(0..29).map(|i| i as f32).collect::<Vec<_>>());
        assert_eq!(
            &estimate[..9],
            &[0.0, -1.0, 2.0, 3.0, 4.0, 6.0, 5.0, 8.0, 7.0]
        );
        assert_eq!(
            &estimate[9..],
            &(9..29).map(|i| i as f32).collect::<Vec<_>>()[..]
        );
    }

    #[test]
    fn only_commands_to_the_right_are_the_mirrored_half() {
        assert!(is_right_half(&[0.0, -0.5, 0.0]));
        assert!(is_right_half(&[0.3, -0.01, 0.4]));
        for left_or_along in [
            [0.0, 0.5, 0.0],
            [0.7, 0.0, -0.3],
            [-0.7, -0.0, 0.2],
            [0.0; 3],
        ] {
            assert!(!is_right_half(&left_or_along), "{left_or_along:?}");
        }
        // The mirror of a right-half command is in the left half.
        let mirrored = command_mirror().mirrored_rows(&[0.2, -0.4, 0.1]);
        assert!(!is_right_half(&mirrored));
    }
}
