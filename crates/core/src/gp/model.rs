use serde::{Deserialize, Serialize};

use super::{GpError, SparseGp, Standardizer};

/// A multi-output regression model: the input standardiser and one independent sparse GP per
/// output dimension (no coregionalisation, as in the paper).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GpModel {
    pub standardizer: Standardizer,
    pub outputs: Vec<SparseGp>,
}

impl GpModel {
    pub fn new(standardizer: Standardizer, outputs: Vec<SparseGp>) -> Result<Self, GpError> {
        let m = Self {
            standardizer,
            outputs,
        };
        m.validate()?;
        Ok(m)
    }

    pub fn validate(&self) -> Result<(), GpError> {
        self.standardizer.validate()?;
        if self.outputs.is_empty() {
            return Err(GpError::Invalid("the model has no outputs".into()));
        }
        for gp in &self.outputs {
            gp.validate()?;
            if gp.input_dim() != self.feature_dim() {
                return Err(GpError::Dimension {
                    what: "GP input dimension",
                    expected: self.feature_dim(),
                    got: gp.input_dim(),
                });
            }
        }
        Ok(())
    }

    /// Width of the raw input vector (the monitor's `gp_example` input).
    pub fn input_dim(&self) -> usize {
        self.standardizer.input_dim()
    }

    /// Width of the standardised feature vector the GPs read: the input columns that varied
    /// in training ([`Standardizer::dropped`] lists the others).
    pub fn feature_dim(&self) -> usize {
        self.standardizer.feature_dim()
    }

    /// The largest inducing set among the outputs: the scratch length
    /// [`GpModel::predict_mean_var_into`] needs.
    pub fn max_inducing(&self) -> usize {
        self.outputs
            .iter()
            .map(SparseGp::num_inducing)
            .max()
            .unwrap_or(0)
    }

    pub fn output_dim(&self) -> usize {
        self.outputs.len()
    }

    /// Predictive means for a raw (unstandardised) input. `scratch` (length at least
    /// `feature_dim`) receives the standardised features; `out` (length `output_dim`) the
    /// means. No allocation.
    #[inline]
    pub fn predict_mean_into(&self, x: &[f64], scratch: &mut [f64], out: &mut [f64]) {
        self.standardizer.apply_into(x, scratch);
        for (o, gp) in out.iter_mut().zip(&self.outputs) {
            *o = gp.predict_mean(scratch);
        }
    }

    /// Output `output`'s predictive mean at a raw input and its gradient with respect to the
    /// raw input (`grad`, length [`GpModel::input_dim`]) and to the standardised features
    /// (`grad_features`, length [`GpModel::feature_dim`]): the chain rule through the
    /// standardiser gives `d mu / d x_c = (d mu / d z_k) / std_k` for the column `c` that
    /// feature `k` reads, and 0 for the columns left out. The features' gradient is the
    /// change per training standard deviation of each input, which makes inputs of different
    /// units comparable (attribution ranks by it). `None` for an output the model lacks.
    /// Allocates one feature vector: for alarms, not the per-step path.
    pub fn predict_mean_grad(
        &self,
        output: usize,
        x: &[f64],
        grad: &mut [f64],
        grad_features: &mut [f64],
    ) -> Option<f64> {
        let gp = self.outputs.get(output)?;
        let s = &self.standardizer;
        let mut z = vec![0.0; s.feature_dim()];
        s.apply_into(x, &mut z);
        let mean = gp.predict_mean_grad(&z, grad_features);
        grad.fill(0.0);
        for ((&c, sd), g) in s.columns.iter().zip(&s.std).zip(grad_features.iter()) {
            if let Some(slot) = grad.get_mut(c) {
                *slot = g / sd;
            }
        }
        Some(mean)
    }

    /// Predictive means and latent variances for a raw input, allocating nothing: `scratch`
    /// as for [`GpModel::predict_mean_into`], `kbuf` at least [`GpModel::max_inducing`] long,
    /// `mean` and `var` of length `output_dim`. The scores that weigh errors by the model's
    /// own uncertainty use this; it costs `m^2` more flops per output than the mean alone.
    #[inline]
    pub fn predict_mean_var_into(
        &self,
        x: &[f64],
        scratch: &mut [f64],
        kbuf: &mut [f64],
        mean: &mut [f64],
        var: &mut [f64],
    ) {
        self.standardizer.apply_into(x, scratch);
        for ((m, v), gp) in mean.iter_mut().zip(var.iter_mut()).zip(&self.outputs) {
            (*m, *v) = gp.predict_mean_var(scratch, kbuf);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::SeArd;

    /// A model of two outputs on four raw columns, column 2 left out as constant, with a
    /// standardiser that is not the identity: the raw gradient must match central finite
    /// differences of the raw-input prediction, and the features' gradient be the raw one
    /// times each column's standard deviation.
    #[test]
    fn the_raw_input_gradient_matches_finite_differences() {
        let standardizer = Standardizer {
            input_dim: 4,
            columns: vec![0, 1, 3],
            mean: vec![0.5, -1.0, 2.0],
            std: vec![2.0, 0.5, 3.0],
        };
        let output = |seed: f64| {
            let z: Vec<f64> = (0..15)
                .map(|i| ((i as f64 + seed) * 0.77).sin() * 1.5)
                .collect();
            let q_mean: Vec<f64> = (0..5).map(|i| ((i as f64 + seed) * 1.3).cos()).collect();
            let mut q_cov = vec![0.0; 25];
            for i in 0..5 {
                q_cov[i * 5 + i] = 1e-3;
            }
            SparseGp::new(
                SeArd::new(1.2 + seed, vec![0.8, 1.5, 0.6]).unwrap(),
                0.3,
                0.01,
                None,
                z,
                q_mean,
                q_cov,
            )
            .unwrap()
        };
        let model = GpModel::new(standardizer, vec![output(0.0), output(0.4)]).unwrap();
        let mut scratch = [0.0; 3];
        let mut means = [0.0; 2];
        let mut predict = |x: &[f64], j: usize| {
            model.predict_mean_into(x, &mut scratch, &mut means);
            means[j]
        };
        let (mut grad, mut features) = ([0.0; 4], [0.0; 3]);
        for x in [[0.1, -0.8, 7.0, 3.5], [2.0, -1.4, -3.0, 0.0]] {
            for j in 0..2 {
                let mean = model
                    .predict_mean_grad(j, &x, &mut grad, &mut features)
                    .unwrap();
                assert!((mean - predict(&x, j)).abs() < 1e-12);
                for (c, g) in grad.iter().enumerate() {
                    let h = 1e-6;
                    let (mut up, mut down) = (x, x);
                    up[c] += h;
                    down[c] -= h;
                    let fd = (predict(&up, j) - predict(&down, j)) / (2.0 * h);
                    assert!(
                        (g - fd).abs() < 1e-7 * fd.abs().max(1.0),
                        "{x:?} out {j} col {c}: {g} vs {fd}"
                    );
                }
                assert_eq!(grad[2], 0.0, "a column left out has no influence");
                for (k, &c) in model.standardizer.columns.iter().enumerate() {
                    let want = grad[c] * model.standardizer.std[k];
                    assert!((features[k] - want).abs() < 1e-12);
                }
            }
        }
        assert!(
            model
                .predict_mean_grad(2, &[0.0; 4], &mut grad, &mut features)
                .is_none()
        );
    }
}
