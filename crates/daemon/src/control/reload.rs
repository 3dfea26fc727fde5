//! Reload (SIGHUP or `POST /reload`): re-read the configuration and every model snapshot.
//! Each monitor is judged on its own: one whose new model fails to load keeps serving the old
//! one and the report says why; unchanged monitors keep their pipelines' state.

use std::sync::Arc;

use serde::Serialize;

use crate::config::Config;
use crate::engine::monitor_def::{self, MonitorDef};

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MonitorReport {
    pub monitor: String,
    /// `unchanged`, `reloaded`, `added`, `removed` or `failed`.
    pub result: &'static str,
    pub model_id: Option<String>,
    pub previous_model_id: Option<String>,
    pub error: Option<String>,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReloadReport {
    /// Everything asked for was applied.
    pub ok: bool,
    /// The configuration itself could not be read: nothing changed.
    pub error: Option<String>,
    pub monitors: Vec<MonitorReport>,
    /// Sections that changed but only take effect at restart.
    pub needs_restart: Vec<&'static str>,
}

impl ReloadReport {
    pub fn failed(error: String) -> Self {
        Self {
            ok: false,
            error: Some(error),
            monitors: Vec::new(),
            needs_restart: Vec::new(),
        }
    }

    /// One line for logs and systemd's status.
    pub fn summary(&self) -> String {
        if let Some(e) = &self.error {
            return format!("reload failed: {e}");
        }
        let parts: Vec<String> = self
            .monitors
            .iter()
            .map(|m| match &m.error {
                Some(e) => format!("{}: {} ({e})", m.monitor, m.result),
                None => format!("{}: {}", m.monitor, m.result),
            })
            .collect();
        let mut s = format!(
            "reload {}: {}",
            if self.ok { "ok" } else { "partial" },
            parts.join(", ")
        );
        if !self.needs_restart.is_empty() {
            s.push_str(&format!(
                "; needs restart: {}",
                self.needs_restart.join(", ")
            ));
        }
        s
    }
}

/// What a reload makes of a new configuration: the monitors to swap in, the configuration to
/// keep (the new one with the restart-only sections as they run) and the report.
pub struct Plan {
    pub monitors: Vec<Arc<MonitorDef>>,
    pub config: Config,
    pub report: ReloadReport,
}

/// A reloaded GP model must take the agents the running one serves: their observation and
/// action sizes are the running model's (a step of other sizes is rejected), so a model of
/// other dimensions would reject every step while the reload reported success. Changing the
/// dimensions is a restart (or a monitor under a new name).
fn fits_its_agents(
    index: usize,
    previous: Option<&Arc<MonitorDef>>,
    def: MonitorDef,
) -> Result<MonitorDef, monitor_def::LoadError> {
    let Some(p) = previous else { return Ok(def) };
    let (old, new) = (&p.model.snapshot, &def.model.snapshot);
    let gp = |s: &envdrift_core::model::ModelSnapshot| s.gp.is_some();
    if gp(old) && gp(new) && (old.obs_dim, old.action_dim) != (new.obs_dim, new.action_dim) {
        return Err(monitor_def::LoadError {
            index,
            name: def.name.clone(),
            key: "model".into(),
            cause: Box::new(monitor_def::LoadCause::Dimensions {
                running: (old.obs_dim, old.action_dim),
                new: (new.obs_dim, new.action_dim),
            }),
        });
    }
    Ok(def)
}

/// Plans a reload from the running configuration and monitors. Blocking (reads model files).
pub fn plan(running: &Config, old: &[Arc<MonitorDef>], mut new: Config) -> Plan {
    let mut out = Vec::new();
    let mut reports = Vec::new();
    for (i, cfg) in new.monitors.iter().enumerate() {
        let previous = old.iter().find(|m| m.name == cfg.name);
        let previous_model_id = previous.map(|m| m.model.id.clone());
        let loaded = monitor_def::load_reusing(i, cfg, previous.map(|p| &**p))
            .and_then(|def| fits_its_agents(i, previous, def));
        match loaded {
            Ok(def) => {
                let (result, def) = match previous {
                    // The detector too: a model file recalibrated in place keeps its id.
                    Some(p)
                        if p.config == *cfg
                            && p.model.id == def.model.id
                            && p.detector == def.detector =>
                    {
                        ("unchanged", Arc::clone(p))
                    }
                    Some(_) => ("reloaded", Arc::new(def)),
                    None => ("added", Arc::new(def)),
                };
                reports.push(MonitorReport {
                    monitor: cfg.name.clone(),
                    result,
                    model_id: Some(def.model.id.clone()),
                    previous_model_id,
                    error: None,
                });
                out.push(def);
            }
            Err(e) => {
                tracing::error!(monitor = %cfg.name, error = %e, "reload: keeping the old model");
                if let Some(p) = previous {
                    out.push(Arc::clone(p));
                }
                reports.push(MonitorReport {
                    monitor: cfg.name.clone(),
                    result: "failed",
                    model_id: previous_model_id.clone(),
                    previous_model_id,
                    error: Some(e.to_string()),
                });
            }
        }
    }
    for m in old {
        if !new.monitors.iter().any(|c| c.name == m.name) {
            reports.push(MonitorReport {
                monitor: m.name.clone(),
                result: "removed",
                model_id: None,
                previous_model_id: Some(m.model.id.clone()),
                error: None,
            });
        }
    }
    let mut needs_restart = new.keep_restart_only(running);
    // The Zenoh subscriptions follow the monitors' patterns, but only at start.
    let keys =
        |c: &Config| crate::ingest::shard::subscriptions(&c.bus.prefix, &c.subscribed_patterns());
    if keys(&new) != keys(running) {
        needs_restart.push("subscriptions (the monitors' agent patterns)");
    }
    let ok = reports.iter().all(|r| r.result != "failed");
    Plan {
        monitors: out,
        config: new,
        report: ReloadReport {
            ok,
            error: None,
            monitors: reports,
            needs_restart,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(pattern: &str) -> Config {
        let text = format!(
            "[[monitor]]\nname = \"r\"\nagents = [\"{pattern}\"]\navg_reward = {{ window = 5, mu = 0.0, sigma = 1.0 }}\ndetector = {{ kind = \"adwin\" }}\n"
        );
        Config::from_toml(&text, None, Vec::new()).unwrap()
    }

    #[test]
    fn a_reload_that_changes_the_subscriptions_says_it_needs_a_restart() {
        let running = config("arm-*");
        let old = monitor_def::load_all(&running.monitors).unwrap();
        let same = plan(&running, &old, config("arm-*"));
        assert!(same.report.needs_restart.is_empty(), "{:?}", same.report);
        let wider = plan(&running, &old, config("*"));
        assert_eq!(
            wider.report.needs_restart,
            ["subscriptions (the monitors' agent patterns)"]
        );
        // The monitor itself is still applied: its new pattern matches agents already received.
        assert!(wider.report.ok);
    }
}
