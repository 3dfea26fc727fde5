//! Reset, reload and resolving an incident: what the HTTP handlers and the signal loop ask of
//! a running daemon. The commands go to the processing thread, which applies them between
//! messages.

pub mod budget;
pub mod preflight;
pub mod reload;

use std::sync::mpsc;
use std::sync::{Arc, Mutex};

use tokio::sync::oneshot;

use crate::config::{Config, ConfigError};
use crate::control::reload::ReloadReport;
use crate::engine::Command;
use crate::engine::monitor_def::MonitorDef;
use crate::metrics::{self, Metrics, ModelInfo};
use crate::systemd;

/// Why a reload had no configuration to apply (nothing changed).
#[derive(Debug, thiserror::Error)]
pub enum ReloadError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("the daemon was started without a configuration file")]
    NoFile,
    #[error("reload task failed: {0}")]
    Task(#[from] tokio::task::JoinError),
}

/// What reset and reload need, shared by HTTP handlers and the signal loop.
pub struct Control {
    commands: Mutex<mpsc::Sender<Command>>,
    /// The configuration in force and the monitors made from it.
    state: tokio::sync::Mutex<(Config, Vec<Arc<MonitorDef>>)>,
    metrics: Metrics,
}

impl Control {
    pub(super) fn new(
        commands: mpsc::Sender<Command>,
        config: Config,
        monitors: Vec<Arc<MonitorDef>>,
        metrics: Metrics,
    ) -> Self {
        Self {
            commands: Mutex::new(commands),
            state: tokio::sync::Mutex::new((config, monitors)),
            metrics,
        }
    }

    /// Fresh detectors for one agent. `None` when the daemon is stopping.
    pub async fn reset(&self, agent: String) -> Option<bool> {
        let (reply, rx) = oneshot::channel();
        self.send(Command::Reset { agent, reply })?;
        rx.await.ok()
    }

    /// Ends an open incident (`POST /incidents/<id>/resolve`): the resolved record, or
    /// `Some(None)` when it is not open any more; `None` when the daemon is stopping.
    pub async fn resolve_incident(
        &self,
        agent: String,
        monitor: String,
        id: u64,
    ) -> Option<Option<crate::outlet::incidents::Incident>> {
        let (reply, rx) = oneshot::channel();
        self.send(Command::ResolveIncident {
            agent,
            monitor,
            id,
            reply,
        })?;
        rx.await.ok()
    }

    fn send(&self, cmd: Command) -> Option<()> {
        let tx = self.commands.lock().unwrap_or_else(|p| p.into_inner());
        tx.send(cmd).ok()
    }

    /// The configuration in force and its monitors.
    pub async fn state(&self) -> (Config, Vec<Arc<MonitorDef>>) {
        self.state.lock().await.clone()
    }

    /// Swaps in `new` for the running monitor `from` (a daily budget's recalibration), as a
    /// reload would. `false` when `from` is no longer running (a reload replaced it while the
    /// calibration ran: the new one is judged afresh) or the daemon is stopping.
    pub async fn replace_monitor(&self, from: &Arc<MonitorDef>, new: MonitorDef) -> bool {
        let mut state = self.state.lock().await;
        let Some(i) = state.1.iter().position(|m| Arc::ptr_eq(m, from)) else {
            return false;
        };
        let mut monitors = state.1.clone();
        monitors[i] = Arc::new(new);
        let (reply, rx) = oneshot::channel();
        let sent = self.send(Command::Swap {
            monitors: monitors.clone(),
            reply,
        });
        if sent.is_none() || rx.await.is_err() {
            return false;
        }
        set_model_info(&self.metrics, &state.1, &monitors);
        state.1 = monitors;
        true
    }

    /// Re-reads the configuration file the daemon was started with, and every model.
    pub async fn reload(&self) -> ReloadReport {
        let source = self.state.lock().await.0.source.clone();
        let new = match source {
            Some(path) => match tokio::task::spawn_blocking(move || Config::load(&path)).await {
                Ok(r) => r.map_err(ReloadError::Config),
                Err(e) => Err(ReloadError::Task(e)),
            },
            None => Err(ReloadError::NoFile),
        };
        self.reload_with(new).await
    }

    /// Applies a new configuration (or reports why there is none).
    pub async fn reload_with(&self, new: Result<Config, ReloadError>) -> ReloadReport {
        systemd::reloading();
        let mut state = self.state.lock().await;
        let report = match new {
            Err(e) => {
                tracing::error!(error = %e, "reload: configuration not applied");
                ReloadReport::failed(e.to_string())
            }
            Ok(new) => {
                let (running, old) = (state.0.clone(), state.1.clone());
                let planned =
                    tokio::task::spawn_blocking(move || reload::plan(&running, &old, new)).await;
                match planned {
                    Err(e) => ReloadReport::failed(ReloadError::Task(e).to_string()),
                    Ok(plan) => {
                        let (reply, rx) = oneshot::channel();
                        let sent = self.send(Command::Swap {
                            monitors: plan.monitors.clone(),
                            reply,
                        });
                        if sent.is_none() || rx.await.is_err() {
                            ReloadReport::failed("the daemon is stopping".into())
                        } else {
                            set_model_info(&self.metrics, &state.1, &plan.monitors);
                            *state = (plan.config, plan.monitors);
                            plan.report
                        }
                    }
                }
            }
        };
        let result = match (&report.error, report.ok) {
            (Some(_), _) => "failed",
            (None, true) => "ok",
            (None, false) => "partial",
        };
        self.metrics
            .reloads
            .get_or_create(&metrics::ReloadResult {
                result: result.into(),
            })
            .inc();
        let summary = report.summary();
        tracing::info!("{summary}");
        systemd::reloaded(&summary);
        report
    }
}

fn model_labels(m: &MonitorDef) -> ModelInfo {
    ModelInfo {
        monitor: m.name.clone(),
        model_id: m.model.id.clone(),
        kind: m.kind_name(),
    }
}

pub(super) fn set_model_info(metrics: &Metrics, old: &[Arc<MonitorDef>], new: &[Arc<MonitorDef>]) {
    for m in old {
        metrics.model_info.remove(&model_labels(m));
    }
    for m in new {
        metrics.model_info.get_or_create(&model_labels(m)).set(1);
    }
    metrics.zero_incidents(new.iter().map(|m| m.name.as_str()));
}
