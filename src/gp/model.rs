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
            if gp.input_dim() != self.input_dim() {
                return Err(GpError::Dimension {
                    what: "GP input dimension",
                    expected: self.input_dim(),
                    got: gp.input_dim(),
                });
            }
        }
        Ok(())
    }

    pub fn input_dim(&self) -> usize {
        self.standardizer.dim()
    }

    pub fn output_dim(&self) -> usize {
        self.outputs.len()
    }

    /// Predictive means for a raw (unstandardised) input. `scratch` (length `input_dim`)
    /// receives the standardised input; `out` (length `output_dim`) the means. No allocation.
    #[inline]
    pub fn predict_mean_into(&self, x: &[f64], scratch: &mut [f64], out: &mut [f64]) {
        self.standardizer.apply_into(x, scratch);
        for (o, gp) in out.iter_mut().zip(&self.outputs) {
            *o = gp.predict_mean(scratch);
        }
    }
}
