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
