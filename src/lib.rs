//! envdrift watches deployed reinforcement-learning agents and raises an alarm when the
//! environment they act in drifts, using the GPAction method: a sparse variational Gaussian
//! process trained offline predicts the action `A_t` from `(S_t, S_{t+1} - S_t)`; online, the
//! squared error between predicted and actual action is normalised with reference statistics
//! and fed to a drift detector.
//!
//! # Map of the crate
//!
//! This crate is the binary (the CLI) and a facade: each module below is one of the
//! workspace's layer crates, re-exported under the name it has always had, so `envdrift::gp`
//! is `envdrift_core::gp`. The numeric core (`envdrift-core`) does no I/O and knows nothing
//! of tokio or Zenoh:
//!
//! - [`data`]: the transition (one step of an agent) and the JSON Lines transition file used for
//!   training data, replays and recordings.
//! - [`gp`]: the SE-ARD kernel, the input standardiser and sparse-GP prediction from a cache
//!   precomputed at load.
//! - [`detect`]: the drift detectors (Page-Hinkley, ADWIN, KSWIN, Prob CUSUM) behind one trait.
//! - [`model`]: the model snapshot: what a trained monitor is, and its versioned file format.
//! - [`monitor`]: monitors turn a transition into a score (GPAction, GPState, AveStepRew); the
//!   normaliser and the per-agent [`monitor::Pipeline`] that joins monitor and detector.
//! - [`calibrate`]: false alarms at the rate the operator chooses: each detector's threshold
//!   set by an episode bootstrap of undrifted reference data through the real pipeline, and
//!   the rule that picks a monitor's detector parameters (explicit, calibrated or default).
//!
//! The offline work (`envdrift-offline`):
//!
//! - [`train`]: the offline fit of the sparse GP (collapsed variational bound, analytic
//!   gradients, L-BFGS).
//! - [`sim`]: simulated environments and fixed controllers, for demos, tests and load.
//! - [`eval`]: the paper's experiment over a data source (the simulator or recorded gymnasium
//!   runs) and its metrics (false alarms, delay, normalised score, ranks, AUC).
//! - [`report`]: the evaluation as a report a person reads: Table II and III beside the
//!   published values, ranks with Friedman and Nemenyi, CD diagrams and score figures (SVG),
//!   one index.html.
//! - [`wire`]: the wire protocol: keys, the JSON messages, the binary step batch, the step
//!   check and the rejection reasons. One module for the daemon and every publisher.
//!
//! The daemon layer (`envdrift-daemon`, `envdrift-publisher`; feature `daemon`, on by
//! default) depends on the core, never the reverse:
//!
//! - `daemon`: `run(config, signals)`: Zenoh ingest, HTTP endpoints, Prometheus metrics, the
//!   durable alarm log and systemd integration.
//! - `publisher`: the agent side of the protocol (`loadgen` and `demo` publish with it).
//!
//! ```text
//! Zenoh sample -> wire decode -> join (state t + action t + state t+1) -> Pipeline
//!     (Monitor::score -> Normaliser -> Detector) -> Alarm -> log + Zenoh + metrics + HTTP
//! transition file (JSONL) -> the same Pipeline (replay)     model file <- train <- JSONL
//! ```

pub use envdrift_core::{calibrate, data, detect, gp, model, monitor, spec, wire};
pub use envdrift_offline::{eval, report, sim, train};

#[cfg(feature = "daemon")]
pub use envdrift_daemon as daemon;
#[cfg(feature = "daemon")]
pub use envdrift_publisher as publisher;
