//! The floating-point types the network code runs in: `f32` for training and inference, `f64`
//! for the finite-difference gradient checks.

use std::fmt::Debug;
use std::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real scalar the layers, losses and optimizers are generic over (`f32` or `f64`).
pub trait Scalar:
    faer::traits::ComplexField
    + Copy
    + Send
    + Sync
    + Debug
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// Conversion from `f64` (rounding for `f32`).
    fn from_f64(value: f64) -> Self;
    /// Conversion to `f64` (exact).
    fn to_f64(self) -> f64;
    /// Conversion from `f32` (exact).
    fn from_f32(value: f32) -> Self;
    /// Conversion to `f32` (rounding for `f64`).
    fn to_f32(self) -> f32;
    /// eˣ.
    fn exp(self) -> Self;
    /// ln x.
    fn ln(self) -> Self;
    /// √x.
    fn sqrt(self) -> Self;
    /// |x|.
    fn abs(self) -> Self;
    /// ELU(x) = x for x > 0, eˣ − 1 otherwise. `f32` uses a branch-free polynomial eˣ that
    /// the compiler vectorises (within 2 ulp of `expf`; the call to `expf` was a fifth of
    /// an update's time); `f64` (gradient checks) uses the exact `exp`.
    fn elu(self) -> Self {
        if self > Self::ZERO {
            self
        } else {
            self.exp() - Self::ONE
        }
    }
    /// `rows[i, j] = ELU(rows[i, j] + bias[j])` over a row-major `[n, bias.len()]` block (the
    /// epilogue of every hidden dense layer). `f32` runs it in the widest vector unit the CPU
    /// has (AVX-512 or AVX2 when detected at run time).
    fn add_bias_elu(rows: &mut [Self], bias: &[Self]) {
        for row in rows.chunks_exact_mut(bias.len()) {
            for (value, &b) in row.iter_mut().zip(bias) {
                *value = (*value + b).elu();
            }
        }
    }
    /// The max pool of a PointNet ([`crate::nn::pointnet::max_pool`], which documents it);
    /// `f32` runs it in AVX2 registers where the CPU has them.
    fn max_pool(features: &[Self], pooled: &mut [Self], argmax: &mut [u32]) {
        crate::nn::pointnet::max_pool_portable(features, pooled, argmax);
    }
    /// `output[batch, out] = input[batch, in] · columns` for a narrow `in` (a dense layer's
    /// product without its GEMM; `columns` is the weight transposed, `[in, out]`, `in` ≥ 1,
    /// `in = input_dim`). `f32` runs it compiled for AVX2 + FMA where the CPU has them.
    fn narrow_product(columns: &[Self], input: &[Self], output: &mut [Self], input_dim: usize) {
        crate::nn::mlp::narrow_product_portable(columns, input, output, input_dim);
    }
    /// ln(1 + eˣ), computed without overflow.
    fn softplus(self) -> Self {
        let zero = Self::ZERO;
        let positive = if self > zero { self } else { zero };
        let negative_abs = if self > zero { -self } else { self };
        positive + (Self::ONE + negative_abs.exp()).ln()
    }
    /// The logistic sigmoid 1 / (1 + e⁻ˣ), computed without overflow.
    fn sigmoid(self) -> Self {
        if self >= Self::ZERO {
            Self::ONE / (Self::ONE + (-self).exp())
        } else {
            let e = self.exp();
            e / (Self::ONE + e)
        }
    }
    /// `dst (+)= lhs · rhs` on one of the project's own kernels where the calling thread's
    /// [`crate::nn::matrix::GemmMode`] and the CPU select one (bf16 operands, or the AVX2 f32
    /// kernel); returns false (leaving `dst` untouched) when faer's GEMM should run instead.
    /// Only `f32` has such kernels.
    fn own_kernel_gemm(
        dst: faer::MatMut<'_, Self>,
        lhs: faer::MatRef<'_, Self>,
        rhs: faer::MatRef<'_, Self>,
        accumulate: bool,
    ) -> bool {
        let _ = (dst, lhs, rhs, accumulate);
        false
    }
    /// min(max(x, low), high).
    fn clamp_to(self, low: Self, high: Self) -> Self {
        if self < low {
            low
        } else if self > high {
            high
        } else {
            self
        }
    }
}

macro_rules! impl_scalar {
    ($t:ty $(, $elu:path, $add_bias_elu:path, $max_pool:path, $narrow_product:path, $own_gemm:path)?) => {
        impl Scalar for $t {
            $(
            #[inline(always)]
            fn elu(self) -> Self {
                $elu(self)
            }
            fn add_bias_elu(rows: &mut [Self], bias: &[Self]) {
                $add_bias_elu(rows, bias)
            }
            fn max_pool(features: &[Self], pooled: &mut [Self], argmax: &mut [u32]) {
                $max_pool(features, pooled, argmax)
            }
            fn narrow_product(c: &[Self], x: &[Self], y: &mut [Self], input_dim: usize) {
                $narrow_product(c, x, y, input_dim)
            }
            #[inline]
            fn own_kernel_gemm(
                dst: faer::MatMut<'_, Self>,
                lhs: faer::MatRef<'_, Self>,
                rhs: faer::MatRef<'_, Self>,
                accumulate: bool,
            ) -> bool {
                $own_gemm(dst, lhs, rhs, accumulate)
            }
            )?
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            #[inline]
            fn from_f64(value: f64) -> Self {
                value as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn from_f32(value: f32) -> Self {
                value as $t
            }
            #[inline]
            fn to_f32(self) -> f32 {
                self as f32
            }
            #[inline]
            fn exp(self) -> Self {
                <$t>::exp(self)
            }
            #[inline]
            fn ln(self) -> Self {
                <$t>::ln(self)
            }
            #[inline]
            fn sqrt(self) -> Self {
                <$t>::sqrt(self)
            }
            #[inline]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
        }
    };
}

impl_scalar!(
    f32,
    elu_f32,
    add_bias_elu_f32,
    crate::nn::pointnet::max_pool_f32,
    crate::nn::mlp::narrow_product_f32,
    crate::nn::matrix::f32_gemm_own_kernel
);
impl_scalar!(f64);

/// ELU in f32 without a libm call: eˣ − 1 for x ≤ 0 as 2ⁿ (eʳ − 1) + (2ⁿ − 1), x = n ln 2 + r,
/// |r| ≤ ln 2 / 2, eʳ − 1 by its degree-7 Taylor polynomial (relative error below 1e-6
/// everywhere). Branch-free so that loops over it vectorise.
#[inline(always)]
pub fn elu_f32(x: f32) -> f32 {
    const LOG2_E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_145_75;
    const LN2_LO: f32 = 1.428_606_8e-6;
    let clamped = if x < -87.0 { -87.0 } else { x };
    let negative = if clamped > 0.0 { 0.0 } else { clamped };
    // Round to nearest by the 1.5·2²³ trick (SSE2 has no vector round); the low mantissa
    // bits of `shifted` then hold n itself, so 2ⁿ needs no float-to-int conversion.
    const ROUNDING: f32 = 12_582_912.0;
    let shifted = negative * LOG2_E + ROUNDING;
    let n = shifted - ROUNDING;
    let r = (negative - n * LN2_HI) - n * LN2_LO;
    // eʳ − 1 = r (1 + r/2 + r²/6 + …), kept apart from the 1 so that small |x| keep their
    // relative precision (as torch's ELU, which uses expm1).
    let p_minus_one = r
        * (1.0
            + r * (0.5
                + r * (1.0 / 6.0
                    + r * (1.0 / 24.0
                        + r * (1.0 / 120.0 + r * (1.0 / 720.0 + r * (1.0 / 5040.0)))))));
    let scale = f32::from_bits(shifted.to_bits().wrapping_sub(ROUNDING.to_bits() - 127) << 23);
    let exp_minus_one = scale * p_minus_one + (scale - 1.0);
    if x > 0.0 {
        x
    } else {
        exp_minus_one
    }
}

#[inline(always)]
fn add_bias_elu_portable(rows: &mut [f32], bias: &[f32]) {
    for row in rows.chunks_exact_mut(bias.len()) {
        for (value, &b) in row.iter_mut().zip(bias) {
            *value = elu_f32(*value + b);
        }
    }
}

/// [`Scalar::add_bias_elu`] for f32: the same loop compiled three times (baseline SSE2,
/// AVX2+FMA, AVX-512) and picked by run-time CPU detection, the standard multiversioning
/// idiom; the workspace builds for baseline x86-64, which would leave this loop 4 lanes
/// wide on CPUs with 16.
fn add_bias_elu_f32(rows: &mut [f32], bias: &[f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU supports AVX-512F, checked just above.
            #[allow(unsafe_code)]
            unsafe {
                return add_bias_elu_avx512(rows, bias);
            }
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU supports AVX2 and FMA, checked just above.
            #[allow(unsafe_code)]
            unsafe {
                return add_bias_elu_avx2(rows, bias);
            }
        }
    }
    add_bias_elu_portable(rows, bias);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
fn add_bias_elu_avx512(rows: &mut [f32], bias: &[f32]) {
    add_bias_elu_portable(rows, bias);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn add_bias_elu_avx2(rows: &mut [f32], bias: &[f32]) {
    add_bias_elu_portable(rows, bias);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_f32_elu_matches_the_exact_one() {
        let mut worst = 0.0_f64;
        for i in 0..200_000 {
            let x = -90.0 + i as f32 * 0.00047;
            let exact = if x > 0.0 {
                f64::from(x)
            } else {
                f64::from(x).exp_m1()
            };
            let error = (f64::from(elu_f32(x)) - exact).abs() / exact.abs().max(1e-3);
            worst = worst.max(error);
        }
        assert!(worst < 1e-6, "worst relative error {worst:e}");
        assert_eq!(elu_f32(2.5), 2.5);
        assert_eq!(elu_f32(-200.0), -1.0);
        // The dispatched vector loop equals the scalar function.
        let mut rows: Vec<f32> = (0..37 * 5).map(|i| (i as f32 - 90.0) * 0.07).collect();
        let bias = [0.1_f32, -0.2, 0.0, 0.3, -1.0];
        let expected: Vec<f32> = rows
            .iter()
            .enumerate()
            .map(|(i, &v)| elu_f32(v + bias[i % 5]))
            .collect();
        f32::add_bias_elu(&mut rows, &bias);
        assert_eq!(rows, expected);
    }
}
