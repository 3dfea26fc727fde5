//! Predictive means for many inputs at once: the distances to the inducing points come from
//! one matrix product per output, `Z~ X~ᵀ` (faer), instead of one accumulation per input.
//!
//! With `x~ = x / l` and `z~ = z / l`, `|x~ - z~|² = |x~|² + |z~|² - 2 z~·x~`, so for `B` inputs
//! the cross terms of all `B x m` pairs are one `m x d` by `d x B` product, and what is left per
//! pair is an add, the exponential and the weight (`kernel_sum::weighted_gaussian_sum`). The
//! exponentials are the same `B x m` as one input at a time; what the product saves is the
//! distance loop, so it can pay only where `d` is large. Whether it is faster is measured,
//! not assumed (`benches/gp_step.rs`, `gp_mean_batch`; docs/performance.md).
//!
//! Rounding: the expanded distance cancels where `x` is near an inducing point; clamped at 0,
//! its absolute error is a few ulp of `|x~|² + |z~|²`, which moves `exp(-r / 2)` by as much
//! relative. The tests hold it to 1e-12 of the mean's term scale
//! ([`SparseGp::mean_term_scale`]) against the one-at-a-time path.

use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatRef, Par};

use super::kernel_sum::weighted_gaussian_sum;
use super::{GpError, GpModel, SparseGp};

/// Inputs per batched prediction. Measured (`benches/gp_step.rs`, `gp_mean_batch`, m = 100;
/// docs/performance.md): 64 inputs at once beat one at a time at both d = 6 and d = 22, while
/// 256 at d = 6 did worse than one at a time (the cross terms, 104 x 256, no longer stay in
/// the core's cache).
pub const BATCH_INPUTS: usize = 64;

/// Below this many inputs a batch is predicted one input at a time: the smallest batch
/// measured faster (16) at both widths.
pub const BATCH_MIN_INPUTS: usize = 16;

/// Below this many GP features a batch is predicted one input at a time. What the product
/// saves is the distance loop, and the one-input kernel runs it dimension-major in registers
/// (`kernel_sum.rs`), so only a wide model has enough of it left: measured per input
/// (`benches/gp_step.rs`, `gp_mean_batch`, m = 100, quiet machine, 2026-12-18 14:00 UTC, after
/// the kernel's blocks of eight): at d = 6, 12 and 16 one at a time was faster in 16 of 18
/// comparisons (16, 64 and 256 inputs; d = 6 once, 12 three times, 16 twice), at the 64 of a
/// chunk ([`BATCH_INPUTS`]) in all six, by 6-38%; at d = 22 and 64 inputs the batch was faster
/// in two runs of three (by 9% and 13%; 14% slower in the third). So Pendulum's GPAction
/// (6 features) and LunarLander's (16) go one at a time, Reacher's (20, after its two
/// constant inputs) in batches.
pub const BATCH_MIN_FEATURES: usize = 20;

/// Scratch for [`GpModel::predict_mean_batch`], sized once for a model and a largest batch:
/// a batch of up to `capacity` inputs allocates nothing.
#[derive(Debug, Clone)]
pub struct MeanBatch {
    capacity: usize,
    /// Standardised features, one input per column (`f x capacity`).
    feats: Mat<f64>,
    /// The same scaled by one output's inverse lengthscales.
    scaled: Mat<f64>,
    /// `Z~ X~ᵀ`: column `b` holds input `b`'s cross terms with every (padded) inducing point.
    cross: Mat<f64>,
    /// `|x~_b|²` per input.
    xnorm: Vec<f64>,
    /// `|z~_j|²` of the output being predicted, padded like the cache (recomputed per call:
    /// `m x d` flops against the batch's `B x m x d`, and the scratch stays model-free).
    znorm: Vec<f64>,
}

impl MeanBatch {
    /// Scratch for batches of up to `capacity` inputs of `model` (at least 1).
    pub fn new(model: &GpModel, capacity: usize) -> Self {
        let capacity = capacity.max(1);
        let f = model.feature_dim();
        let mp = padded_points(model);
        Self {
            capacity,
            feats: Mat::zeros(f, capacity),
            scaled: Mat::zeros(f, capacity),
            cross: Mat::zeros(mp, capacity),
            xnorm: vec![0.0; capacity],
            znorm: vec![0.0; mp],
        }
    }

    /// The most inputs one call takes.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Whether this scratch serves `model`: the same feature count and room for its padded
    /// inducing points. Models of one shape share a scratch, so a caller that serves many
    /// (a daemon worker) keeps one per shape, not one per model or agent.
    pub fn fits(&self, model: &GpModel) -> bool {
        let mp = padded_points(model);
        self.feats.nrows() == model.feature_dim()
            && self.znorm.len() >= mp
            && self.cross.nrows() >= mp
    }
}

impl GpModel {
    /// Predictive means for `n = inputs.len() / input_dim` raw inputs (row-major, one input
    /// per row), at most `batch.capacity()` of them; `out` (row-major, `n x output_dim`)
    /// receives them. Agrees with [`GpModel::predict_mean_into`] to rounding (see the module).
    /// Shapes that do not fit (a partial row, more rows than the batch holds, a short `out`)
    /// are refused before anything is computed.
    pub fn predict_mean_batch(
        &self,
        inputs: &[f64],
        batch: &mut MeanBatch,
        out: &mut [f64],
    ) -> Result<usize, GpError> {
        let din = self.input_dim();
        let dout = self.output_dim();
        if din == 0 || !inputs.len().is_multiple_of(din) {
            return Err(GpError::Invalid(format!(
                "{} input values do not form rows of width {din}",
                inputs.len()
            )));
        }
        let n = inputs.len() / din;
        if n > batch.capacity || !batch.fits(self) {
            return Err(GpError::Invalid(format!(
                "a batch of {n} inputs of {} features does not fit scratch for {} of {}",
                self.feature_dim(),
                batch.capacity,
                batch.feats.nrows()
            )));
        }
        if out.len() < n * dout {
            return Err(GpError::Dimension {
                what: "batch output",
                expected: n * dout,
                got: out.len(),
            });
        }
        for (b, x) in inputs.chunks_exact(din).enumerate() {
            self.standardizer
                .apply_into(x, batch.feats.col_as_slice_mut(b));
        }
        for (o, gp) in self.outputs.iter().enumerate() {
            predict_one_output(gp, n, batch, |b, mean| out[b * dout + o] = mean);
        }
        Ok(n)
    }
}

/// The most inducing points of any output, padded as the cache is: the scratch's row count.
fn padded_points(model: &GpModel) -> usize {
    model
        .outputs
        .iter()
        .map(|g| g.mean_cache().2.len())
        .max()
        .unwrap_or(0)
}

fn predict_one_output(
    gp: &SparseGp,
    n: usize,
    batch: &mut MeanBatch,
    mut emit: impl FnMut(usize, f64),
) {
    let (z, il, alpha) = gp.mean_cache();
    let mp = alpha.len();
    let f = il.len();
    let znorm = &mut batch.znorm[..mp];
    znorm.fill(0.0);
    for row in z.chunks_exact(mp) {
        for (acc, v) in znorm.iter_mut().zip(row) {
            *acc += v * v;
        }
    }
    for b in 0..n {
        let src = batch.feats.col_as_slice(b);
        let dst = batch.scaled.col_as_slice_mut(b);
        let mut norm = 0.0;
        for ((d, x), l) in dst.iter_mut().zip(src).zip(il) {
            *d = x * l;
            norm += *d * *d;
        }
        batch.xnorm[b] = norm;
    }
    // Z~ is `f` rows of `mp` in the cache (dimension-major): as a matrix, `Z~ᵀ`.
    let zt = MatRef::from_row_major_slice(z, f, mp);
    matmul(
        batch.cross.as_mut().subrows_mut(0, mp).subcols_mut(0, n),
        Accum::Replace,
        zt.transpose(),
        batch.scaled.as_ref().subcols(0, n),
        1.0,
        Par::Seq,
    );
    let znorm = &batch.znorm[..mp];
    for b in 0..n {
        let cross = &batch.cross.col_as_slice(b)[..mp];
        emit(
            b,
            gp.mean + weighted_gaussian_sum(cross, znorm, batch.xnorm[b], alpha),
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{MonitorKind, synthetic_snapshot};

    fn inputs(n: usize, d: usize, seed: u64) -> Vec<f64> {
        let mut s = seed;
        (0..n * d)
            .map(|_| {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                ((s >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 3.0
            })
            .collect()
    }

    #[test]
    fn agrees_with_one_input_at_a_time() {
        for (obs, act, m) in [(3, 1, 100), (11, 2, 100), (2, 2, 7), (8, 2, 33)] {
            let snap = synthetic_snapshot(MonitorKind::GpAction, obs, act, m, 3).unwrap();
            let model = snap.gp.as_ref().unwrap();
            let (din, dout) = (model.input_dim(), model.output_dim());
            let mut batch = MeanBatch::new(model, 64);
            for n in [1, 2, 5, 64] {
                let xs = inputs(n, din, n as u64);
                let mut out = vec![0.0; n * dout];
                assert_eq!(model.predict_mean_batch(&xs, &mut batch, &mut out), Ok(n));
                let mut scratch = vec![0.0; model.feature_dim()];
                let mut one = vec![0.0; dout];
                for (b, x) in xs.chunks_exact(din).enumerate() {
                    model.predict_mean_into(x, &mut scratch, &mut one);
                    for (o, gp) in model.outputs.iter().enumerate() {
                        let scale = gp.mean_term_scale(&scratch).max(gp.mean.abs());
                        let got = out[b * dout + o];
                        assert!(
                            (got - one[o]).abs() <= 1e-12 * scale.max(1e-300),
                            "obs {obs} m {m} n {n} row {b} output {o}: {got} vs {}",
                            one[o]
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn an_input_on_an_inducing_point_is_not_cancelled_below_zero() {
        // The expanded distance of a point to itself rounds to a tiny negative number or
        // zero; clamped, the kernel there is exactly 1 and the mean stays finite.
        let snap = synthetic_snapshot(MonitorKind::GpAction, 3, 1, 10, 5).unwrap();
        let model = snap.gp.as_ref().unwrap();
        let gp = &model.outputs[0];
        let f = model.feature_dim();
        // A raw input whose standardised features are inducing point 0.
        let st = &model.standardizer;
        let mut x = vec![0.0; st.input_dim()];
        for (k, &c) in st.columns.iter().enumerate() {
            x[c] = gp.inducing[k] * st.std[k] + st.mean[k];
        }
        let mut batch = MeanBatch::new(model, 4);
        let mut out = [0.0];
        model.predict_mean_batch(&x, &mut batch, &mut out).unwrap();
        let mut scratch = vec![0.0; f];
        let mut one = [0.0];
        model.predict_mean_into(&x, &mut scratch, &mut one);
        assert!(out[0].is_finite());
        assert!((out[0] - one[0]).abs() <= 1e-12 * gp.mean_term_scale(&scratch));
    }
}

#[cfg(test)]
mod shape_tests {
    use super::*;
    use crate::model::{MonitorKind, synthetic_snapshot};

    #[test]
    fn shapes_that_do_not_fit_are_refused() {
        let snap = synthetic_snapshot(MonitorKind::GpAction, 3, 1, 10, 5).unwrap();
        let model = snap.gp.as_ref().unwrap();
        let mut batch = MeanBatch::new(model, 2);
        let mut out = [0.0; 3];
        assert!(
            model
                .predict_mean_batch(&[0.0; 7], &mut batch, &mut out)
                .is_err()
        );
        assert!(
            model
                .predict_mean_batch(&[0.0; 18], &mut batch, &mut out)
                .is_err()
        );
        assert!(
            model
                .predict_mean_batch(&[0.0; 12], &mut batch, &mut out[..1])
                .is_err()
        );
        let other = synthetic_snapshot(MonitorKind::GpAction, 5, 1, 10, 5).unwrap();
        let mut wrong = MeanBatch::new(other.gp.as_ref().unwrap(), 2);
        assert!(
            model
                .predict_mean_batch(&[0.0; 6], &mut wrong, &mut out)
                .is_err()
        );
        assert_eq!(
            model.predict_mean_batch(&[0.0; 12], &mut batch, &mut out),
            Ok(2)
        );
    }
}
