//! The HTTP API (axum): health, Prometheus metrics, agents, alarms and incidents (paged, and
//! live as server-sent events), and the bearer-token endpoints that change state (reset,
//! reload, resolving an incident).
//! See `docs/operations.md` for the reference.

pub(crate) mod server;

use std::convert::Infallible;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use axum::Json;
use axum::Router;
use axum::extract::{Path, Query, State};
use axum::http::{HeaderMap, StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use futures_util::stream::{self, Stream, StreamExt};
use prometheus_client::registry::Registry;
use serde::Deserialize;
use serde_json::json;
use tokio::sync::{broadcast, watch};
use tokio_stream::wrappers::BroadcastStream;

use super::Control;
use crate::metrics::Metrics;
use crate::outlet::Live;
use crate::outlet::alarms::{self, AlarmStore};
use crate::outlet::incidents::{self, IncidentState, IncidentStore};
use crate::view::AgentsView;

#[derive(Clone)]
pub struct AppState {
    pub ready: Arc<AtomicBool>,
    /// Whether the alarm log is written: not ready while it cannot be (a full disk).
    pub log_health: Arc<crate::outlet::writer::LogHealth>,
    pub registry: Arc<Registry>,
    pub metrics: Metrics,
    pub view: Arc<AgentsView>,
    /// The daily false-alarm budgets' arithmetic, shown under `/agents`.
    pub budgets: Arc<crate::control::budget::BudgetView>,
    pub store: Arc<AlarmStore>,
    pub incidents: Arc<IncidentStore>,
    pub live: broadcast::Sender<Arc<Live>>,
    pub token: Option<Arc<str>>,
    pub control: Arc<Control>,
    /// Turns true when the daemon stops, to end live streams.
    pub stopping: watch::Receiver<bool>,
    /// This daemon's fleet, if it is in one (`GET /fleet`).
    pub fleet: Option<Arc<crate::ingest::fleet::Fleet>>,
}

pub fn router(state: AppState) -> Router {
    Router::new()
        .route("/livez", get(livez))
        .route("/readyz", get(readyz))
        .route("/metrics", get(metrics_text))
        .route("/agents", get(agents))
        .route("/fleet", get(fleet))
        .route("/agents/{agent}/reset", post(reset))
        .route("/alarms", get(alarms_page))
        .route("/alarms/stream", get(alarm_stream))
        .route("/incidents", get(incidents_page))
        .route("/incidents/{id}", get(incident_one))
        .route("/incidents/{id}/resolve", post(resolve_incident))
        .route("/reload", post(reload))
        .with_state(state)
}

/// The probe listener's routes (`http.probe_listen`): liveness and readiness, nothing else, so
/// its few connection slots are only ever held by probes.
pub fn probe_router(state: AppState) -> Router {
    Router::new()
        .route("/livez", get(livez))
        .route("/readyz", get(readyz))
        .with_state(state)
}

fn error(status: StatusCode, message: impl Into<String>) -> Response {
    (status, Json(json!({ "error": message.into() }))).into_response()
}

async fn livez() -> &'static str {
    "ok\n"
}

async fn readyz(State(s): State<AppState>) -> Response {
    if !s.ready.load(Ordering::SeqCst) {
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(json!({ "ready": false, "reason": "starting or stopping" })),
        )
            .into_response();
    }
    match s.log_health.problem() {
        None => (StatusCode::OK, Json(json!({ "ready": true }))).into_response(),
        Some(reason) => (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(json!({ "ready": false, "reason": reason })),
        )
            .into_response(),
    }
}

async fn metrics_text(State(s): State<AppState>) -> Response {
    (
        [(
            header::CONTENT_TYPE,
            "application/openmetrics-text; version=1.0.0; charset=utf-8",
        )],
        s.metrics.encode(&s.registry),
    )
        .into_response()
}

/// The fleet as this daemon sees it: its name, this member, the live members in order and the
/// membership epoch (it grows with every change seen).
async fn fleet(State(s): State<AppState>) -> Response {
    match &s.fleet {
        Some(f) => Json(json!({
            "fleet": f.name(),
            "member": f.me(),
            "members": f.members(),
            "epoch": f.epoch(),
        }))
        .into_response(),
        None => Json(json!({ "fleet": null, "members": [] })).into_response(),
    }
}

async fn agents(State(s): State<AppState>) -> Response {
    Json(json!({
        "agents": s.view.json(),
        "unmonitored": s.view.unmonitored_json(),
        "budgets": s.budgets.json(),
    }))
    .into_response()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct AlarmParams {
    agent: Option<String>,
    monitor: Option<String>,
    since: Option<String>,
    until: Option<String>,
    cursor: Option<u64>,
    limit: Option<usize>,
    order: Option<String>,
}

const MAX_PAGE: usize = 1000;

/// RFC 3339 UTC (`2026-12-12T13:00:00Z`, fractions allowed) or Unix milliseconds.
fn parse_time(name: &str, s: &str) -> Result<u64, String> {
    if let Ok(ms) = s.parse::<u64>() {
        return Ok(ms);
    }
    humantime::parse_rfc3339_weak(s)
        .ok()
        .and_then(|t| t.duration_since(std::time::UNIX_EPOCH).ok())
        .map(|d| d.as_millis() as u64)
        .ok_or_else(|| format!("`{name}`: `{s}` is neither RFC 3339 (UTC) nor Unix milliseconds"))
}

/// `order` and `limit` of a paged query.
fn page(order: Option<&str>, limit: Option<usize>) -> Result<(bool, usize), Response> {
    let descending = match order {
        None | Some("asc") => false,
        Some("desc") => true,
        Some(o) => {
            return Err(error(
                StatusCode::BAD_REQUEST,
                format!("`order`: `{o}` is not asc or desc"),
            ));
        }
    };
    let limit = limit.unwrap_or(100);
    if limit == 0 || limit > MAX_PAGE {
        return Err(error(
            StatusCode::BAD_REQUEST,
            format!("`limit` must be in 1..={MAX_PAGE}"),
        ));
    }
    Ok((descending, limit))
}

async fn alarms_page(
    State(s): State<AppState>,
    params: Result<Query<AlarmParams>, axum::extract::rejection::QueryRejection>,
) -> Response {
    let Query(p) = match params {
        Ok(p) => p,
        Err(e) => return error(StatusCode::BAD_REQUEST, e.body_text()),
    };
    let parse = |name, v: &Option<String>| v.as_deref().map(|v| parse_time(name, v)).transpose();
    let (since_ms, until_ms) = match (parse("since", &p.since), parse("until", &p.until)) {
        (Ok(a), Ok(b)) => (a, b),
        (Err(e), _) | (_, Err(e)) => return error(StatusCode::BAD_REQUEST, e),
    };
    let (descending, limit) = match page(p.order.as_deref(), p.limit) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let q = alarms::Query {
        agent: p.agent,
        monitor: p.monitor,
        since_ms,
        until_ms,
        cursor: p.cursor,
        limit,
        descending,
    };
    let store = Arc::clone(&s.store);
    let (alarms, next) = store.query(&q);
    Json(json!({ "alarms": alarms, "next_cursor": next })).into_response()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct StreamParams {
    agent: Option<String>,
    /// Also every alarm (raw detection), not only the incidents they open and close.
    detections: Option<bool>,
}

fn event(e: &Live) -> Event {
    let base = |name| Event::default().event(name).id(e.seq().to_string());
    match e {
        Live::Alarm(a) => base("alarm").json_data(a),
        Live::Incident(i) => base("incident").json_data(i),
    }
    .unwrap_or_else(|_| Event::default().comment("unencodable record"))
}

/// Live incidents as server-sent events (`event: incident`, `id: <seq>`, `data: <incident
/// JSON>`), one when an incident opens (`firing`) and one when it resolves; with
/// `detections=true` also every alarm (`event: alarm`). Ids are alarm-log positions, shared
/// by both kinds. A client reconnecting with `Last-Event-ID` first gets what it missed (from
/// memory).
async fn alarm_stream(
    State(s): State<AppState>,
    headers: HeaderMap,
    params: Result<Query<StreamParams>, axum::extract::rejection::QueryRejection>,
) -> Response {
    let Query(p) = match params {
        Ok(p) => p,
        Err(e) => return error(StatusCode::BAD_REQUEST, e.body_text()),
    };
    let detections = p.detections.unwrap_or(false);
    let rx = s.live.subscribe();
    let last_id = headers
        .get("last-event-id")
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.trim().parse::<u64>().ok());
    let agent = p.agent;
    let mut backlog: Vec<Live> = Vec::new();
    if let Some(id) = last_id {
        if detections {
            let (missed, _) = s.store.query(&alarms::Query {
                agent: agent.clone(),
                cursor: Some(id.saturating_add(1)),
                limit: usize::MAX,
                ..Default::default()
            });
            backlog.extend(missed.into_iter().map(Live::Alarm));
        }
        backlog.extend(
            s.incidents
                .records_after(id, agent.as_deref())
                .into_iter()
                .map(Live::Incident),
        );
        backlog.sort_by_key(Live::seq);
    }
    let replayed = backlog.last().map(Live::seq);
    let backlog = stream::iter(backlog.into_iter().map(|e| Ok(event(&e))));
    let live = BroadcastStream::new(rx).filter_map(move |item| {
        let agent = agent.clone();
        async move {
            match item {
                Ok(e) => {
                    if replayed.is_some_and(|r| e.seq() <= r)
                        || agent.as_deref().is_some_and(|g| g != e.agent())
                        || (!detections && matches!(*e, Live::Alarm(_)))
                    {
                        None
                    } else {
                        Some(Ok::<_, Infallible>(event(&e)))
                    }
                }
                Err(tokio_stream::wrappers::errors::BroadcastStreamRecvError::Lagged(n)) => {
                    Some(Ok(Event::default().event("lagged").data(n.to_string())))
                }
            }
        }
    });
    let mut stop = s.stopping.clone();
    let until_stop = async move {
        let _ = stop.wait_for(|v| *v).await;
    };
    let stream: std::pin::Pin<Box<dyn Stream<Item = Result<Event, Infallible>> + Send>> =
        Box::pin(backlog.chain(live).take_until(until_stop));
    Sse::new(stream)
        .keep_alive(KeepAlive::new().interval(Duration::from_secs(15)))
        .into_response()
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct IncidentParams {
    agent: Option<String>,
    monitor: Option<String>,
    state: Option<String>,
    cursor: Option<u64>,
    limit: Option<usize>,
    order: Option<String>,
}

/// Open and recent incidents by id, paged like `/alarms`.
async fn incidents_page(
    State(s): State<AppState>,
    params: Result<Query<IncidentParams>, axum::extract::rejection::QueryRejection>,
) -> Response {
    let Query(p) = match params {
        Ok(p) => p,
        Err(e) => return error(StatusCode::BAD_REQUEST, e.body_text()),
    };
    let state = match p.state.as_deref() {
        None => None,
        Some("firing") => Some(IncidentState::Firing),
        Some("resolved") => Some(IncidentState::Resolved),
        Some(x) => {
            return error(
                StatusCode::BAD_REQUEST,
                format!("`state`: `{x}` is not firing or resolved"),
            );
        }
    };
    let (descending, limit) = match page(p.order.as_deref(), p.limit) {
        Ok(x) => x,
        Err(r) => return r,
    };
    let (found, next) = s.incidents.query(&incidents::Query {
        agent: p.agent,
        monitor: p.monitor,
        state,
        cursor: p.cursor,
        limit,
        descending,
    });
    Json(json!({ "incidents": found, "next_cursor": next })).into_response()
}

async fn incident_one(State(s): State<AppState>, Path(id): Path<u64>) -> Response {
    match s.incidents.get(id) {
        Some(i) => Json(i).into_response(),
        None => error(StatusCode::NOT_FOUND, format!("no incident {id} in memory")),
    }
}

/// Checks `Authorization: Bearer <token>`. No token configured: the endpoint is disabled.
fn authorize(s: &AppState, headers: &HeaderMap) -> Result<(), Response> {
    let Some(token) = &s.token else {
        return Err(error(
            StatusCode::FORBIDDEN,
            "disabled: no http.token configured",
        ));
    };
    let given = headers
        .get(header::AUTHORIZATION)
        .and_then(|v| v.to_str().ok())
        .and_then(bearer);
    match given {
        Some(g) if constant_time_eq(g.as_bytes(), token.as_bytes()) => Ok(()),
        _ => Err((
            StatusCode::UNAUTHORIZED,
            [(header::WWW_AUTHENTICATE, "Bearer")],
            Json(json!({ "error": "missing or wrong bearer token" })),
        )
            .into_response()),
    }
}

/// The credentials of a `Bearer` authorization: HTTP's scheme names are case-insensitive
/// (RFC 9110, 11.1), so `bearer` and `BEARER` are the same scheme.
fn bearer(value: &str) -> Option<&str> {
    let (scheme, rest) = value.trim_start().split_once(' ')?;
    scheme.eq_ignore_ascii_case("bearer").then(|| rest.trim())
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

async fn reset(
    State(s): State<AppState>,
    Path(agent): Path<String>,
    headers: HeaderMap,
) -> Response {
    if let Err(r) = authorize(&s, &headers) {
        return r;
    }
    match s.control.reset(agent.clone()).await {
        Some(true) => Json(json!({ "agent": agent, "reset": true })).into_response(),
        Some(false) => error(StatusCode::NOT_FOUND, format!("no agent `{agent}`")),
        None => error(StatusCode::SERVICE_UNAVAILABLE, "the daemon is stopping"),
    }
}

async fn reload(State(s): State<AppState>, headers: HeaderMap) -> Response {
    if let Err(r) = authorize(&s, &headers) {
        return r;
    }
    let report = s.control.reload().await;
    let status = if report.ok {
        StatusCode::OK
    } else {
        StatusCode::UNPROCESSABLE_ENTITY
    };
    (status, Json(report)).into_response()
}

/// Token; ends an open incident as an operator decides (`how: "api"`): 200 with the resolved
/// incident, 404 for an unknown one, 409 for one already resolved.
async fn resolve_incident(
    State(s): State<AppState>,
    Path(id): Path<u64>,
    headers: HeaderMap,
) -> Response {
    if let Err(r) = authorize(&s, &headers) {
        return r;
    }
    let Some(found) = s.incidents.get(id) else {
        return error(StatusCode::NOT_FOUND, format!("no incident {id} in memory"));
    };
    if found.state == IncidentState::Resolved {
        return (StatusCode::CONFLICT, Json(found)).into_response();
    }
    match s
        .control
        .resolve_incident(found.agent, found.monitor, id)
        .await
    {
        Some(Some(i)) => Json(i).into_response(),
        Some(None) => error(
            StatusCode::CONFLICT,
            format!("incident {id} is no longer open"),
        ),
        None => error(StatusCode::SERVICE_UNAVAILABLE, "the daemon is stopping"),
    }
}

#[cfg(test)]
mod tests {
    use super::bearer;

    #[test]
    fn the_bearer_scheme_is_case_insensitive_and_other_schemes_are_not_bearer() {
        for v in [
            "Bearer s3cret-token",
            "bearer s3cret-token",
            "BEARER   s3cret-token ",
        ] {
            assert_eq!(bearer(v), Some("s3cret-token"), "{v}");
        }
        assert_eq!(bearer("Basic czNjcmV0"), None);
        assert_eq!(bearer("Bearer"), None);
        assert_eq!(bearer("Bearers s3cret-token"), None);
    }
}
