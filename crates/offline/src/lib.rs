//! envdrift's offline work, on top of [`envdrift_core`]: what happens before a model is
//! deployed and when methods are compared, never in the daemon.
//!
//! - [`train`]: the offline fit of the sparse GP (collapsed variational bound, analytic
//!   gradients, L-BFGS).
//! - [`sim`]: simulated environments and fixed controllers, for demos, tests and load.
//! - [`eval`]: the paper's experiment over a data source (the simulator or recorded gymnasium
//!   runs) and its metrics (false alarms, delay, normalised score, ranks, AUC).
//! - [`report`]: the evaluation as a report a person reads: Table II and III beside the
//!   published values, ranks with Friedman and Nemenyi, CD diagrams and score figures (SVG),
//!   one index.html.

pub mod eval;
pub mod report;
pub mod sim;
pub mod train;
