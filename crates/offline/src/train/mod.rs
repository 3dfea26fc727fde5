//! The offline fit of the sparse GP monitors (the paper's offline stage), without Python.
//!
//! - [`bound`]: the collapsed (Titsias) variational bound and its gradient with respect to
//!   `Kmm`, `Kmn` and the `Knn` diagonal, noise and mean; the optimal `q(u)`.
//! - [`kernel_grad`]: the SE-ARD matrices and the chain rule to log-lengthscales,
//!   log-outputscale and the inducing inputs.
//! - [`objective`]: one output's objective over a flat, log-space parameter vector.
//! - [`kmeans`]: seeded k-means++ initial inducing inputs.
//! - [`optimize`]: L-BFGS with a strong-Wolfe line search.
//! - [`fit`]: one output's fit and a whole model's.
//! - [`dataset`]: GP inputs and targets from transitions, the in-order 80/20 split.
//! - [`trainer`]: transitions to a model snapshot with held-out metrics and reference
//!   statistics.
//!
//! See `docs/training.md`.

pub mod blocks;
pub mod bound;
pub mod dataset;
pub mod fit;
pub mod kernel_grad;
pub mod kmeans;
pub mod objective;
pub mod optimize;
pub mod trainer;

pub use fit::{FitOptions, OutputReport, Progress, ValidationOptions, ValidationReport};
pub use optimize::{LbfgsOptions, LbfgsOptionsError, Stop};
pub use trainer::{
    ReferenceSource, Scoring, TrainConfig, TrainOutcome, TrainReport, train, with_scoring,
};

use envdrift_core::gp::GpError;
use envdrift_core::model::SnapshotError;

/// Why a model could not be trained. Each names what is wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    #[error("the training data holds no transitions")]
    EmptyData,
    #[error("{0} is not a GP monitor; only gp-action and gp-state are trained")]
    NotAGpMonitor(String),
    #[error("row {row}: {field} has {got} values, expected {expected} (as in the first row)")]
    Dimension {
        row: usize,
        field: &'static str,
        expected: usize,
        got: usize,
    },
    #[error("row {row}: {field}[{index}] is not a finite number")]
    NonFinite {
        row: usize,
        field: &'static str,
        index: usize,
    },
    #[error("too few rows: {rows} {what}; need at least {needed}")]
    TooFewRows {
        rows: usize,
        needed: usize,
        what: &'static str,
    },
    #[error(
        "every GP input column is constant in the training rows (column {column}, {name}, among them); record more varied data"
    )]
    ConstantInput { column: usize, name: String },
    #[error("optimiser options: {0}")]
    Optimiser(#[from] optimize::LbfgsOptionsError),
    #[error("choosing inducing points: {0}")]
    KMeans(#[from] kmeans::KMeansError),
    #[error("{}: {source}", match output { Some(j) => format!("fitting output {j}"), None => "fitting".to_string() })]
    Gp {
        output: Option<usize>,
        #[source]
        source: GpError,
    },
    #[error("reference statistics: {0}")]
    Reference(String),
    #[error("building the snapshot: {0}")]
    Snapshot(#[source] SnapshotError),
    #[error("{0}")]
    Invalid(String),
}
