//! Running mean and variance of proprioception, the optional observation normaliser
//! (rsl_rl's `EmpiricalNormalization`).
//!
//! One set of 42 statistics serves o_p wherever it enters a network: each of the five frames
//! of the estimator's history, and the o_p parts of the actor and critic inputs. The learner
//! updates it from each batch after the update, so the statistics the workers act with are
//! the ones the next update trains with.

use crate::layout::PROPRIO_DIM;

/// Added to σ before dividing (rsl_rl uses 1e-2).
pub const NORMALIZER_EPSILON: f32 = 1e-2;

/// Running per-element mean and variance of o_p.
#[derive(Debug, Clone, PartialEq)]
pub struct ProprioNormalizer {
    /// Mean of each element.
    pub mean: Vec<f32>,
    /// Population variance of each element.
    pub variance: Vec<f32>,
    /// Number of frames seen.
    pub count: u64,
}

impl Default for ProprioNormalizer {
    fn default() -> Self {
        Self {
            mean: vec![0.0; PROPRIO_DIM],
            variance: vec![1.0; PROPRIO_DIM],
            count: 0,
        }
    }
}

impl ProprioNormalizer {
    /// Merges the statistics of `frames` (`[n, 42]` row-major) into the running ones
    /// (Chan et al.'s parallel update, in f64).
    pub fn update(&mut self, frames: &[f32]) {
        let n = frames.len() / PROPRIO_DIM;
        if n == 0 {
            return;
        }
        let mut batch_mean = [0.0_f64; PROPRIO_DIM];
        for frame in frames.chunks_exact(PROPRIO_DIM) {
            for (m, &x) in batch_mean.iter_mut().zip(frame) {
                *m += f64::from(x);
            }
        }
        batch_mean.iter_mut().for_each(|m| *m /= n as f64);
        let mut batch_variance = [0.0_f64; PROPRIO_DIM];
        for frame in frames.chunks_exact(PROPRIO_DIM) {
            for ((v, &x), &m) in batch_variance.iter_mut().zip(frame).zip(&batch_mean) {
                *v += (f64::from(x) - m).powi(2);
            }
        }
        batch_variance.iter_mut().for_each(|v| *v /= n as f64);
        let old = self.count as f64;
        let total = old + n as f64;
        for i in 0..PROPRIO_DIM {
            let delta = batch_mean[i] - f64::from(self.mean[i]);
            let old_variance = if self.count == 0 {
                0.0
            } else {
                f64::from(self.variance[i])
            };
            let mean = f64::from(self.mean[i]) + delta * n as f64 / total;
            let m2 = old_variance * old
                + batch_variance[i] * n as f64
                + delta * delta * old * n as f64 / total;
            self.mean[i] = mean as f32;
            self.variance[i] = (m2 / total) as f32;
        }
        self.count += n as u64;
    }

    /// Normalises frames in place: `(x − mean) / (σ + ε)`; `frames` is any number of
    /// consecutive o_p frames (an o_p batch or a history batch).
    pub fn normalize(&self, frames: &mut [f32]) {
        for frame in frames.chunks_exact_mut(PROPRIO_DIM) {
            for ((x, &m), &v) in frame.iter_mut().zip(&self.mean).zip(&self.variance) {
                *x = (*x - m) / (v.sqrt() + NORMALIZER_EPSILON);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn merged_updates_equal_one_pass_statistics() {
        let frames: Vec<f32> = (0..10 * PROPRIO_DIM)
            .map(|i| ((i * 37) % 11) as f32 * 0.3)
            .collect();
        let mut split = ProprioNormalizer::default();
        split.update(&frames[..3 * PROPRIO_DIM]);
        split.update(&frames[3 * PROPRIO_DIM..]);
        let mut whole = ProprioNormalizer::default();
        whole.update(&frames);
        for i in 0..PROPRIO_DIM {
            assert!((split.mean[i] - whole.mean[i]).abs() < 1e-5);
            assert!((split.variance[i] - whole.variance[i]).abs() < 1e-4);
        }
        assert_eq!(split.count, 10);
        let mut normalized = frames.clone();
        whole.normalize(&mut normalized);
        let mean0: f32 = normalized.chunks(PROPRIO_DIM).map(|f| f[0]).sum::<f32>() / 10.0;
        assert!(mean0.abs() < 1e-4);
    }
}
