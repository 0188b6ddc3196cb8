//! pendulab's lab server: sessions over HTTP, the real-time 1 kHz loop, the run store.
//!
//! # Layout
//! - [`config`]: options from defaults, a TOML file, `PENDULAB_*` variables and flags.
//! - [`api`]: the axum router, its layers and the handlers under `/api/v1`.
//! - [`openapi`]: the OpenAPI 3.1 document, generated from the route table and the types.
//! - [`problem`]: RFC 9457 problem responses and the JSON body extractor.
//! - [`auth`]: the one hook every mutating request passes through (allows all for now).
//! - [`session`]: sessions and their state machine (idle → running ⇄ paused → ended).
//! - [`rt`]: the real-time shards that pace sessions against absolute deadlines.
//! - [`external`]: the external controller's channel: observations out, torques in, stats.
//! - [`stats`]: the loop's timing histograms and counters.
//! - [`plant`]: which [`pendulab_control::plant::Plant`] a session drives.
//! - [`store`]: the SQLite run store and its writer thread.
//! - [`export`]: a run's samples as CSV or MCAP.
//! - [`metrics`]: `/metrics` in the Prometheus text format.
//! - [`shutdown`]: SIGINT/SIGTERM handling.
//! - [`telemetry`]: per-session fan-out of the loop's samples and events to subscribers.
//! - [`ws`]: the WebSocket stream of a session (`/api/v1/sessions/{id}/stream`).
//! - [`foxglove`]: the Foxglove WebSocket protocol at `/foxglove`.
//! - [`zenoh_link`]: the zenoh session: telemetry, events, liveliness, queryables, commands.
//!
//! [`run`] takes a bound listener, so a test binds `127.0.0.1:0` and knows the address.

pub mod api;
pub mod auth;
pub mod config;
pub mod export;
pub mod external;
pub mod foxglove;
pub mod metrics;
pub mod openapi;
pub mod plant;
pub mod problem;
pub mod rt;
pub mod session;
pub mod shutdown;
pub mod stats;
pub mod store;
pub mod telemetry;
pub mod ws;
pub mod zenoh_link;

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

pub use config::Config;

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The run store.
    #[error(transparent)]
    Store(#[from] store::StoreError),
    /// The real-time scheduler.
    #[error(transparent)]
    Rt(#[from] rt::RtError),
    /// Serving HTTP.
    #[error("http: {0}")]
    Io(#[from] std::io::Error),
    /// zenoh could not start.
    #[error(transparent)]
    Zenoh(#[from] zenoh_link::ZenohError),
    /// A startup or shutdown task.
    #[error("task: {0}")]
    Task(#[from] tokio::task::JoinError),
}

/// Serves until `shutdown` resolves, then stops every running session with zero torque
/// (their runs finalized as stopped), lets the recorder commit and closes the database.
pub async fn run(
    listener: tokio::net::TcpListener,
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    let dir = config.data_dir.clone();
    let queue = config.recorder_queue_batches;
    let store =
        Arc::new(tokio::task::spawn_blocking(move || store::Store::open(&dir, queue)).await??);
    let scheduler = Arc::new(rt::Scheduler::new(
        config.shard_count(),
        Duration::from_micros(config.spin_margin_us),
        config.rt_priority,
    )?);
    let sessions = {
        let (store, scheduler) = (store.clone(), scheduler.clone());
        let (max_sessions, max_steps) = (config.max_sessions, config.max_run_steps);
        Arc::new(
            tokio::task::spawn_blocking(move || {
                session::Sessions::new(store, scheduler, max_sessions, max_steps)
            })
            .await?,
        )
    };
    let state = api::AppState {
        sessions,
        store: store.clone(),
        metrics: Arc::new(metrics::Metrics::default()),
        node: config.node.clone().into(),
        max_run_steps: config.max_run_steps,
        batch_permits: Arc::new(tokio::sync::Semaphore::new(config.shard_count())),
        openapi: Arc::new(openapi::document()),
    };
    let zenoh =
        zenoh_link::ZenohLink::start(&config.zenoh, &config.node, state.sessions.clone()).await?;
    let sessions_for_telemetry = state.sessions.clone(); // telemetry
    let app = api::router(state, config.max_body_bytes);
    let addr = listener.local_addr()?;
    tracing::info!(%addr, node = %config.node, db = %store.path().display(), shards = config.shard_count(), "pendulab-server listening on http://{addr}");
    // telemetry: TCP_NODELAY and a bounded kernel send buffer on every connection.
    use axum::serve::ListenerExt as _;
    let listener = listener.tap_io(ws::tune_socket);
    let served = axum::serve(listener, app)
        .with_graceful_shutdown(shutdown)
        .await;
    tracing::info!("stopping sessions and closing the run store");
    tokio::task::spawn_blocking(move || {
        scheduler.shutdown();
        store.close();
    })
    .await?;
    sessions_for_telemetry.close_telemetry().await; // telemetry: hub tasks end, streams close
    if let Some(z) = zenoh {
        z.shutdown().await;
    }
    served?;
    tracing::info!("pendulab-server stopped");
    Ok(())
}
