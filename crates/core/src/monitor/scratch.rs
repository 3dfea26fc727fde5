//! Scratch for scoring many transitions at once ([`super::Monitor::score_many`]), owned by the
//! caller rather than by each monitor.
//!
//! A batched GP prediction needs buffers of about `B x m` doubles (64 x 104 for a 100-point
//! model: 53 KiB with the rest). A daemon holds one monitor per agent and model, so scratch
//! kept in the monitors would cost that per agent (50 MiB at 1,000 agents) for buffers only one
//! thread uses at a time. Kept here, one per worker thread serves every agent: one buffer set
//! per distinct model shape, made on first use.

use crate::gp::{BATCH_INPUTS, GpModel, MeanBatch};

/// Reusable buffers for [`super::Monitor::score_many`]: after each model shape has been seen
/// once, scoring allocates nothing.
#[derive(Debug, Clone, Default)]
pub struct ScoreScratch {
    /// One per distinct (model shape, input width, output width); a handful at most, so a
    /// linear search finds them.
    gp: Vec<GpBatch>,
}

impl ScoreScratch {
    pub fn new() -> Self {
        Self::default()
    }

    /// The buffers for a model of `gp`'s shape with `din` inputs and `dout` outputs, made the
    /// first time that shape is asked for.
    pub(super) fn gp_batch(&mut self, gp: &GpModel, din: usize, dout: usize) -> &mut GpBatch {
        let at = self
            .gp
            .iter()
            .position(|b| b.din == din && b.dout == dout && b.mean.fits(gp));
        let at = match at {
            Some(i) => i,
            None => {
                self.gp.push(GpBatch::new(gp, din, dout));
                self.gp.len() - 1
            }
        };
        &mut self.gp[at]
    }

    /// How many shapes it holds buffers for.
    pub fn shapes(&self) -> usize {
        self.gp.len()
    }
}

/// One batch's rows for a GP monitor: inputs, targets and predictions, row-major, and which
/// transition of the chunk each row is.
#[derive(Debug, Clone)]
pub(super) struct GpBatch {
    pub(super) mean: MeanBatch,
    din: usize,
    dout: usize,
    pub(super) inputs: Vec<f64>,
    pub(super) targets: Vec<f64>,
    pub(super) predicted: Vec<f64>,
    pub(super) rows: Vec<usize>,
}

impl GpBatch {
    fn new(gp: &GpModel, din: usize, dout: usize) -> Self {
        Self {
            mean: MeanBatch::new(gp, BATCH_INPUTS),
            din,
            dout,
            inputs: vec![0.0; BATCH_INPUTS * din],
            targets: vec![0.0; BATCH_INPUTS * dout],
            predicted: vec![0.0; BATCH_INPUTS * dout],
            rows: Vec::with_capacity(BATCH_INPUTS),
        }
    }
}
