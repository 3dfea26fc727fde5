//! The daemon: `envdrift serve` around the core pipeline.
//!
//! ```text
//! Zenoh callbacks --try_send--> bounded ingest queue --> processing thread (Engine: decode,
//!   join, one Pipeline per agent x monitor, incidents) --alarms, incidents--> alarm writer
//!   thread (log + fsync, then Zenoh publish, /alarms and /incidents stores, SSE broadcast)
//! HTTP (axum, tokio) reads shared views and metrics; reset and reload are commands the
//!   processing thread applies between messages.
//! processing thread --every checkpoint.interval and at stop: encoded pipeline states-->
//!   checkpoint writer thread (temp file, fsync, rename); read back at start
//! ```
//!
//! Zenoh's threads never block on us (a full queue drops and counts), the processing thread
//! never waits on disk (alarms and checkpoints go to their own threads), and an alarm is on
//! disk before it is published anywhere.

// The stages, in the one direction data flows (docs/architecture.md); a stage may use the ones
// before it and the shared rooms below, never one after it (tests/architecture.rs).
pub mod control;
pub mod engine;
pub mod http;
pub mod ingest;
pub mod outlet;

// Shared by the stages, below all of them.
pub mod config;
pub mod metrics;
mod ratelog;
pub mod record;
pub mod systemd;
pub mod view;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, RecvTimeoutError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tokio::sync::mpsc as mpsc_async;
use tokio::sync::{broadcast, watch};

pub use config::{Config, ConfigError};
pub use control::reload::ReloadReport;
pub use control::{Control, ReloadError};

use control::set_model_info;
use engine::checkpoint::Checkpointer;
use engine::{Command, Engine, EngineLimits};
use ingest::bus::Inbound;
use ingest::queue::{IngestRx, IngestTx};
use metrics::Metrics;
use outlet::alarms::{AlarmLog, AlarmStore};
use view::AgentsView;

#[derive(Debug, thiserror::Error)]
pub enum DaemonError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error(transparent)]
    Monitor(#[from] engine::monitor_def::LoadError),
    #[error(transparent)]
    AlarmLog(#[from] outlet::alarms::AlarmLogError),
    #[error(transparent)]
    Bus(#[from] ingest::bus::BusError),
    #[error("http.listen {addr}: {source}")]
    Http {
        addr: SocketAddr,
        #[source]
        source: std::io::Error,
    },
    #[error("internal: {0}")]
    Internal(String),
}

/// A running daemon. Dropping it without [`Daemon::shutdown`] leaves threads to die with the
/// process; call `shutdown` to drain queues and flush the alarm log.
pub struct Daemon {
    http_addr: SocketAddr,
    probe_addr: Option<SocketAddr>,
    probe_task: Option<tokio::task::JoinHandle<()>>,
    view: Arc<AgentsView>,
    control: Arc<Control>,
    ready: Arc<AtomicBool>,
    metrics: Metrics,
    stop_tx: watch::Sender<bool>,
    session: zenoh::Session,
    subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    membership: Option<ingest::membership::Membership>,
    ingest: IngestTx<zenoh::sample::Sample>,
    worker: JoinHandle<()>,
    writer: JoinHandle<()>,
    http_task: tokio::task::JoinHandle<()>,
    budget_task: tokio::task::JoinHandle<()>,
}

/// A write beyond a file-size limit (RLIMIT_FSIZE, systemd's `LimitFSIZE=`) raises SIGXFSZ,
/// whose default action ends the process; ignored, the write fails with EFBIG instead, which
/// the alarm log handles as it handles a full disk (cut back, retried, not ready meanwhile).
fn ignore_file_size_signal() {
    // SAFETY: setting a signal's disposition to SIG_IGN installs no handler code, so it cannot
    // race with or run anything; the call only changes the process's disposition table.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
}

impl Daemon {
    /// Loads models, opens the alarm log and the Zenoh session, binds HTTP, and reports ready
    /// (to `/readyz` and systemd) only once all of that has worked.
    pub async fn start(config: Config) -> Result<Self, DaemonError> {
        ignore_file_size_signal();
        let (metrics, registry) = Metrics::new();
        let token = config.token()?.map(Arc::<str>::from);
        if !config.http.listen.ip().is_loopback() {
            tracing::warn!(listen = %config.http.listen, token = token.is_some(), "HTTP is served beyond this machine: every GET endpoint (alarms, incidents, agents, metrics) answers anyone who can reach it; only the state-changing ones need the token");
        }
        let monitor_cfgs = config.monitors.clone();
        let monitors =
            tokio::task::spawn_blocking(move || engine::monitor_def::load_all(&monitor_cfgs))
                .await
                .map_err(|e| DaemonError::Internal(e.to_string()))??;
        set_model_info(&metrics, &[], &monitors);
        for m in &monitors {
            tracing::info!(monitor = %m.name, kind = %m.kind_name(), model_id = %m.model.id, source = %m.source, detector = m.detector.name(), "monitor loaded");
        }

        // Bind before any thread or session exists, so a taken port fails cleanly.
        let listener = tokio::net::TcpListener::bind(config.http.listen)
            .await
            .map_err(|source| DaemonError::Http {
                addr: config.http.listen,
                source,
            })?;
        let http_addr = listener.local_addr().map_err(|source| DaemonError::Http {
            addr: config.http.listen,
            source,
        })?;
        let probe_listener = match config.http.probe_listen {
            Some(addr) => {
                let l = tokio::net::TcpListener::bind(addr)
                    .await
                    .map_err(|source| DaemonError::Http { addr, source })?;
                let bound = l
                    .local_addr()
                    .map_err(|source| DaemonError::Http { addr, source })?;
                Some((l, bound))
            }
            None => None,
        };
        let probe_addr = probe_listener.as_ref().map(|(_, a)| *a);
        let (log, loaded) = AlarmLog::open(&config.alarms.log, config.alarms.memory)?;
        tracing::info!(path = %config.alarms.log.display(), alarms = loaded.total, unreadable_lines = loaded.bad_lines, torn_bytes_cut = loaded.torn_bytes, next_seq = log.next_seq(), "alarm log opened");
        if let Some(w) = &loaded.marks_warning {
            tracing::warn!("alarm log marks: {w}");
        }
        let store = Arc::new(AlarmStore::new(loaded.recent, config.alarms.memory));
        let open_incidents = loaded.incidents.open();
        // Ids an earlier run handed out but could not log (the marks file) are not reused.
        let next_incident = loaded.incidents.next_id().max(log.incident_floor());
        tracing::info!(
            records = loaded.incident_records,
            open = open_incidents.len(),
            "incidents rebuilt from the alarm log"
        );
        metrics.count_open(&open_incidents);
        let incidents = Arc::new(outlet::incidents::IncidentStore::new(loaded.incidents));
        let (live, _) = broadcast::channel(config.limits.sse_buffer);

        let session = ingest::bus::open(&config.zenoh, config.limits.max_message_bytes).await?;
        tracing::info!(mode = config.zenoh.mode.as_str(), listen = ?config.zenoh.listen, connect = ?config.zenoh.connect, "zenoh session open");

        let prefix = config.bus.prefix.clone();
        let membership = match &config.fleet.name {
            Some(name) => {
                let me = config
                    .fleet
                    .member
                    .clone()
                    .unwrap_or_else(|| session.zid().to_string());
                let f = Arc::new(ingest::fleet::Fleet::new(
                    name,
                    &me,
                    metrics.fleet_members.clone(),
                ));
                Some(ingest::membership::join(&session, &prefix, f).await?)
            }
            None => {
                metrics.fleet_members.set(1);
                None
            }
        };
        let fleet = membership.as_ref().map(|m| Arc::clone(&m.fleet));
        let (alarm_tx, alarm_rx) =
            mpsc::sync_channel::<outlet::writer::Queued>(outlet::writer::QUEUE);
        let log_health = Arc::new(outlet::writer::LogHealth::default());
        let writer = {
            let outlets = outlet::Outlets {
                session: session.clone(),
                prefix: prefix.clone(),
                alarms: Arc::clone(&store),
                incidents: Arc::clone(&incidents),
                live: live.clone(),
                metrics: metrics.clone(),
            };
            let metrics = metrics.clone();
            let health = Arc::clone(&log_health);
            std::thread::Builder::new()
                .name("envdrift-alarms".into())
                .spawn(move || {
                    outlet::writer::run(alarm_rx, log, |r| outlets.deliver(r), &metrics, &health)
                })
                .map_err(|e| DaemonError::Internal(e.to_string()))?
        };

        let view = Arc::new(AgentsView::default());
        let (ingest, ingest_rx) =
            ingest::queue::queue(config.limits.ingest_queue, config.limits.ingest_queue_bytes);
        let (cmd_tx, cmd_rx) = mpsc::channel::<Command>();
        let mut engine = Engine::new(
            prefix.clone(),
            monitors.clone(),
            EngineLimits::from_config(&config.limits),
            metrics.clone(),
            Arc::clone(&view),
            alarm_tx,
        )
        .with_fleet(fleet.clone());
        engine.restore_incidents(open_incidents, next_incident, Instant::now());
        let sweep_every = (config.limits.agent_idle_timeout / 8)
            .clamp(Duration::from_millis(100), Duration::from_secs(10));
        let checkpointer = start_checkpoints(&config, &mut engine, &metrics).await?;
        let worker = std::thread::Builder::new()
            .name("envdrift-process".into())
            .spawn({
                let waited = metrics.ingest_wait_seconds.clone();
                move || process(engine, ingest_rx, cmd_rx, sweep_every, checkpointer, waited)
            })
            .map_err(|e| DaemonError::Internal(e.to_string()))?;

        let keys = ingest::shard::subscriptions(&prefix, &config.subscribed_patterns());
        tracing::info!(keys = ?keys, "subscribing");
        let subscribers = ingest::bus::subscribe(
            &session,
            ingest::bus::Intake {
                prefix: prefix.clone(),
                keys,
                max_message_bytes: config.limits.max_message_bytes,
                fleet: fleet.clone(),
            },
            ingest.clone(),
            &metrics,
        )
        .await?;

        let control = Arc::new(Control::new(
            cmd_tx,
            config.clone(),
            monitors,
            metrics.clone(),
        ));
        let ready = Arc::new(AtomicBool::new(false));
        let (stop_tx, stop_rx) = watch::channel(false);
        let budgets = Arc::new(control::budget::BudgetView::default());
        let budget_task = tokio::spawn(control::budget::run(
            Arc::clone(&control),
            Arc::clone(&view),
            fleet.clone(),
            Arc::clone(&budgets),
            stop_rx.clone(),
        ));
        let state = http::AppState {
            ready: Arc::clone(&ready),
            log_health,
            registry: Arc::new(registry),
            metrics: metrics.clone(),
            view: Arc::clone(&view),
            budgets,
            store,
            incidents,
            live,
            token,
            control: Arc::clone(&control),
            stopping: stop_rx.clone(),
            fleet: fleet.clone(),
        };
        // The probes' own listener first: it shares the state, not the main one's slots.
        let probe_task = probe_listener.map(|(listener, addr)| {
            let app = http::probe_router(state.clone());
            let limits = config::HttpConfig {
                header_read_timeout: http::server::PROBE_HEADER_TIMEOUT,
                max_connections: http::server::PROBE_CONNECTIONS,
                ..config.http.clone()
            };
            let (connections, stop_rx) = (metrics.probe.clone(), stop_rx.clone());
            tracing::info!(%addr, "http probe listener (/livez, /readyz) listening");
            tokio::spawn(async move {
                http::server::serve(listener, app, &limits, connections, stop_rx).await;
            })
        });
        let app = http::router(state);
        let http_task = {
            let (limits, connections) = (config.http.clone(), metrics.http.clone());
            tokio::spawn(async move {
                http::server::serve(listener, app, &limits, connections, stop_rx).await;
            })
        };
        tracing::info!(addr = %http_addr, "http listening");

        ready.store(true, Ordering::SeqCst);
        metrics.up.set(1);
        systemd::ready();
        tracing::info!("ready");
        Ok(Self {
            http_addr,
            probe_addr,
            probe_task,
            view,
            control,
            ready,
            metrics,
            stop_tx,
            session,
            subscribers,
            membership,
            ingest,
            worker,
            writer,
            http_task,
            budget_task,
        })
    }

    /// The bound HTTP address (useful with port 0).
    pub fn http_addr(&self) -> SocketAddr {
        self.http_addr
    }

    /// The probe listener's bound address, when `http.probe_listen` is set.
    pub fn probe_addr(&self) -> Option<SocketAddr> {
        self.probe_addr
    }

    pub fn control(&self) -> Arc<Control> {
        Arc::clone(&self.control)
    }

    /// What `/agents` shows: per agent and monitor, steps, alarms and the last score.
    pub fn agents(&self) -> Vec<view::AgentJson> {
        self.view.json()
    }

    /// Graceful stop: readiness fails first, intake stops, queued messages are processed,
    /// the final checkpoint is written, the alarm log is synced and queued alarms published,
    /// then HTTP and Zenoh close.
    pub async fn shutdown(self) -> Result<(), DaemonError> {
        tracing::info!("stopping");
        self.ready.store(false, Ordering::SeqCst);
        // No recalibration is swapped in while the daemon stops.
        self.budget_task.abort();
        self.metrics.up.set(0);
        systemd::stopping();
        for s in self.subscribers {
            if let Err(e) = s.undeclare().await {
                tracing::warn!(error = %e, "undeclaring a subscriber failed");
            }
        }
        let ingest = self.ingest;
        let worker = self.worker;
        let writer = self.writer;
        tokio::task::spawn_blocking(move || {
            // Behind everything already queued.
            ingest.stop();
            drop(ingest);
            let w = worker.join();
            // The engine (and with it the alarm sender) is gone: the writer drains and ends.
            let a = writer.join();
            w.and(a)
        })
        .await
        .map_err(|e| DaemonError::Internal(e.to_string()))?
        .map_err(|_| DaemonError::Internal("a daemon thread panicked".into()))?;
        // Everything queued is scored: now the other fleet members may take the agents over.
        if let Some(m) = self.membership {
            m.leave().await;
        }
        let _ = self.stop_tx.send(true);
        if tokio::time::timeout(Duration::from_secs(10), self.http_task)
            .await
            .is_err()
        {
            tracing::warn!("http server did not stop within 10 s");
        }
        if let Some(t) = self.probe_task
            && tokio::time::timeout(Duration::from_secs(10), t)
                .await
                .is_err()
        {
            tracing::warn!("http probe listener did not stop within 10 s");
        }
        if let Err(e) = self.session.close().await {
            tracing::warn!(error = %e, "closing the zenoh session failed");
        }
        tracing::info!("stopped");
        Ok(())
    }
}

/// What the process asks of a running daemon: `envdrift serve` turns SIGHUP into `Reload` and
/// SIGTERM or SIGINT into `Stop`; tests send them directly.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// Re-read the configuration file and every model (as `POST /reload`).
    Reload,
    /// Stop gracefully.
    Stop,
}

/// Starts the daemon, applies each signal as it comes, and stops it gracefully on `Stop` or
/// when every sender is gone. The one loop the binary and the tests share.
pub async fn run(
    config: Config,
    mut signals: mpsc_async::Receiver<Signal>,
) -> Result<(), DaemonError> {
    let daemon = Daemon::start(config).await?;
    while let Some(signal) = signals.recv().await {
        match signal {
            Signal::Reload => {
                tracing::info!("reloading");
                let report = daemon.control().reload().await;
                if !report.ok {
                    tracing::warn!("{}", report.summary());
                }
            }
            Signal::Stop => break,
        }
    }
    daemon.shutdown().await
}

/// Reads the checkpoint (if checkpoints are on) into the engine and starts the writer.
async fn start_checkpoints(
    config: &Config,
    engine: &mut Engine,
    metrics: &Metrics,
) -> Result<Option<Checkpointer>, DaemonError> {
    let Some(path) = config.checkpoint_path() else {
        tracing::info!("checkpoints are off: detectors start fresh at every start");
        metrics.checkpoint_load("off");
        return Ok(None);
    };
    let (p, m) = (path.clone(), metrics.clone());
    let saved = tokio::task::spawn_blocking(move || engine::checkpoint::read_at_start(&p, &m))
        .await
        .map_err(|e| DaemonError::Internal(e.to_string()))?;
    if let Some(mut saved) = saved {
        engine::checkpoint::retain_subscribed(&mut saved, &config.subscribed_patterns(), metrics);
        engine.restore(saved);
    }
    Checkpointer::start(path, config.checkpoint.interval, metrics.clone())
        .map(Some)
        .map_err(|e| DaemonError::Internal(e.to_string()))
}

/// The processing thread: messages in order, commands between messages, idle agents evicted
/// every `sweep_every`, periodic checkpoints, watchdog pings; a final checkpoint once the
/// queue is drained.
fn process(
    mut engine: Engine,
    rx: IngestRx<zenoh::sample::Sample>,
    commands: mpsc::Receiver<Command>,
    sweep_every: Duration,
    mut checkpointer: Option<Checkpointer>,
    waited: metrics::Seconds,
) {
    let binary = ingest::bus::binary_encoding();
    let mut watchdog = systemd::Watchdog::from_env();
    let tick = watchdog.tick().min(sweep_every);
    let mut last_sweep = Instant::now();
    loop {
        let wait = checkpointer
            .as_ref()
            .map_or(tick, |c| c.until_due().min(tick));
        match rx.recv_timeout(wait) {
            Ok(Inbound::Message(sample, len, queued)) => {
                waited.0.observe(queued.elapsed().as_secs_f64());
                let payload = sample.payload().to_bytes();
                engine.handle(
                    sample.key_expr().as_str(),
                    ingest::bus::is_binary(&sample, &binary),
                    &payload,
                );
                drop(payload);
                drop(sample);
                rx.release(len);
            }
            Ok(Inbound::Stop) | Err(RecvTimeoutError::Disconnected) => break,
            Err(RecvTimeoutError::Timeout) => {}
        }
        while let Ok(cmd) = commands.try_recv() {
            engine.command(cmd);
        }
        engine.check_fleet();
        if last_sweep.elapsed() >= sweep_every {
            last_sweep = Instant::now();
            engine.evict_idle(last_sweep);
            engine.set_queued_bytes(rx.queued_bytes());
        }
        if let Some(c) = checkpointer.as_mut() {
            c.maybe_take(|| engine.checkpoint());
        }
        watchdog.maybe_ping();
    }
    if let Some(c) = checkpointer {
        c.finish(&engine.checkpoint(), engine.agents());
    }
    tracing::info!(agents = engine.agents(), "processing stopped");
}
