//! Rollout storage: what the workers send for one iteration, as the learner trains on it.
//!
//! Arrays are step-major `[num_steps × num_envs, width]`: row `step × num_envs + env`. Values
//! are not stored: the learner evaluates its own critic on the batch (the workers do not run
//! the critic), and the critic also needs the observation after the last step of each env
//! ([`BootstrapObservation`]).

use crate::gae::RolloutShape;
use common::layout::{COMMAND_DIM, HISTORY_DIM, NUM_JOINTS, PRIVILEGED_DIM, PROPRIO_DIM};
use common::nn::POLAR_SCAN_DIMS;
use common::symmetry::{is_right_half, Mirror};

/// A malformed batch.
#[derive(Debug, thiserror::Error, PartialEq, Eq)]
pub enum BatchError {
    /// An array has the wrong length for the batch shape.
    #[error("rollout field `{field}` has {found} values, expected {expected}")]
    WrongLength {
        /// Field name.
        field: &'static str,
        /// Expected length.
        expected: usize,
        /// Found length.
        found: usize,
    },
    /// Batches of different step counts cannot be concatenated.
    #[error("cannot concatenate rollouts of {0} and {1} steps")]
    StepMismatch(usize, usize),
    /// Batches of different privileged views cannot be concatenated.
    #[error(
        "cannot concatenate rollouts of {0:?} and {1:?} privileged-view values (ground, space)"
    )]
    ScanDimsMismatch((usize, usize), (usize, usize)),
    /// Only the polar point cloud has a mirror image here.
    #[error(
        "the mirror image needs the polar point cloud (720 + 720 values); this batch holds \
         {0:?} (ground, space)"
    )]
    NoMirrorImage((usize, usize)),
    /// The batch is empty or too small for the minibatch count.
    #[error("a batch of {samples} samples cannot be split into {minibatches} minibatches")]
    TooSmall {
        /// Samples in the batch.
        samples: usize,
        /// Minibatches asked for.
        minibatches: usize,
    },
    /// A value is NaN or infinite.
    #[error("rollout field `{0}` holds a non-finite value")]
    NonFinite(&'static str),
}

/// The critic's observation of the state after the last step, per env (for V(s_T)).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct BootstrapObservation {
    /// o_p `[num_envs, 42]`.
    pub proprio: Vec<f32>,
    /// Privileged state, physical units `[num_envs, 28]`.
    pub privileged: Vec<f32>,
    /// Ground half of the privileged view `[num_envs, ground]` (`RolloutBatch::scan_dims`).
    pub ground_scan: Vec<f32>,
    /// Space half of the privileged view `[num_envs, space]`.
    pub space_scan: Vec<f32>,
    /// Command, scaled `[num_envs, 3]`.
    pub command: Vec<f32>,
}

/// One iteration's transitions of `num_envs` environments over `num_steps` steps.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RolloutBatch {
    /// Environments.
    pub num_envs: usize,
    /// Steps per environment.
    pub num_steps: usize,
    /// Values per row of the privileged view's two halves, (ground, space): the run's
    /// `sim.privileged_view` (`common::config::PrivilegedView::half_dims`), 720 + 720 for
    /// PPL's polar point cloud.
    pub scan_dims: (usize, usize),
    /// o_H, the last five o_p frames oldest first `[T·N, 210]`.
    pub history: Vec<f32>,
    /// o_p, the newest frame `[T·N, 42]`.
    pub proprio: Vec<f32>,
    /// Command, scaled (common::layout::COMMAND_SEGMENTS) `[T·N, 3]`.
    pub command: Vec<f32>,
    /// Privileged state in physical units (common::layout::PRIVILEGED_SEGMENTS) `[T·N, 28]`.
    pub privileged: Vec<f32>,
    /// Ground half of the privileged view `[T·N, ground]` (polar: ranges in m).
    pub ground_scan: Vec<f32>,
    /// Space half of the privileged view `[T·N, space]`.
    pub space_scan: Vec<f32>,
    /// Actions taken `[T·N, 12]`.
    pub actions: Vec<f32>,
    /// log π_old(a) of the actions taken `[T·N]`.
    pub action_log_probs: Vec<f32>,
    /// μ_old `[T·N, 12]`.
    pub action_means: Vec<f32>,
    /// σ_old `[T·N, 12]`.
    pub action_stds: Vec<f32>,
    /// Rewards (already scaled by dt) `[T·N]`.
    pub rewards: Vec<f32>,
    /// The episode ended after this step (termination or time-out) `[T·N]`.
    pub dones: Vec<bool>,
    /// The episode was cut by the time limit after this step `[T·N]`.
    pub timeouts: Vec<bool>,
    /// o_p at t + 1, the decoder's target (for a done step, the last frame before reset)
    /// `[T·N, 42]`.
    pub next_proprio: Vec<f32>,
    /// The critic's observation after the last step.
    pub bootstrap: BootstrapObservation,
}

impl RolloutBatch {
    /// A zero-filled batch of the given shape with PPL's polar scans (720 + 720).
    pub fn zeros(num_envs: usize, num_steps: usize) -> Self {
        Self::zeros_with_scan_dims(num_envs, num_steps, POLAR_SCAN_DIMS)
    }

    /// A zero-filled batch of the given shape and privileged-view widths, for the training
    /// loop to write into.
    pub fn zeros_with_scan_dims(
        num_envs: usize,
        num_steps: usize,
        scan_dims: (usize, usize),
    ) -> Self {
        let n = num_envs * num_steps;
        let (ground, space) = scan_dims;
        Self {
            num_envs,
            num_steps,
            scan_dims,
            history: vec![0.0; n * HISTORY_DIM],
            proprio: vec![0.0; n * PROPRIO_DIM],
            command: vec![0.0; n * COMMAND_DIM],
            privileged: vec![0.0; n * PRIVILEGED_DIM],
            ground_scan: vec![0.0; n * ground],
            space_scan: vec![0.0; n * space],
            actions: vec![0.0; n * NUM_JOINTS],
            action_log_probs: vec![0.0; n],
            action_means: vec![0.0; n * NUM_JOINTS],
            action_stds: vec![1.0; n * NUM_JOINTS],
            rewards: vec![0.0; n],
            dones: vec![false; n],
            timeouts: vec![false; n],
            next_proprio: vec![0.0; n * PROPRIO_DIM],
            bootstrap: BootstrapObservation {
                proprio: vec![0.0; num_envs * PROPRIO_DIM],
                privileged: vec![0.0; num_envs * PRIVILEGED_DIM],
                ground_scan: vec![0.0; num_envs * ground],
                space_scan: vec![0.0; num_envs * space],
                command: vec![0.0; num_envs * COMMAND_DIM],
            },
        }
    }

    /// Transitions in the batch (T·N).
    pub fn len(&self) -> usize {
        self.num_envs * self.num_steps
    }

    /// Whether the batch holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The rollout shape.
    pub fn shape(&self) -> RolloutShape {
        RolloutShape {
            num_envs: self.num_envs,
            num_steps: self.num_steps,
        }
    }

    fn float_fields(&self) -> [(&'static str, &[f32], usize); 16] {
        let n = self.len();
        let e = self.num_envs;
        let (ground, space) = self.scan_dims;
        [
            ("history", &self.history, n * HISTORY_DIM),
            ("proprio", &self.proprio, n * PROPRIO_DIM),
            ("command", &self.command, n * COMMAND_DIM),
            ("privileged", &self.privileged, n * PRIVILEGED_DIM),
            ("ground_scan", &self.ground_scan, n * ground),
            ("space_scan", &self.space_scan, n * space),
            ("actions", &self.actions, n * NUM_JOINTS),
            ("action_log_probs", &self.action_log_probs, n),
            ("action_means", &self.action_means, n * NUM_JOINTS),
            ("action_stds", &self.action_stds, n * NUM_JOINTS),
            ("rewards", &self.rewards, n),
            ("next_proprio", &self.next_proprio, n * PROPRIO_DIM),
            (
                "bootstrap.proprio",
                &self.bootstrap.proprio,
                e * PROPRIO_DIM,
            ),
            (
                "bootstrap.privileged",
                &self.bootstrap.privileged,
                e * PRIVILEGED_DIM,
            ),
            (
                "bootstrap.ground_scan",
                &self.bootstrap.ground_scan,
                e * ground,
            ),
            (
                "bootstrap.space_scan",
                &self.bootstrap.space_scan,
                e * space,
            ),
        ]
    }

    /// Checks every length and that every float is finite (σ_old also positive).
    ///
    /// # Errors
    /// [`BatchError::WrongLength`] or [`BatchError::NonFinite`] naming the field.
    pub fn validate(&self) -> Result<(), BatchError> {
        let n = self.len();
        let mut checks: Vec<(&'static str, &[f32], usize)> = self.float_fields().to_vec();
        checks.push((
            "bootstrap.command",
            &self.bootstrap.command,
            self.num_envs * COMMAND_DIM,
        ));
        for (field, values, expected) in checks {
            if values.len() != expected {
                return Err(BatchError::WrongLength {
                    field,
                    expected,
                    found: values.len(),
                });
            }
            if values.iter().any(|v| !v.is_finite()) {
                return Err(BatchError::NonFinite(field));
            }
        }
        for (field, flags) in [("dones", &self.dones), ("timeouts", &self.timeouts)] {
            if flags.len() != n {
                return Err(BatchError::WrongLength {
                    field,
                    expected: n,
                    found: flags.len(),
                });
            }
        }
        if self.action_stds.iter().any(|&s| s <= 0.0) {
            return Err(BatchError::NonFinite("action_stds"));
        }
        Ok(())
    }

    /// The mirror image of this batch: every trajectory reflected through the robot's
    /// sagittal plane ([`Mirror`]), a valid trajectory of the same symmetric task with the
    /// same rewards, dones and time-outs. The acting policy's μ is mirrored and its σ and
    /// log-probabilities carried over (a mirrored action under the mirrored Gaussian has
    /// the same density); the update recomputes π_old anyway
    /// ([`crate::ppo::PplTrainer::reference_policy`]).
    ///
    /// # Errors
    /// [`BatchError::NoMirrorImage`] for another view than the polar point cloud, whose
    /// mirror ([`Mirror`]'s scan permutation) is the only one written.
    pub fn mirrored(&self, mirror: &Mirror) -> Result<Self, BatchError> {
        if self.scan_dims != POLAR_SCAN_DIMS {
            return Err(BatchError::NoMirrorImage(self.scan_dims));
        }
        let mut image = self.clone();
        image.mirror_rows(mirror, &vec![true; self.len()], &vec![true; self.num_envs]);
        // The acting σ with the legs swapped (a row's mirror image draws it so).
        for (row_out, row_in) in image
            .action_stds
            .chunks_exact_mut(NUM_JOINTS)
            .zip(self.action_stds.chunks_exact(NUM_JOINTS))
        {
            for (j, value) in row_out.iter_mut().enumerate() {
                *value = row_in[mirror.actions.entry(j).0];
            }
        }
        Ok(image)
    }

    /// This batch in a canonicalized policy's frame (`network.mirror_canonicalization`):
    /// every transition commanded to the right ([`is_right_half`]) mirrored, with its
    /// action, μ_old, next frame and privileged state and scans, into the left half that
    /// the networks see; the bootstrap observation likewise per env. Rewards, dones,
    /// log π_old (a mirrored action's density under the mirrored Gaussian is the original's)
    /// and σ_old (the networks' own σ, which the acting policy swapped only in the world's
    /// frame) are kept. GAE runs along each env's transitions unchanged: a value is a
    /// value in either frame.
    ///
    /// # Errors
    /// [`BatchError::NoMirrorImage`] for another view than the polar point cloud.
    pub fn canonicalized(&self, mirror: &Mirror) -> Result<Self, BatchError> {
        let mut out = self.clone();
        out.canonicalize_in_place(mirror)?;
        Ok(out)
    }

    /// [`Self::canonicalized`] without a copy: the training loop's own batch, whose rows
    /// (≈ 7 kB each on the crawl preset) would otherwise be copied once more per update.
    ///
    /// # Errors
    /// [`BatchError::NoMirrorImage`] for another view than the polar point cloud (the batch
    /// is unchanged then).
    pub fn canonicalize_in_place(&mut self, mirror: &Mirror) -> Result<(), BatchError> {
        if self.scan_dims != POLAR_SCAN_DIMS {
            return Err(BatchError::NoMirrorImage(self.scan_dims));
        }
        let right_half: Vec<bool> = self
            .command
            .chunks_exact(COMMAND_DIM)
            .map(is_right_half)
            .collect();
        let bootstrap_right_half: Vec<bool> = self
            .bootstrap
            .command
            .chunks_exact(COMMAND_DIM)
            .map(is_right_half)
            .collect();
        self.mirror_rows(mirror, &right_half, &bootstrap_right_half);
        Ok(())
    }

    /// Mirrors, in place, the transitions flagged in `rows` (everything the networks and
    /// losses read of them: history, o_p, command, privileged state, scans, action, μ_old,
    /// next frame) and the bootstrap observations flagged in `bootstrap_rows`. Rewards,
    /// dones, log-probabilities and σ are the callers' to decide.
    fn mirror_rows(&mut self, mirror: &Mirror, rows: &[bool], bootstrap_rows: &[bool]) {
        let mut scratch = Vec::new();
        for (permutation, data) in [
            (&mirror.history, &mut self.history),
            (&mirror.proprio, &mut self.proprio),
            (&mirror.command, &mut self.command),
            (&mirror.privileged, &mut self.privileged),
            (&mirror.scan, &mut self.ground_scan),
            (&mirror.scan, &mut self.space_scan),
            (&mirror.actions, &mut self.actions),
            (&mirror.actions, &mut self.action_means),
            (&mirror.proprio, &mut self.next_proprio),
        ] {
            permutation.mirror_rows_where(data, rows, &mut scratch);
        }
        let bootstrap = &mut self.bootstrap;
        for (permutation, data) in [
            (&mirror.proprio, &mut bootstrap.proprio),
            (&mirror.privileged, &mut bootstrap.privileged),
            (&mirror.scan, &mut bootstrap.ground_scan),
            (&mirror.scan, &mut bootstrap.space_scan),
            (&mirror.command, &mut bootstrap.command),
        ] {
            permutation.mirror_rows_where(data, bootstrap_rows, &mut scratch);
        }
    }

    /// Whether any transition or bootstrap observation is commanded to the right
    /// ([`is_right_half`]): false for a canonicalized batch.
    pub fn has_right_half_rows(&self) -> bool {
        self.command
            .chunks_exact(COMMAND_DIM)
            .chain(self.bootstrap.command.chunks_exact(COMMAND_DIM))
            .any(is_right_half)
    }

    /// This batch followed by its mirror image, as twice the environments: the symmetry
    /// augmentation of Mittal et al. (2024) (`ppo.symmetry_augmentation`).
    ///
    /// # Errors
    /// A validation error of the batch (checked by the concatenation).
    pub fn with_mirror_image(&self, mirror: &Mirror) -> Result<Self, BatchError> {
        Self::concat_envs(&[self.clone(), self.mirrored(mirror)?])
    }

    /// Per-transition values of this batch (`[num_steps × num_envs]`, step-major) laid out
    /// for [`Self::with_mirror_image`]'s rows: each mirrored transition takes its original's
    /// value. That is how rsl_rl's symmetry augmentation treats the mirror image's advantages,
    /// returns, old values and log π_old: the mirrored sample was acted by the mirror of the
    /// acting policy, whose density of the mirrored action is the original's.
    ///
    /// # Panics
    /// If `values` is not one value per transition (a programming error).
    pub fn shared_with_mirror_image(&self, values: &[f32]) -> Vec<f32> {
        assert_eq!(values.len(), self.len(), "one value per transition");
        values
            .chunks_exact(self.num_envs.max(1))
            .flat_map(|step| step.iter().chain(step))
            .copied()
            .collect()
    }

    /// Concatenates rollouts of the same step count along the env axis (one per worker).
    ///
    /// # Errors
    /// [`BatchError::StepMismatch`], or a validation error of one part.
    pub fn concat_envs(parts: &[RolloutBatch]) -> Result<Self, BatchError> {
        let num_steps = parts.first().map_or(0, |p| p.num_steps);
        let scan_dims = parts.first().map_or(POLAR_SCAN_DIMS, |p| p.scan_dims);
        for part in parts {
            if part.num_steps != num_steps {
                return Err(BatchError::StepMismatch(num_steps, part.num_steps));
            }
            if part.scan_dims != scan_dims {
                return Err(BatchError::ScanDimsMismatch(scan_dims, part.scan_dims));
            }
            part.validate()?;
        }
        let num_envs = parts.iter().map(|p| p.num_envs).sum();
        let mut out = RolloutBatch::zeros_with_scan_dims(num_envs, num_steps, scan_dims);
        let (ground, space) = scan_dims;
        let mut env_offset = 0;
        for part in parts {
            for step in 0..num_steps {
                for env in 0..part.num_envs {
                    let from = step * part.num_envs + env;
                    let to = step * num_envs + env_offset + env;
                    out.copy_row_from(to, part, from);
                }
            }
            for env in 0..part.num_envs {
                let to = env_offset + env;
                let b = &part.bootstrap;
                copy_row(&mut out.bootstrap.proprio, to, &b.proprio, env, PROPRIO_DIM);
                copy_row(
                    &mut out.bootstrap.privileged,
                    to,
                    &b.privileged,
                    env,
                    PRIVILEGED_DIM,
                );
                copy_row(
                    &mut out.bootstrap.ground_scan,
                    to,
                    &b.ground_scan,
                    env,
                    ground,
                );
                copy_row(&mut out.bootstrap.space_scan, to, &b.space_scan, env, space);
                copy_row(&mut out.bootstrap.command, to, &b.command, env, COMMAND_DIM);
            }
            env_offset += part.num_envs;
        }
        Ok(out)
    }

    fn copy_row_from(&mut self, to: usize, source: &RolloutBatch, from: usize) {
        copy_row(&mut self.history, to, &source.history, from, HISTORY_DIM);
        copy_row(&mut self.proprio, to, &source.proprio, from, PROPRIO_DIM);
        copy_row(&mut self.command, to, &source.command, from, COMMAND_DIM);
        copy_row(
            &mut self.privileged,
            to,
            &source.privileged,
            from,
            PRIVILEGED_DIM,
        );
        let (ground, space) = source.scan_dims;
        copy_row(&mut self.ground_scan, to, &source.ground_scan, from, ground);
        copy_row(&mut self.space_scan, to, &source.space_scan, from, space);
        copy_row(&mut self.actions, to, &source.actions, from, NUM_JOINTS);
        copy_row(
            &mut self.action_log_probs,
            to,
            &source.action_log_probs,
            from,
            1,
        );
        copy_row(
            &mut self.action_means,
            to,
            &source.action_means,
            from,
            NUM_JOINTS,
        );
        copy_row(
            &mut self.action_stds,
            to,
            &source.action_stds,
            from,
            NUM_JOINTS,
        );
        copy_row(&mut self.rewards, to, &source.rewards, from, 1);
        copy_row(
            &mut self.next_proprio,
            to,
            &source.next_proprio,
            from,
            PROPRIO_DIM,
        );
        self.dones[to] = source.dones[from];
        self.timeouts[to] = source.timeouts[from];
    }
}

fn copy_row<T: Copy>(to: &mut [T], to_row: usize, from: &[T], from_row: usize, width: usize) {
    to[to_row * width..][..width].copy_from_slice(&from[from_row * width..][..width]);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_names_the_bad_field() {
        let mut batch = RolloutBatch::zeros(2, 3);
        assert_eq!(batch.validate(), Ok(()));
        batch.rewards.pop();
        assert_eq!(
            batch.validate(),
            Err(BatchError::WrongLength {
                field: "rewards",
                expected: 6,
                found: 5
            })
        );
        let mut batch = RolloutBatch::zeros(2, 3);
        batch.ground_scan[7] = f32::NAN;
        assert_eq!(batch.validate(), Err(BatchError::NonFinite("ground_scan")));
    }

    #[test]
    fn the_mirror_image_of_the_mirror_image_is_the_batch() {
        let mirror = Mirror::go2();
        let batch = crate::bench::synthetic_batch(3, 4, 9);
        let image = batch.mirrored(&mirror).expect("polar batch");
        assert_ne!(image, batch);
        assert_eq!(image.validate(), Ok(()));
        assert_eq!(image.rewards, batch.rewards);
        assert_eq!(image.mirrored(&mirror), Ok(batch.clone()));
        // Augmented: the batch's envs, then their images, step-major.
        let augmented = batch.with_mirror_image(&mirror).expect("valid batch");
        assert_eq!(augmented.num_envs, 6);
        assert_eq!(augmented.len(), 2 * batch.len());
        let row = |b: &RolloutBatch, step: usize, env: usize| {
            b.proprio[(step * b.num_envs + env) * PROPRIO_DIM..][..PROPRIO_DIM].to_vec()
        };
        assert_eq!(row(&augmented, 2, 1), row(&batch, 2, 1));
        assert_eq!(row(&augmented, 2, 4), row(&image, 2, 1));
        // Values shared with the image sit beside its rows: env 4 of step 2 is env 1's image.
        let values: Vec<f32> = (0..batch.len()).map(|i| i as f32).collect();
        let shared = batch.shared_with_mirror_image(&values);
        assert_eq!(shared.len(), augmented.len());
        assert_eq!(shared[2 * 6 + 1], values[2 * 3 + 1]);
        assert_eq!(shared[2 * 6 + 4], values[2 * 3 + 1]);
        assert_eq!(shared[3 * 6 + 5], values[3 * 3 + 2]);
    }

    #[test]
    fn canonicalization_mirrors_exactly_the_rows_commanded_to_the_right() {
        let mirror = Mirror::go2();
        let batch = crate::bench::synthetic_batch(4, 5, 3);
        let right: Vec<bool> = batch
            .command
            .chunks_exact(COMMAND_DIM)
            .map(is_right_half)
            .collect();
        assert!(
            right.iter().any(|&r| r) && right.iter().any(|&r| !r),
            "both halves"
        );
        let canonical = batch.canonicalized(&mirror).expect("polar batch");
        let image = batch.mirrored(&mirror).expect("polar batch");
        assert_eq!(canonical.validate(), Ok(()));
        let row =
            |values: &[f32], width: usize, index: usize| values[index * width..][..width].to_vec();
        for (index, &is_right) in right.iter().enumerate() {
            let expected = if is_right { &image } else { &batch };
            for (name, got, want, width) in [
                (
                    "history",
                    &canonical.history,
                    &expected.history,
                    HISTORY_DIM,
                ),
                (
                    "command",
                    &canonical.command,
                    &expected.command,
                    COMMAND_DIM,
                ),
                (
                    "privileged",
                    &canonical.privileged,
                    &expected.privileged,
                    PRIVILEGED_DIM,
                ),
                (
                    "ground_scan",
                    &canonical.ground_scan,
                    &expected.ground_scan,
                    720,
                ),
                (
                    "space_scan",
                    &canonical.space_scan,
                    &expected.space_scan,
                    720,
                ),
                ("actions", &canonical.actions, &expected.actions, NUM_JOINTS),
                (
                    "action_means",
                    &canonical.action_means,
                    &expected.action_means,
                    NUM_JOINTS,
                ),
                (
                    "next_proprio",
                    &canonical.next_proprio,
                    &expected.next_proprio,
                    PROPRIO_DIM,
                ),
            ] {
                assert_eq!(
                    row(got, width, index),
                    row(want, width, index),
                    "{name} row {index}"
                );
            }
        }
        // Nothing the networks see is in the right half any more; a second pass changes nothing.
        assert!(batch.has_right_half_rows() && !canonical.has_right_half_rows());
        assert_eq!(canonical.canonicalized(&mirror), Ok(canonical.clone()));
        // Outcomes, densities and the networks' σ stay.
        assert_eq!(canonical.rewards, batch.rewards);
        assert_eq!(canonical.dones, batch.dones);
        assert_eq!(canonical.action_log_probs, batch.action_log_probs);
        assert_eq!(canonical.action_stds, batch.action_stds);
        for env in 0..batch.num_envs {
            let is_right = is_right_half(&row(&batch.bootstrap.command, COMMAND_DIM, env));
            let expected = if is_right { &image } else { &batch };
            assert_eq!(
                row(&canonical.bootstrap.ground_scan, 720, env),
                row(&expected.bootstrap.ground_scan, 720, env)
            );
        }
    }

    #[test]
    fn concatenation_interleaves_envs_step_major() {
        let mut a = RolloutBatch::zeros(1, 2);
        a.rewards = vec![1.0, 2.0];
        a.bootstrap.command = vec![7.0; 3];
        let mut b = RolloutBatch::zeros(2, 2);
        b.rewards = vec![10.0, 20.0, 30.0, 40.0];
        b.dones = vec![false, true, false, false];
        let joined = RolloutBatch::concat_envs(&[a, b]).expect("same steps");
        assert_eq!(joined.num_envs, 3);
        assert_eq!(joined.rewards, vec![1.0, 10.0, 20.0, 2.0, 30.0, 40.0]);
        assert_eq!(joined.dones, vec![false, false, true, false, false, false]);
        assert_eq!(&joined.bootstrap.command[..3], &[7.0; 3]);
        assert!(matches!(
            RolloutBatch::concat_envs(&[RolloutBatch::zeros(1, 2), RolloutBatch::zeros(1, 3)]),
            Err(BatchError::StepMismatch(2, 3))
        ));
    }
}
