//! `ENVDRIFT_<SECTION>_<KEY>` environment overrides: the one list of variables, and their
//! application to the parsed TOML table before it is read, so an override is checked as the
//! file's value would be.

use super::{ConfigError, invalid};

/// Environment overrides: variable suffix (after `ENVDRIFT_`), TOML section, key, kind.
pub(super) const OVERRIDES: &[(&str, &str, &str, Kind)] = &[
    ("ZENOH_MODE", "zenoh", "mode", Kind::Str),
    ("ZENOH_LISTEN", "zenoh", "listen", Kind::List),
    ("ZENOH_CONNECT", "zenoh", "connect", Kind::List),
    ("ZENOH_CONFIG_FILE", "zenoh", "config_file", Kind::Str),
    ("BUS_PREFIX", "bus", "prefix", Kind::Str),
    ("BUS_AGENTS", "bus", "agents", Kind::List),
    ("FLEET_NAME", "fleet", "name", Kind::Str),
    ("FLEET_MEMBER", "fleet", "member", Kind::Str),
    ("HTTP_LISTEN", "http", "listen", Kind::Str),
    ("HTTP_TOKEN", "http", "token", Kind::Str),
    ("HTTP_TOKEN_FILE", "http", "token_file", Kind::Str),
    (
        "HTTP_HEADER_READ_TIMEOUT",
        "http",
        "header_read_timeout",
        Kind::Str,
    ),
    ("HTTP_MAX_CONNECTIONS", "http", "max_connections", Kind::Int),
    ("HTTP_ALLOW_PUBLIC", "http", "allow_public", Kind::Bool),
    ("HTTP_PROBE_LISTEN", "http", "probe_listen", Kind::Str),
    ("ALARMS_LOG", "alarms", "log", Kind::Str),
    ("ALARMS_MEMORY", "alarms", "memory", Kind::Int),
    ("LIMITS_MAX_AGENTS", "limits", "max_agents", Kind::Int),
    ("LIMITS_INGEST_QUEUE", "limits", "ingest_queue", Kind::Int),
    (
        "LIMITS_INGEST_QUEUE_BYTES",
        "limits",
        "ingest_queue_bytes",
        Kind::Int,
    ),
    (
        "LIMITS_MAX_MESSAGE_BYTES",
        "limits",
        "max_message_bytes",
        Kind::Int,
    ),
    ("LIMITS_MAX_DIMENSION", "limits", "max_dimension", Kind::Int),
    (
        "LIMITS_AGENT_IDLE_TIMEOUT",
        "limits",
        "agent_idle_timeout",
        Kind::Str,
    ),
    ("LIMITS_SSE_BUFFER", "limits", "sse_buffer", Kind::Int),
    ("CHECKPOINT_ENABLED", "checkpoint", "enabled", Kind::Bool),
    ("CHECKPOINT_PATH", "checkpoint", "path", Kind::Str),
    ("CHECKPOINT_INTERVAL", "checkpoint", "interval", Kind::Str),
];

/// Variables under `ENVDRIFT_` that are not configuration overrides (read by the CLI).
pub(super) const NOT_OVERRIDES: &[&str] = &["CONFIG", "LOG"];

#[derive(Debug, Clone, Copy)]
pub(super) enum Kind {
    Str,
    List,
    Int,
    Bool,
}

/// Names of the environment variables that override the configuration, for docs and errors.
pub fn override_variables() -> impl Iterator<Item = String> {
    OVERRIDES.iter().map(|(v, ..)| format!("ENVDRIFT_{v}"))
}

/// One override applied: the variable, its value and the `section.key` it set.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Applied {
    pub var: String,
    pub value: String,
    pub key: String,
}

pub(super) fn apply_env(
    table: &mut toml::Table,
    env: impl IntoIterator<Item = (String, String)>,
) -> Result<Vec<Applied>, ConfigError> {
    let mut applied = Vec::new();
    for (var, value) in env {
        let Some(suffix) = var.strip_prefix("ENVDRIFT_") else {
            continue;
        };
        if NOT_OVERRIDES.contains(&suffix) {
            continue;
        }
        let Some((_, section, key, kind)) = OVERRIDES.iter().find(|(v, ..)| *v == suffix) else {
            let known: Vec<String> = override_variables().collect();
            return Err(invalid(
                var.clone(),
                format!(
                    "unknown override variable (known: {}, ENVDRIFT_CONFIG)",
                    known.join(", ")
                ),
            ));
        };
        let shown = value.clone();
        let v = match kind {
            Kind::Str => toml::Value::String(value),
            Kind::List => toml::Value::Array(
                value
                    .split(',')
                    .map(str::trim)
                    .filter(|s| !s.is_empty())
                    .map(|s| toml::Value::String(s.to_string()))
                    .collect(),
            ),
            Kind::Int => {
                let n: i64 = value.trim().parse().map_err(|_| {
                    invalid(var.clone(), format!("`{value}` is not a whole number"))
                })?;
                toml::Value::Integer(n)
            }
            Kind::Bool => match value.trim() {
                "true" | "1" => toml::Value::Boolean(true),
                "false" | "0" => toml::Value::Boolean(false),
                _ => {
                    return Err(invalid(
                        var.clone(),
                        format!("`{value}` is not true or false"),
                    ));
                }
            },
        };
        let entry = table
            .entry(section.to_string())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
        match entry {
            toml::Value::Table(t) => {
                t.insert(key.to_string(), v);
            }
            _ => return Err(invalid(*section, "must be a table")),
        }
        applied.push(Applied {
            var,
            value: shown,
            key: format!("{section}.{key}"),
        });
    }
    Ok(applied)
}
