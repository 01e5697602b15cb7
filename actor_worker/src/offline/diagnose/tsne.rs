//! Exact t-SNE (van der Maaten & Hinton 2008) for the latent diagnostics (paper Fig. 6C,
//! Fig. 7F): a 2-D embedding in which points that are near in the latent space stay near.
//!
//! The O(n²) algorithm with the usual settings (sklearn's exact method, the reference
//! implementation): per-point Gaussian bandwidths found by bisection to a target perplexity,
//! symmetrised affinities, a Student-t kernel in 2-D, early exaggeration 12 for the first 250
//! iterations, momentum 0.5 then 0.8, and per-coordinate adaptive gains. A few thousand
//! points take seconds, which is what a diagnostic needs.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Settings of [`embed`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TsneOptions {
    /// Effective number of neighbours each point attends to (typically 5–50).
    pub perplexity: f64,
    /// Gradient steps.
    pub iterations: usize,
    /// Seed of the initial layout.
    pub seed: u64,
}

impl Default for TsneOptions {
    fn default() -> Self {
        Self {
            perplexity: 30.0,
            iterations: 1000,
            seed: 0,
        }
    }
}

/// Why an embedding could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TsneError {
    /// Too few points for any neighbourhood.
    #[error("t-SNE needs at least 4 points, got {0}")]
    TooFewPoints(usize),
    /// The data is not `points × dim` long or holds a non-finite value.
    #[error("t-SNE input: {0}")]
    BadInput(String),
}

/// The embedding and how well it fits.
#[derive(Debug, Clone, PartialEq)]
pub struct Embedding {
    /// One 2-D point per input point, in input order.
    pub points: Vec<[f64; 2]>,
    /// KL(P‖Q) of the final layout (lower is better).
    pub kl_divergence: f64,
}

const EARLY_EXAGGERATION: f64 = 12.0;
const EXAGGERATION_ITERATIONS: usize = 250;
const LEARNING_RATE: f64 = 200.0;
const MIN_GAIN: f64 = 0.01;
const MIN_PROBABILITY: f64 = 1e-12;

/// Embeds `data` (`points × dim`, row-major) in 2-D.
///
/// # Errors
/// [`TsneError`] for fewer than 4 points, a length that is not a multiple of `dim`, or a
/// non-finite value.
pub fn embed(data: &[f32], dim: usize, options: &TsneOptions) -> Result<Embedding, TsneError> {
    if dim == 0 || !data.len().is_multiple_of(dim) {
        return Err(TsneError::BadInput(format!(
            "{} values are not rows of {dim}",
            data.len()
        )));
    }
    if let Some(index) = data.iter().position(|v| !v.is_finite()) {
        return Err(TsneError::BadInput(format!("value {index} is not finite")));
    }
    let n = data.len() / dim;
    if n < 4 {
        return Err(TsneError::TooFewPoints(n));
    }
    let distances = squared_distances(data, dim);
    // A perplexity above (n − 1) / 3 cannot be met; sklearn refuses it, we lower it.
    let perplexity = options.perplexity.clamp(1.0, (n as f64 - 1.0) / 3.0);
    let p = joint_probabilities(&distances, n, perplexity);

    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let mut y: Vec<[f64; 2]> = (0..n)
        .map(|_| [1e-4 * gaussian(&mut rng), 1e-4 * gaussian(&mut rng)])
        .collect();
    let mut update = vec![[0.0_f64; 2]; n];
    let mut gains = vec![[1.0_f64; 2]; n];
    let mut kernel = vec![0.0_f64; n * n];
    let mut gradient = vec![[0.0_f64; 2]; n];
    for iteration in 0..options.iterations {
        let exaggeration = if iteration < EXAGGERATION_ITERATIONS {
            EARLY_EXAGGERATION
        } else {
            1.0
        };
        let momentum = if iteration < EXAGGERATION_ITERATIONS {
            0.5
        } else {
            0.8
        };
        let sum_kernel = student_kernel(&y, &mut kernel);
        for (i, g) in gradient.iter_mut().enumerate() {
            let mut sum = [0.0; 2];
            for j in 0..n {
                let k = kernel[i * n + j];
                let force = (exaggeration * p[i * n + j] - k / sum_kernel) * k;
                sum[0] += force * (y[i][0] - y[j][0]);
                sum[1] += force * (y[i][1] - y[j][1]);
            }
            *g = [4.0 * sum[0], 4.0 * sum[1]];
        }
        for i in 0..n {
            for d in 0..2 {
                let same_sign = (gradient[i][d] > 0.0) == (update[i][d] > 0.0);
                gains[i][d] = if same_sign {
                    (gains[i][d] * 0.8).max(MIN_GAIN)
                } else {
                    gains[i][d] + 0.2
                };
                update[i][d] =
                    momentum * update[i][d] - LEARNING_RATE * gains[i][d] * gradient[i][d];
                y[i][d] += update[i][d];
            }
        }
        let mean = y.iter().fold([0.0; 2], |m, p| [m[0] + p[0], m[1] + p[1]]);
        for point in &mut y {
            point[0] -= mean[0] / n as f64;
            point[1] -= mean[1] / n as f64;
        }
    }
    let sum_kernel = student_kernel(&y, &mut kernel);
    let kl_divergence = p
        .iter()
        .zip(&kernel)
        .filter(|(p, _)| **p > MIN_PROBABILITY)
        .map(|(p, k)| p * (p / (k / sum_kernel).max(MIN_PROBABILITY)).ln())
        .sum();
    Ok(Embedding {
        points: y,
        kl_divergence,
    })
}

/// ‖x_i − x_j‖² for all pairs, n × n.
fn squared_distances(data: &[f32], dim: usize) -> Vec<f64> {
    let n = data.len() / dim;
    let mut out = vec![0.0; n * n];
    for i in 0..n {
        let a = &data[i * dim..][..dim];
        for j in i + 1..n {
            let b = &data[j * dim..][..dim];
            let d: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
            out[i * n + j] = d;
            out[j * n + i] = d;
        }
    }
    out
}

/// The conditional p_{j|i} of row `i` for precision `beta`, into `row`; returns its entropy
/// (nats).
fn conditional_row(distances: &[f64], i: usize, beta: f64, row: &mut [f64]) -> f64 {
    let n = row.len();
    let d_row = &distances[i * n..][..n];
    // Shift by the nearest distance so the largest weight is 1 (no underflow of all terms).
    let nearest = (0..n)
        .filter(|&j| j != i)
        .map(|j| d_row[j])
        .fold(f64::INFINITY, f64::min);
    let mut sum = 0.0;
    for j in 0..n {
        row[j] = if j == i {
            0.0
        } else {
            (-(d_row[j] - nearest) * beta).exp()
        };
        sum += row[j];
    }
    let mut weighted = 0.0;
    for j in 0..n {
        row[j] /= sum;
        weighted += row[j] * (d_row[j] - nearest);
    }
    // H = ln Σ + β E[d − d_min] for the shifted weights.
    sum.ln() + beta * weighted
}

/// The conditionals p_{j|i} (row i), each row's bandwidth set by bisection so that its
/// entropy is ln(perplexity).
fn calibrated_conditionals(distances: &[f64], n: usize, perplexity: f64) -> Vec<f64> {
    let target = perplexity.ln();
    let mut conditional = vec![0.0; n * n];
    for i in 0..n {
        let row = &mut conditional[i * n..][..n];
        let (mut low, mut high, mut beta) = (0.0_f64, f64::INFINITY, 1.0_f64);
        for _ in 0..200 {
            let entropy = conditional_row(distances, i, beta, row);
            if (entropy - target).abs() < 1e-5 {
                break;
            }
            if entropy > target {
                low = beta;
                beta = if high.is_finite() {
                    0.5 * (beta + high)
                } else {
                    beta * 2.0
                };
            } else {
                high = beta;
                beta = 0.5 * (beta + low);
            }
        }
    }
    conditional
}

/// The symmetric affinities p_ij = (p_{j|i} + p_{i|j}) / 2n.
fn joint_probabilities(distances: &[f64], n: usize, perplexity: f64) -> Vec<f64> {
    let conditional = calibrated_conditionals(distances, n, perplexity);
    let mut p = vec![0.0; n * n];
    for i in 0..n {
        for j in 0..n {
            p[i * n + j] = ((conditional[i * n + j] + conditional[j * n + i]) / (2.0 * n as f64))
                .max(MIN_PROBABILITY);
        }
    }
    p
}

/// The Student-t kernel (1 + ‖y_i − y_j‖²)⁻¹ (0 on the diagonal) into `kernel`; returns
/// its sum, the normaliser of q.
fn student_kernel(y: &[[f64; 2]], kernel: &mut [f64]) -> f64 {
    let n = y.len();
    let mut sum = 0.0;
    for i in 0..n {
        kernel[i * n + i] = 0.0;
        for j in i + 1..n {
            let dx = y[i][0] - y[j][0];
            let dy = y[i][1] - y[j][1];
            let k = 1.0 / (1.0 + dx * dx + dy * dy);
            kernel[i * n + j] = k;
            kernel[j * n + i] = k;
            sum += 2.0 * k;
        }
    }
    sum.max(MIN_PROBABILITY)
}

/// A standard normal sample (Box–Muller).
fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `per_cluster` points around each of `centres` (20-D), unit spread.
    fn clusters(centres: &[f32], per_cluster: usize, dim: usize) -> Vec<f32> {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let mut data = Vec::new();
        for &centre in centres {
            for _ in 0..per_cluster {
                for d in 0..dim {
                    let offset = if d == 0 { centre } else { 0.0 };
                    data.push(offset + gaussian(&mut rng) as f32);
                }
            }
        }
        data
    }

    #[test]
    fn bandwidths_meet_the_perplexity() {
        let n = 60;
        let data = clusters(&[0.0], n, 5);
        let distances = squared_distances(&data, 5);
        let conditional = calibrated_conditionals(&distances, n, 10.0);
        for i in 0..n {
            let row = &conditional[i * n..][..n];
            let total: f64 = row.iter().sum();
            let entropy: f64 = row.iter().filter(|p| **p > 0.0).map(|p| -p * p.ln()).sum();
            assert!((total - 1.0).abs() < 1e-9, "row {i} sums to {total}");
            assert!(
                (entropy - 10f64.ln()).abs() < 1e-3,
                "row {i}: H = {entropy}"
            );
            assert_eq!(row[i], 0.0);
        }
        let p = joint_probabilities(&distances, n, 10.0);
        let total: f64 = p.iter().sum();
        assert!((total - 1.0).abs() < 1e-6, "P sums to {total}");
        assert!((p[1] - p[n]).abs() < 1e-15, "P is symmetric");
    }

    #[test]
    fn separated_clusters_stay_apart_in_the_embedding() {
        let dim = 20;
        let per_cluster = 40;
        let data = clusters(&[0.0, 12.0, 24.0], per_cluster, dim);
        let options = TsneOptions {
            perplexity: 15.0,
            iterations: 500,
            seed: 1,
        };
        let embedding = embed(&data, dim, &options).expect("embeds");
        let n = embedding.points.len();
        assert_eq!(n, 3 * per_cluster);
        // Each point's nearest embedded neighbour is from its own cluster.
        let mut same = 0;
        for i in 0..n {
            let nearest = (0..n)
                .filter(|&j| j != i)
                .min_by(|&a, &b| {
                    let da = dist2(embedding.points[i], embedding.points[a]);
                    let db = dist2(embedding.points[i], embedding.points[b]);
                    da.total_cmp(&db)
                })
                .expect("neighbours");
            same += usize::from(nearest / per_cluster == i / per_cluster);
        }
        assert!(
            same as f64 >= 0.98 * n as f64,
            "{same} of {n} neighbours agree"
        );
        assert!(embedding.kl_divergence.is_finite() && embedding.kl_divergence > 0.0);
        // The same seed gives the same layout.
        let again = embed(&data, dim, &options).expect("embeds");
        assert_eq!(again.points, embedding.points);
    }

    fn dist2(a: [f64; 2], b: [f64; 2]) -> f64 {
        (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
    }

    #[test]
    fn bad_input_is_refused() {
        let options = TsneOptions::default();
        assert_eq!(
            embed(&[0.0; 6], 2, &options),
            Err(TsneError::TooFewPoints(3))
        );
        assert!(matches!(
            embed(&[0.0; 7], 2, &options),
            Err(TsneError::BadInput(_))
        ));
        let mut data = vec![0.5; 20];
        data[9] = f32::NAN;
        assert!(matches!(
            embed(&data, 2, &options),
            Err(TsneError::BadInput(message)) if message.contains("value 9")
        ));
    }
}
