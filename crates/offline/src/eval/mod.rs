//! The paper's evaluation protocol as pure functions: per-run false alarms and delay, the
//! block-normalised score, the ranking of methods, and the AUC ablation.
//!
//! A production run drifts at a known step. False alarms `F` are alarms before it; the delay
//! `D` is the first alarm at or after it minus the drift step, or a fixed penalty (4000 in the
//! paper) when there is none. Within a block (one environment and detector: all runs of all
//! methods) `F` and `D` are z-scored (sample sd) and averaged into `S`; lower is better.
//! Methods are then ranked per run (1 = best, ties averaged) and the ranks averaged; the
//! Friedman statistic says whether the ranks differ more than chance.

mod attribution;
mod metrics;
mod protocol;
mod ranking;
mod results;
mod source;
mod variant;

pub use attribution::{AttributionSummary, TOP_INPUTS, attributions_at, summarize};
pub use metrics::{RunOutcome, auc, normalised_scores, run_outcome};
pub use protocol::{
    LabelChoice, MISSED_DELAY, ProtocolConfig, ProtocolError, ProtocolProgress, run_protocol,
};
pub use ranking::{FriedmanResult, average_ranks, friedman};
pub use results::{
    BlockReport, EvalReport, GP_METHODS, METHODS, MethodReport, ModelFit, RealizedRate, Trace,
    VariantReport,
};
pub use source::{
    DataSource, Manifest, ManifestModel, ModelData, RECORDING_FORMAT, RecordingSource, SimSource,
};
pub use variant::Variant;
