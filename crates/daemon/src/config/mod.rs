//! The daemon's TOML configuration: parsed strictly (unknown keys are errors), overridden by
//! `ENVDRIFT_<SECTION>_<KEY>` environment variables, and validated as a whole so that a bad
//! value is reported at start with the key it came from.

use std::path::{Path, PathBuf};
use std::time::Duration;

use serde::Deserialize;

use envdrift_core::monitor::{ModelSource, SourceError};
use envdrift_core::wire::{is_name, is_name_char};

mod env;
mod monitor;
mod sections;

use env::apply_env;
pub use env::override_variables;
use monitor::check_per_day;
pub use monitor::{DailyBudget, MonitorConfig};
pub use sections::{
    AlarmsConfig, BusConfig, CheckpointConfig, DEFAULT_CHECKPOINT_FILE, DEFAULT_MAX_DAILY_EVERY,
    FleetConfig, HttpConfig, LimitsConfig, ZenohConfig, ZenohMode,
};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: {message}")]
    Parse { path: String, message: String },
    #[error("{key}: {reason}")]
    Invalid { key: String, reason: String },
}

/// The largest `limits.max_message_bytes`: Zenoh is told to reassemble messages up to 16
/// times the limit (so oversized ones can still be counted), which must stay modest.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;

/// Whose fault a value that does not read is, said so: the file's, with the line, column and
/// the line itself (the file read alone, where toml keeps its positions); or, when the file
/// alone reads, the environment variable whose override broke it.
fn read_error(
    text: &str,
    shown: &str,
    applied: &[env::Applied],
    e: &toml::de::Error,
) -> ConfigError {
    match toml::from_str::<Config>(text) {
        Err(in_file) => ConfigError::Parse {
            path: shown.to_string(),
            message: in_file.to_string().trim_end().to_string(),
        },
        Ok(_) => {
            let message = e.to_string();
            let by = applied
                .iter()
                .find(|a| message.contains(&format!("`{}`", a.key)))
                .or(applied.first());
            match by {
                Some(a) => invalid(
                    a.var.clone(),
                    format!(
                        "`{}`: {} (it overrides `{}` of {shown})",
                        a.value,
                        message.lines().next().unwrap_or_default().trim(),
                        a.key
                    ),
                ),
                None => ConfigError::Parse {
                    path: shown.to_string(),
                    message,
                },
            }
        }
    }
}

fn invalid(key: impl Into<String>, reason: impl Into<String>) -> ConfigError {
    ConfigError::Invalid {
        key: key.into(),
        reason: reason.into(),
    }
}

/// The whole daemon configuration. See `config/envdrift.toml` for the documented example.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    #[serde(default)]
    pub zenoh: ZenohConfig,
    #[serde(default)]
    pub bus: BusConfig,
    #[serde(default)]
    pub http: HttpConfig,
    #[serde(default)]
    pub alarms: AlarmsConfig,
    #[serde(default)]
    pub limits: LimitsConfig,
    #[serde(default)]
    pub fleet: FleetConfig,
    #[serde(default)]
    pub checkpoint: CheckpointConfig,
    #[serde(default, rename = "monitor")]
    pub monitors: Vec<MonitorConfig>,
    /// Where the configuration came from, so reload can read it again.
    #[serde(skip)]
    pub source: Option<PathBuf>,
}

impl Config {
    /// Reads `path`, applies the process environment's `ENVDRIFT_*` overrides and validates.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        Self::from_toml(&text, Some(path), std::env::vars())
    }

    /// Parses TOML text with the given environment; relative paths are resolved against the
    /// directory of `path` (the working directory when there is none).
    pub fn from_toml(
        text: &str,
        path: Option<&Path>,
        env: impl IntoIterator<Item = (String, String)>,
    ) -> Result<Self, ConfigError> {
        let shown = path.map_or_else(|| "<config>".to_string(), |p| p.display().to_string());
        let mut table: toml::Table = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: shown.clone(),
            message: e.to_string(),
        })?;
        let applied = apply_env(&mut table, env)?;
        let mut config: Config = match table.try_into() {
            Ok(c) => c,
            Err(e) => return Err(read_error(text, &shown, &applied, &e)),
        };
        let base = path
            .and_then(Path::parent)
            .map(Path::to_path_buf)
            .unwrap_or_default();
        config.resolve_paths(&base);
        config.source = path.map(Path::to_path_buf);
        config.validate()?;
        config.share_daily_budget();
        Ok(config)
    }

    /// `[alarms] false_alarms_per_day` goes to every monitor that states no budget of its own.
    fn share_daily_budget(&mut self) {
        let Some(per_day) = self.alarms.false_alarms_per_day else {
            return;
        };
        for m in &mut self.monitors {
            if m.false_alarm_every.is_none() && m.daily_budget.is_none() {
                m.daily_budget = Some(DailyBudget {
                    per_day,
                    shared: true,
                });
            }
        }
    }

    fn resolve_paths(&mut self, base: &Path) {
        let fix = |p: &mut PathBuf| {
            if p.is_relative() && !base.as_os_str().is_empty() {
                *p = base.join(&*p);
            }
        };
        if let Some(p) = self.zenoh.config_file.as_mut() {
            fix(p);
        }
        if let Some(p) = self.http.token_file.as_mut() {
            fix(p);
        }
        fix(&mut self.alarms.log);
        if let Some(p) = self.checkpoint.path.as_mut() {
            fix(p);
        }
        for m in &mut self.monitors {
            if let Some(p) = m.source.path_mut() {
                fix(p);
            }
        }
    }

    /// Checks every value; the error names the key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let ip = self.http.listen.ip();
        if !ip.is_loopback()
            && self.http.token.is_none()
            && self.http.token_file.is_none()
            && !self.http.allow_public
        {
            return Err(invalid(
                "http.listen",
                format!(
                    "{} is reachable beyond this machine and no http.token is set: anyone who can reach it reads every alarm, incident and agent (GET needs no token). Bind 127.0.0.1 (and put a proxy with authentication in front), set http.token (or token_file), or set http.allow_public = true if this is meant",
                    self.http.listen
                ),
            ));
        }
        if let Some(p) = self.http.probe_listen
            && p.port() != 0
            && p == self.http.listen
        {
            return Err(invalid(
                "http.probe_listen",
                format!("{p} is http.listen itself; give the probes an address of their own"),
            ));
        }
        for (key, list) in [
            ("zenoh.listen", &self.zenoh.listen),
            ("zenoh.connect", &self.zenoh.connect),
        ] {
            for (i, ep) in list.iter().enumerate() {
                check_endpoint(ep).map_err(|r| invalid(format!("{key}[{i}]"), r))?;
            }
        }
        if self.zenoh.mode == ZenohMode::Client && self.zenoh.connect.is_empty() {
            return Err(invalid(
                "zenoh.connect",
                "client mode needs at least one router endpoint to connect to",
            ));
        }
        check_prefix(&self.bus.prefix).map_err(|r| invalid("bus.prefix", r))?;
        if let Some(agents) = &self.bus.agents {
            if agents.is_empty() {
                return Err(invalid(
                    "bus.agents",
                    "needs at least one pattern (or leave it unset to use the monitors')",
                ));
            }
            for (j, p) in agents.iter().enumerate() {
                check_pattern(p).map_err(|r| invalid(format!("bus.agents[{j}]"), r))?;
            }
        }
        for (key, v) in [
            ("fleet.name", &self.fleet.name),
            ("fleet.member", &self.fleet.member),
        ] {
            if let Some(v) = v
                && !is_name(v)
            {
                return Err(invalid(
                    key,
                    format!("`{v}` must match [A-Za-z0-9_.-]{{1,128}}"),
                ));
            }
        }
        if self.fleet.member.is_some() && self.fleet.name.is_none() {
            return Err(invalid(
                "fleet.member",
                "is only meaningful with fleet.name (the fleet to join)",
            ));
        }
        if self.http.token.is_some() && self.http.token_file.is_some() {
            return Err(invalid(
                "http.token",
                "set either http.token or http.token_file, not both",
            ));
        }
        if let Some(t) = &self.http.token
            && t.trim().len() < 8
        {
            return Err(invalid("http.token", "must be at least 8 characters"));
        }
        let t = self.http.header_read_timeout;
        if t < Duration::from_millis(100) || t > Duration::from_secs(3600) {
            return Err(invalid(
                "http.header_read_timeout",
                format!(
                    "must be between 100ms and 1h, got {}",
                    humantime::format_duration(t)
                ),
            ));
        }
        if !(1..=65536).contains(&self.http.max_connections) {
            return Err(invalid(
                "http.max_connections",
                format!("must be in 1..=65536, got {}", self.http.max_connections),
            ));
        }
        if self.alarms.log.as_os_str().is_empty() {
            return Err(invalid("alarms.log", "must be a file path"));
        }
        if let Some(f) = self.alarms.false_alarms_per_day {
            check_per_day(f).map_err(|r| invalid("alarms.false_alarms_per_day", r))?;
        }
        let w = self.alarms.step_rate_window;
        if !(Duration::from_secs(1)..=Duration::from_secs(86_400)).contains(&w) {
            return Err(invalid(
                "alarms.step_rate_window",
                format!(
                    "must be between 1s and 24h, got {}",
                    humantime::format_duration(w)
                ),
            ));
        }
        for (key, v, min) in [
            ("alarms.memory", self.alarms.memory, 1),
            ("limits.max_agents", self.limits.max_agents, 1),
            ("limits.ingest_queue", self.limits.ingest_queue, 16),
            ("limits.sse_buffer", self.limits.sse_buffer, 1),
        ] {
            if v < min {
                return Err(invalid(key, format!("must be at least {min}, got {v}")));
            }
        }
        if self.limits.max_agents > 1_000_000 {
            return Err(invalid("limits.max_agents", "must be at most 1000000"));
        }
        let l = &self.limits;
        if !(1024..=MAX_MESSAGE_BYTES).contains(&l.max_message_bytes) {
            return Err(invalid(
                "limits.max_message_bytes",
                format!(
                    "must be between 1024 and {MAX_MESSAGE_BYTES} (64 MiB), got {}",
                    l.max_message_bytes
                ),
            ));
        }
        if l.ingest_queue_bytes < l.max_message_bytes {
            return Err(invalid(
                "limits.ingest_queue_bytes",
                format!(
                    "must hold at least one message of limits.max_message_bytes = {}, got {}",
                    l.max_message_bytes, l.ingest_queue_bytes
                ),
            ));
        }
        if !(1..=65535).contains(&l.max_dimension) {
            return Err(invalid(
                "limits.max_dimension",
                format!("must be between 1 and 65535, got {}", l.max_dimension),
            ));
        }
        if l.agent_idle_timeout < Duration::from_secs(1) {
            return Err(invalid(
                "limits.agent_idle_timeout",
                format!(
                    "must be at least 1s, got {}",
                    humantime::format_duration(l.agent_idle_timeout)
                ),
            ));
        }
        self.validate_checkpoint()?;
        if self.monitors.is_empty() {
            return Err(invalid(
                "monitor",
                "no [[monitor]] configured: the daemon would watch nothing",
            ));
        }
        let mut names = std::collections::HashSet::new();
        for (i, m) in self.monitors.iter().enumerate() {
            let key = format!("monitor[{i}]");
            if !is_name(&m.name) {
                return Err(invalid(
                    format!("{key}.name"),
                    format!("`{}` must match [A-Za-z0-9_.-]{{1,128}}", m.name),
                ));
            }
            if !names.insert(m.name.as_str()) {
                return Err(invalid(
                    format!("{key}.name"),
                    format!("`{}` is used by an earlier monitor", m.name),
                ));
            }
            if m.agents.is_empty() {
                return Err(invalid(
                    format!("{key}.agents"),
                    "needs at least one pattern",
                ));
            }
            for (j, p) in m.agents.iter().enumerate() {
                check_pattern(p).map_err(|r| invalid(format!("{key}.agents[{j}]"), r))?;
            }
            m.options
                .validate()
                .map_err(|e| invalid(format!("{key}.options"), e.to_string()))?;
            m.incidents
                .validate()
                .map_err(|e| invalid(format!("{key}.incidents"), e.to_string()))?;
            m.source.validate().map_err(|e| {
                invalid(
                    format!("{key}.{}", source_key(&m.source, &e)),
                    e.to_string(),
                )
            })?;
        }
        Ok(())
    }

    /// Where the checkpoint is kept, `None` when checkpoints are off.
    pub fn checkpoint_path(&self) -> Option<PathBuf> {
        let c = &self.checkpoint;
        c.enabled.then(|| {
            c.path
                .clone()
                .unwrap_or_else(|| self.alarms.log.with_file_name(DEFAULT_CHECKPOINT_FILE))
        })
    }

    fn validate_checkpoint(&self) -> Result<(), ConfigError> {
        let c = &self.checkpoint;
        if c.path.as_ref().is_some_and(|p| p.as_os_str().is_empty()) {
            return Err(invalid("checkpoint.path", "must be a file path"));
        }
        if self.checkpoint_path().as_ref() == Some(&self.alarms.log) {
            return Err(invalid(
                "checkpoint.path",
                "must not be the alarm log's path (each rewrite would replace the log)",
            ));
        }
        if !(Duration::from_secs(1)..=Duration::from_secs(86_400)).contains(&c.interval) {
            return Err(invalid(
                "checkpoint.interval",
                format!(
                    "must be between 1s and 24h, got {}",
                    humantime::format_duration(c.interval)
                ),
            ));
        }
        Ok(())
    }

    /// Sections a running daemon reads only at start (sockets, the alarm log, queue sizes):
    /// the one list of them. Sets each to `running`'s and returns the names of those that
    /// differed, which a reload reports as needing a restart.
    pub fn keep_restart_only(&mut self, running: &Config) -> Vec<&'static str> {
        fn keep<T: PartialEq + Clone>(
            name: &'static str,
            new: &mut T,
            running: &T,
            changed: &mut Vec<&'static str>,
        ) {
            if new != running {
                changed.push(name);
                *new = running.clone();
            }
        }
        let mut changed = Vec::new();
        keep("zenoh", &mut self.zenoh, &running.zenoh, &mut changed);
        keep("bus", &mut self.bus, &running.bus, &mut changed);
        keep("http", &mut self.http, &running.http, &mut changed);
        // The daily budget's keys apply on reload; the log and its memory need a restart.
        let mut alarms = self.alarms.clone();
        alarms.false_alarms_per_day = running.alarms.false_alarms_per_day;
        alarms.step_rate_window = running.alarms.step_rate_window;
        alarms.max_false_alarm_every = running.alarms.max_false_alarm_every;
        if alarms != running.alarms {
            changed.push("alarms");
            let budget = self.alarms.clone();
            self.alarms = running.alarms.clone();
            self.alarms.false_alarms_per_day = budget.false_alarms_per_day;
            self.alarms.step_rate_window = budget.step_rate_window;
            self.alarms.max_false_alarm_every = budget.max_false_alarm_every;
        }
        keep("limits", &mut self.limits, &running.limits, &mut changed);
        keep("fleet", &mut self.fleet, &running.fleet, &mut changed);
        keep(
            "checkpoint",
            &mut self.checkpoint,
            &running.checkpoint,
            &mut changed,
        );
        changed
    }

    /// The bearer token for state-changing endpoints, read from `token_file` when set.
    pub fn token(&self) -> Result<Option<String>, ConfigError> {
        if let Some(path) = &self.http.token_file {
            let t = std::fs::read_to_string(path).map_err(|source| ConfigError::Io {
                path: path.display().to_string(),
                source,
            })?;
            let t = t.trim().to_string();
            if t.len() < 8 {
                return Err(invalid(
                    "http.token_file",
                    "the token must be at least 8 characters",
                ));
            }
            return Ok(Some(t));
        }
        Ok(self.http.token.as_ref().map(|t| t.trim().to_string()))
    }
}

/// Explicit TCP endpoints only: `tcp/HOST:PORT`, never a wildcard address, so the daemon never
/// listens on interfaces nobody chose.
pub fn check_endpoint(ep: &str) -> Result<(), String> {
    let Some(rest) = ep.strip_prefix("tcp/") else {
        return Err(format!(
            "`{ep}`: only tcp/HOST:PORT endpoints are supported (this build has TCP only)"
        ));
    };
    let addr = rest.split('#').next().unwrap_or(rest);
    let Some((host, port)) = addr.rsplit_once(':') else {
        return Err(format!("`{ep}`: expected tcp/HOST:PORT"));
    };
    if port.parse::<u16>().is_err() {
        return Err(format!(
            "`{ep}`: port `{port}` is not a number in 0..=65535"
        ));
    }
    let host = host.trim_start_matches('[').trim_end_matches(']');
    if host.is_empty() || host == "0.0.0.0" || host == "::" {
        return Err(format!(
            "`{ep}`: name the address explicitly (for example tcp/127.0.0.1:7447), not a wildcard"
        ));
    }
    Ok(())
}

fn check_prefix(prefix: &str) -> Result<(), String> {
    if prefix.is_empty() {
        return Err("must not be empty".into());
    }
    for seg in prefix.split('/') {
        if !is_name(seg) {
            return Err(format!(
                "`{prefix}`: each `/`-separated segment must match [A-Za-z0-9_.-]{{1,128}}"
            ));
        }
    }
    Ok(())
}

/// The key under `[[monitor]]` a model-source error is about: `model`, or `avg_reward.<key>`.
pub(crate) fn source_key(source: &ModelSource, e: &SourceError) -> String {
    match source {
        ModelSource::File(_) => e.field().to_string(),
        ModelSource::AvgReward { .. } => format!("avg_reward.{}", e.field()),
    }
}

/// `*` matches any run of characters (including none); everything else matches itself.
/// An agent pattern: agent-name characters and `*`, at most 128 characters.
fn check_pattern(p: &str) -> Result<(), String> {
    if p.is_empty() || p.len() > 128 || !p.chars().all(|c| c == '*' || is_name_char(c)) {
        return Err(format!(
            "`{p}`: a pattern is 1 to 128 agent-name characters and `*`"
        ));
    }
    Ok(())
}

/// The patterns this daemon subscribes for: `bus.agents`, or every monitor's.
impl Config {
    pub fn subscribed_patterns(&self) -> Vec<String> {
        match &self.bus.agents {
            Some(a) => a.clone(),
            None => self
                .monitors
                .iter()
                .flat_map(|m| m.agents.iter().cloned())
                .collect(),
        }
    }
}

pub(crate) fn pattern_matches(pattern: &str, name: &str) -> bool {
    let mut parts = pattern.split('*');
    let Some(first) = parts.next() else {
        return false;
    };
    let Some(mut rest) = name.strip_prefix(first) else {
        return false;
    };
    let parts: Vec<&str> = parts.collect();
    let Some((last, middle)) = parts.split_last() else {
        return rest.is_empty();
    };
    for part in middle {
        match rest.find(part) {
            Some(i) => rest = &rest[i + part.len()..],
            None => return false,
        }
    }
    rest.len() >= last.len() && rest.ends_with(last)
}

#[cfg(test)]
mod tests {
    use super::*;
    use envdrift_core::detect::DetectorSpec;
    use envdrift_core::monitor::IncidentPolicy;

    #[test]
    fn a_bad_override_is_blamed_on_its_variable_and_a_bad_file_line_on_the_file() {
        let text = r#"[[monitor]]
name = "r"
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "adwin" }
"#;
        let path = Path::new("/etc/envdrift/envdrift.toml");
        let e = Config::from_toml(
            text,
            Some(path),
            [("ENVDRIFT_HTTP_LISTEN".to_string(), "bad".to_string())],
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("ENVDRIFT_HTTP_LISTEN: `bad`: "), "{e}");
        assert!(
            e.contains("overrides `http.listen` of /etc/envdrift/envdrift.toml"),
            "{e}"
        );
        // The file's own mistake: its line, column and text, in the monitor it is in.
        let bad = text.replace(r#"kind = "adwin""#, r#"kind = "adwin", delta = "x""#);
        let e = Config::from_toml(&bad, Some(path), Vec::<(String, String)>::new())
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("/etc/envdrift/envdrift.toml: "), "{e}");
        assert!(e.contains("line 4"), "{e}");
        assert!(e.contains(r#"delta = "x""#), "{e}");
    }

    const MINIMAL: &str = r#"
[[monitor]]
name = "r"
avg_reward = { window = 10, mu = 0.0, sigma = 1.0 }
detector = { kind = "page-hinkley", threshold = 5.0 }
"#;

    fn parse(text: &str) -> Result<Config, ConfigError> {
        Config::from_toml(text, None, Vec::new())
    }

    fn err(text: &str) -> String {
        parse(text).unwrap_err().to_string()
    }

    #[test]
    fn the_documented_example_parses() {
        let text = include_str!("../../../../config/envdrift.toml");
        let c =
            Config::from_toml(text, Some(Path::new("/etc/envdrift/envdrift.toml")), []).unwrap();
        assert_eq!(c.monitors.len(), 2);
        assert_eq!(c.zenoh.listen, vec!["tcp/127.0.0.1:7447".to_string()]);
        assert_eq!(
            c.monitors[0].source,
            ModelSource::File(PathBuf::from(
                "/etc/envdrift/models/pendulum-gp-action.envdrift"
            ))
        );
        assert_eq!(
            c.alarms.log,
            PathBuf::from("/var/lib/envdrift/alarms.jsonl")
        );
        assert_eq!(
            c.checkpoint_path(),
            Some(PathBuf::from("/var/lib/envdrift/envdrift.checkpoint"))
        );
        assert!(matches!(
            c.monitors[1].detector,
            DetectorSpec::PageHinkley(_)
        ));
    }

    #[test]
    fn defaults_are_loopback_and_explicit() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.http.listen.to_string(), "127.0.0.1:9464");
        assert_eq!(c.zenoh.mode, ZenohMode::Peer);
        assert_eq!(c.monitors[0].agents, vec!["*".to_string()]);
        assert!(c.token().unwrap().is_none());
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let e = err(&format!(
            "{MINIMAL}\n[http]\nlisten = \"127.0.0.1:1\"\nbind = 3\n"
        ));
        assert!(e.contains("bind"), "{e}");
        let e = err(&MINIMAL.replace("threshold", "treshold"));
        assert!(e.contains("treshold"), "{e}");
    }

    #[test]
    fn a_public_http_bind_needs_a_token_or_says_it_is_meant() {
        let e = err(&format!("{MINIMAL}\n[http]\nlisten = \"0.0.0.0:9464\"\n"));
        assert!(
            e.starts_with("http.listen: 0.0.0.0:9464 is reachable"),
            "{e}"
        );
        assert!(e.contains("http.allow_public = true"), "{e}");
        for ok in [
            "listen = \"0.0.0.0:9464\"\ntoken = \"s3cret-token\"",
            "listen = \"0.0.0.0:9464\"\nallow_public = true",
            "listen = \"[::1]:9464\"",
        ] {
            parse(&format!("{MINIMAL}\n[http]\n{ok}\n")).unwrap();
        }
        // The probe listener needs an address of its own.
        let e = err(&format!(
            "{MINIMAL}\n[http]\nlisten = \"127.0.0.1:9464\"\nprobe_listen = \"127.0.0.1:9464\"\n"
        ));
        assert!(
            e.starts_with("http.probe_listen: 127.0.0.1:9464 is http.listen"),
            "{e}"
        );
        let c = parse(&format!(
            "{MINIMAL}\n[http]\nprobe_listen = \"127.0.0.1:9463\"\n"
        ))
        .unwrap();
        assert_eq!(c.http.probe_listen.unwrap().port(), 9463);
    }

    #[test]
    fn daily_budgets_are_the_monitors_own_or_shared_from_alarms() {
        let two = format!(
            "{MINIMAL}\n[[monitor]]\nname = \"own\"\navg_reward = {{ window = 10, mu = 0.0, sigma = 1.0 }}\ndetector = {{ kind = \"adwin\" }}\nfalse_alarms_per_day = 2.5\n[[monitor]]\nname = \"steps\"\navg_reward = {{ window = 10, mu = 0.0, sigma = 1.0 }}\ndetector = {{ kind = \"adwin\" }}\nfalse_alarm_every = 5000\n"
        );
        let c = parse(&two).unwrap();
        assert_eq!(c.monitors[0].daily_budget, None);
        assert_eq!(
            c.monitors[1].daily_budget,
            Some(DailyBudget {
                per_day: 2.5,
                shared: false
            })
        );
        assert_eq!(c.alarms.step_rate_window, Duration::from_secs(600));
        assert_eq!(c.alarms.max_false_alarm_every.steps(), 1e6);
        // [alarms]'s goes to the monitors that state no budget of their own.
        let c = parse(&format!(
            "{two}\n[alarms]\nfalse_alarms_per_day = 24\nstep_rate_window = \"2m\"\nmax_false_alarm_every = 1e5\n"
        ))
        .unwrap();
        assert_eq!(
            c.monitors[0].daily_budget,
            Some(DailyBudget {
                per_day: 24.0,
                shared: true
            })
        );
        assert_eq!(c.monitors[1].daily_budget.unwrap().per_day, 2.5);
        assert_eq!(c.monitors[2].daily_budget, None);
        assert_eq!(c.alarms.step_rate_window, Duration::from_secs(120));

        // Nonsense is refused with the key and the value.
        for bad in ["0", "-1", "nan", "inf"] {
            let e = err(&format!("{MINIMAL}false_alarms_per_day = {bad}\n"));
            assert!(
                e.contains("false_alarms_per_day must be a positive"),
                "{bad}: {e}"
            );
            let e = err(&format!(
                "{MINIMAL}\n[alarms]\nfalse_alarms_per_day = {bad}\n"
            ));
            assert!(
                e.starts_with("alarms.false_alarms_per_day: must be"),
                "{bad}: {e}"
            );
        }
        let e = err(&format!(
            "{MINIMAL}false_alarms_per_day = 1\nfalse_alarm_every = 5000\n"
        ));
        assert!(e.contains("not both"), "{e}");
        let e = err(&format!("{MINIMAL}\n[alarms]\nstep_rate_window = \"0s\"\n"));
        assert!(
            e.starts_with("alarms.step_rate_window: must be between"),
            "{e}"
        );
        let e = err(&format!("{MINIMAL}\n[alarms]\nmax_false_alarm_every = 5\n"));
        assert!(e.contains("between 10"), "{e}");

        // A reload applies a new daily budget; the log's keys still need a restart.
        let running = parse(MINIMAL).unwrap();
        let mut new = parse(&format!("{MINIMAL}\n[alarms]\nfalse_alarms_per_day = 3\n")).unwrap();
        assert!(new.keep_restart_only(&running).is_empty());
        assert_eq!(new.alarms.false_alarms_per_day, Some(3.0));
        let mut new = parse(&format!(
            "{MINIMAL}\n[alarms]\nfalse_alarms_per_day = 3\nmemory = 5\n"
        ))
        .unwrap();
        assert_eq!(new.keep_restart_only(&running), vec!["alarms"]);
        assert_eq!(new.alarms.memory, running.alarms.memory);
        assert_eq!(new.alarms.false_alarms_per_day, Some(3.0));
    }

    #[test]
    fn restart_only_sections_are_kept_and_named() {
        let running = parse(MINIMAL).unwrap();
        let mut new = parse(&format!(
            "{}\n[limits]\nmax_agents = 7\n[bus]\nprefix = \"other\"\n",
            MINIMAL.replace("window = 10", "window = 11")
        ))
        .unwrap();
        let changed = new.keep_restart_only(&running);
        assert_eq!(changed, vec!["bus", "limits"]);
        assert_eq!((&new.limits, &new.bus), (&running.limits, &running.bus));
        // Monitors are not restart-only: the new ones stay.
        assert_ne!(new.monitors, running.monitors);
        assert!(new.keep_restart_only(&running).is_empty());
    }

    #[test]
    fn validation_names_the_key() {
        let e = err(&format!(
            "{MINIMAL}\n[zenoh]\nlisten = [\"tcp/0.0.0.0:7447\"]\n"
        ));
        assert!(e.starts_with("zenoh.listen[0]:"), "{e}");
        let e = err(&format!(
            "{MINIMAL}\n[zenoh]\nlisten = [\"udp/127.0.0.1:7447\"]\n"
        ));
        assert!(e.starts_with("zenoh.listen[0]:"), "{e}");
        let e = err(&format!("{MINIMAL}\n[limits]\nmax_agents = 0\n"));
        assert!(e.starts_with("limits.max_agents:"), "{e}");
        let e = err(&MINIMAL.replace("sigma = 1.0", "sigma = -1.0"));
        assert!(e.starts_with("monitor[0].avg_reward.sigma:"), "{e}");
        let e = err(&MINIMAL.replace("name = \"r\"", "name = \"a b\""));
        assert!(e.starts_with("monitor[0].name:"), "{e}");
        let e = err(&format!("{MINIMAL}{MINIMAL}"));
        assert!(e.contains("monitor[1].name"), "{e}");
        let e = err("[bus]\nprefix = \"envdrift\"\n");
        assert!(e.starts_with("monitor:"), "{e}");
        let e = err(&format!("{MINIMAL}\n[zenoh]\nmode = \"client\"\n"));
        assert!(e.starts_with("zenoh.connect:"), "{e}");
        let with_options =
            |o: &str| MINIMAL.replace("detector =", &format!("options = {o}\ndetector ="));
        let e = err(&with_options("{ sign_window = 0 }"));
        assert!(e.starts_with("monitor[0].options:"), "{e}");
        let e = err(&with_options("{ sign_rule = \"mean\" }"));
        assert!(e.contains("sign_rule") || e.contains("mean"), "{e}");
        let c = parse(&with_options(
            "{ sign_rule = \"window-mean\", sign_window = 12, reset_on_suppressed = false }",
        ))
        .unwrap();
        let o = c.monitors[0].options;
        assert_eq!(
            (
                o.sign_rule,
                o.sign_window,
                o.reset_on_suppressed,
                o.sign_filter
            ),
            (
                envdrift_core::monitor::SignRule::WindowMean,
                12,
                false,
                true
            )
        );
        // The holdoff: envdrift's 100 steps unless set; bounded.
        assert_eq!(o.alarm_holdoff, 100);
        let c = parse(&with_options("{ alarm_holdoff = 0 }")).unwrap();
        assert_eq!(c.monitors[0].options.alarm_holdoff, 0);
        let e = err(&with_options("{ alarm_holdoff = 1000000000 }"));
        assert!(e.contains("alarm_holdoff"), "{e}");
    }

    #[test]
    fn incident_policies_are_read_and_checked() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.monitors[0].incidents, IncidentPolicy::DEFAULT);
        let with = |i: &str| MINIMAL.replace("detector =", &format!("incidents = {i}\ndetector ="));
        let c = parse(&with("{ resolve_after = 50, resolve_band = 1.5 }")).unwrap();
        let p = c.monitors[0].incidents;
        assert_eq!((p.resolve_after, p.resolve_band), (50, 1.5));
        for (bad, why) in [
            ("{ resolve_after = 0 }", "resolve_after"),
            ("{ resolve_band = -1.0 }", "resolve_band"),
            ("{ resolve_band = nan }", "resolve_band"),
        ] {
            let e = err(&with(bad));
            assert!(
                e.starts_with("monitor[0].incidents:") && e.contains(why),
                "{e}"
            );
        }
        assert!(err(&with("{ cooldown = 3 }")).contains("cooldown"));
    }

    #[test]
    fn intake_limits_are_checked_and_durations_read() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.limits.max_message_bytes, 1 << 20);
        assert_eq!(c.limits.agent_idle_timeout, Duration::from_secs(3600));
        let with = |limits: &str| format!("[limits]\n{limits}\n{MINIMAL}");
        let c = parse(&with("agent_idle_timeout = \"1m 30s\"")).unwrap();
        assert_eq!(c.limits.agent_idle_timeout, Duration::from_secs(90));
        for (limits, key) in [
            ("max_message_bytes = 10", "limits.max_message_bytes"),
            ("max_message_bytes = 100000000", "limits.max_message_bytes"),
            (
                "max_message_bytes = 4096\ningest_queue_bytes = 4095",
                "limits.ingest_queue_bytes",
            ),
            ("max_dimension = 0", "limits.max_dimension"),
            ("agent_idle_timeout = \"0s\"", "limits.agent_idle_timeout"),
        ] {
            let e = err(&with(limits));
            assert!(e.starts_with(key), "{limits}: {e}");
        }
        let e = err(&with("agent_idle_timeout = \"soon\""));
        assert!(e.contains("`soon` is not a duration"), "{e}");
        let env = [(
            "ENVDRIFT_LIMITS_AGENT_IDLE_TIMEOUT".to_string(),
            "15m".to_string(),
        )];
        let c = Config::from_toml(MINIMAL, None, env).unwrap();
        assert_eq!(c.limits.agent_idle_timeout, Duration::from_secs(900));
    }

    #[test]
    fn environment_overrides_the_file() {
        let env = [
            (
                "ENVDRIFT_HTTP_LISTEN".to_string(),
                "127.0.0.1:0".to_string(),
            ),
            (
                "ENVDRIFT_ZENOH_LISTEN".to_string(),
                "tcp/127.0.0.1:1, tcp/127.0.0.1:2".to_string(),
            ),
            ("ENVDRIFT_LIMITS_MAX_AGENTS".to_string(), "5".to_string()),
            ("ENVDRIFT_CONFIG".to_string(), "ignored".to_string()),
            ("HOME".to_string(), "/root".to_string()),
        ];
        let c = Config::from_toml(MINIMAL, None, env).unwrap();
        assert_eq!(c.http.listen.port(), 0);
        assert_eq!(c.zenoh.listen.len(), 2);
        assert_eq!(c.limits.max_agents, 5);
        let bad = [("ENVDRIFT_HTTP_LISTN".to_string(), "x".to_string())];
        let e = Config::from_toml(MINIMAL, None, bad)
            .unwrap_err()
            .to_string();
        assert!(e.starts_with("ENVDRIFT_HTTP_LISTN:"), "{e}");
        let bad = [("ENVDRIFT_LIMITS_MAX_AGENTS".to_string(), "many".to_string())];
        assert!(Config::from_toml(MINIMAL, None, bad).is_err());
    }

    #[test]
    fn http_limits_parse_as_durations_and_are_bounded() {
        let c = parse(MINIMAL).unwrap();
        assert_eq!(c.http.header_read_timeout, Duration::from_secs(10));
        assert_eq!(c.http.max_connections, 256);
        let with = |v: &str| format!("{MINIMAL}\n[http]\n{v}\n");
        let c = parse(&with(
            "header_read_timeout = \"1m 30s\"\nmax_connections = 8",
        ))
        .unwrap();
        assert_eq!(c.http.header_read_timeout, Duration::from_secs(90));
        assert_eq!(c.http.max_connections, 8);
        for (v, key) in [
            ("header_read_timeout = \"0s\"", "http.header_read_timeout:"),
            ("header_read_timeout = \"2h\"", "http.header_read_timeout:"),
            ("max_connections = 0", "http.max_connections:"),
            ("max_connections = 1000000", "http.max_connections:"),
        ] {
            let e = err(&with(v));
            assert!(e.starts_with(key), "{v}: {e}");
        }
        let e = err(&with("header_read_timeout = \"soon\""));
        assert!(
            e.contains("header_read_timeout") && e.contains("soon"),
            "{e}"
        );
        let env = [
            (
                "ENVDRIFT_HTTP_HEADER_READ_TIMEOUT".to_string(),
                "250ms".to_string(),
            ),
            ("ENVDRIFT_HTTP_MAX_CONNECTIONS".to_string(), "3".to_string()),
        ];
        let c = Config::from_toml(MINIMAL, None, env).unwrap();
        assert_eq!(c.http.header_read_timeout, Duration::from_millis(250));
        assert_eq!(c.http.max_connections, 3);
    }

    #[test]
    fn the_checkpoint_sits_beside_the_alarm_log_unless_placed_or_off() {
        let c = parse(&format!(
            "{MINIMAL}\n[alarms]\nlog = \"/var/lib/e/alarms.jsonl\"\n"
        ))
        .unwrap();
        assert_eq!(
            c.checkpoint_path(),
            Some(PathBuf::from("/var/lib/e/envdrift.checkpoint"))
        );
        assert_eq!(c.checkpoint.interval, Duration::from_secs(60));
        let text = format!("{MINIMAL}\n[checkpoint]\npath = \"state/c.bin\"\ninterval = \"5m\"\n");
        let c = Config::from_toml(&text, Some(Path::new("/etc/e/envdrift.toml")), []).unwrap();
        assert_eq!(
            c.checkpoint_path(),
            Some(PathBuf::from("/etc/e/state/c.bin"))
        );
        assert_eq!(c.checkpoint.interval, Duration::from_secs(300));
        let off = [(
            "ENVDRIFT_CHECKPOINT_ENABLED".to_string(),
            "false".to_string(),
        )];
        assert_eq!(
            Config::from_toml(MINIMAL, None, off)
                .unwrap()
                .checkpoint_path(),
            None
        );
        let e = err(&format!("{MINIMAL}\n[checkpoint]\ninterval = \"0s\"\n"));
        assert!(e.starts_with("checkpoint.interval:"), "{e}");
        let e = err(&format!("{MINIMAL}\n[checkpoint]\ninterval = \"often\"\n"));
        assert!(e.contains("often"), "{e}");
        let e = err(&format!(
            "{MINIMAL}\n[checkpoint]\npath = \"alarms.jsonl\"\n"
        ));
        assert!(e.starts_with("checkpoint.path:"), "{e}");
        let bad = [(
            "ENVDRIFT_CHECKPOINT_ENABLED".to_string(),
            "maybe".to_string(),
        )];
        assert!(Config::from_toml(MINIMAL, None, bad).is_err());
    }

    #[test]
    fn patterns() {
        assert!(pattern_matches("*", "a"));
        assert!(pattern_matches("pendulum-*", "pendulum-1"));
        assert!(!pattern_matches("pendulum-*", "cart-1"));
        assert!(pattern_matches("a*b*c", "axxbyyc"));
        assert!(!pattern_matches("a*b*c", "axxbyy"));
        assert!(pattern_matches("exact", "exact"));
        assert!(!pattern_matches("exact", "exact2"));
        assert!(pattern_matches("*-1", "x-1"));
        assert!(!pattern_matches("ab*ba", "aba"));
    }
}
