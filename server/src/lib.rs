//! pendulab's lab server: thin adapters over [`pendulab_lab::Lab`], which holds sessions,
//! runs, the real-time loop and the run store. This crate only translates to HTTP and zenoh.
//!
//! # Layout
//! Each module imports only from those listed above it.
//! - [`options`]: how an option written once yields its flag, variable, file key and
//!   default, and the precedence between them.
//! - [`shutdown`]: SIGINT/SIGTERM handling.
//! - [`zenoh_link`]: the zenoh adapter: telemetry, events, liveliness, queryables, commands.
//! - [`config`]: options from defaults, a TOML file, `PENDULAB_*` variables and flags.
//! - [`http`]: the HTTP adapter: router, handlers, WebSocket, Foxglove, OpenAPI, problem
//!   documents, metrics, the auth hook.
//!
//! [`run`] takes a bound listener, so a test binds `127.0.0.1:0` and knows the address.

pub mod config;
pub mod http;
pub mod options;
pub mod shutdown;
pub mod zenoh_link;

use std::future::Future;
use std::sync::Arc;
use std::time::Duration;

pub use config::Config;

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServerError {
    /// The lab could not open (its store, its shards).
    #[error(transparent)]
    Lab(#[from] pendulab_lab::LabError),
    /// Serving HTTP.
    #[error("http: {0}")]
    Io(#[from] std::io::Error),
    /// zenoh could not start.
    #[error(transparent)]
    Zenoh(#[from] zenoh_link::ZenohError),
    /// A startup or shutdown task.
    #[error("task: {0}")]
    Task(#[from] tokio::task::JoinError),
    /// The HTTPS certificate, key or client CA.
    #[error("https: {0}")]
    Tls(#[from] http::tls::TlsError),
}

/// Serves until `shutdown` resolves, then stops every running session with zero torque
/// (their runs finalized as stopped), lets the recorder commit and closes the database.
pub async fn run(
    listener: tokio::net::TcpListener,
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServerError> {
    serve(listener, config, shutdown, |_| {}).await
}

/// [`run`], calling `ready` with the address once the lab is open and the admin token
/// file written, just before the first request is accepted.
pub async fn serve(
    listener: tokio::net::TcpListener,
    config: Config,
    shutdown: impl Future<Output = ()> + Send + 'static,
    ready: impl FnOnce(std::net::SocketAddr),
) -> Result<(), ServerError> {
    // Before anything opens: a certificate that cannot be read stops the start here.
    let tls = match (&config.tls_cert, &config.tls_key) {
        (Some(cert), Some(key)) => Some(http::tls::server_config(&http::tls::TlsFiles {
            cert: cert.clone(),
            key: key.clone(),
            client_ca: config.tls_client_ca.clone(),
        })?),
        _ => None,
    };
    let lab_config = pendulab_lab::lab::LabConfig {
        data_dir: config.data_dir.clone(),
        recorder_queue_batches: config.recorder_queue_batches,
        shards: config.shard_count(),
        spin_margin: Duration::from_micros(config.spin_margin_us),
        rt: config.rt_options(),
        max_sessions: config.max_sessions,
        max_sessions_per_owner: config.max_sessions_per_owner,
        max_run_steps: config.max_run_steps,
        max_devices: config.max_devices,
        recorder_backlog_bytes: config.recorder_backlog_mb << 20,
        stream_buffer_bytes: config.stream_buffer_kb << 10,
        stream_budget_bytes: config.stream_budget_mb << 20,
        studies: pendulab_lab::studies::StudyOptions {
            threads: config.study_threads,
            low_priority: config.study_low_priority,
            ..Default::default()
        },
    };
    let lab =
        Arc::new(tokio::task::spawn_blocking(move || pendulab_lab::Lab::open(&lab_config)).await??);
    if config.no_auth {
        tracing::warn!(
            "AUTH IS OFF (--no-auth): anyone who reaches {} may create, drive, e-stop and \
             delete every session. Use this only for one user on a laptop.",
            config.listen
        );
    } else {
        let (tokens, dir) = (lab.tokens.clone(), config.data_dir.clone());
        match tokio::task::spawn_blocking(move || tokens.bootstrap_admin(&dir)).await?? {
            Some(path) => {
                tracing::info!(path = %path.display(), "first start: the admin token was written to this file (mode 0600); the CLI reads it from there")
            }
            None => tracing::debug!("an admin token exists"),
        }
    }
    let auth = http::auth::Auth::new(http::auth::AuthOptions {
        enabled: !config.no_auth,
        public_read: config.public_read,
        allowed_origins: config.allowed_origins.clone(),
        rate_per_s: config.rate_limit_per_s,
        rate_burst: config.rate_limit_burst,
        max_streams: config.max_streams_per_token,
        max_streams_per_session: config.max_streams_per_session,
        max_streams_total: config.max_streams,
    });
    let addr = listener.local_addr()?;
    let mut zenoh =
        zenoh_link::ZenohLink::start(&config.zenoh, &config.node, lab.sessions.clone()).await?;
    if let Some(z) = zenoh.as_mut() {
        z.publish_studies(&config.node, lab.studies.events());
        z.publish_info(node_info(&config, addr, &lab)).await?;
    }
    let conns = Arc::new(http::listen::ConnStats::default());
    let state = http::AppState {
        conns: conns.clone(),
        auth: Arc::new(auth),
        lab: lab.clone(),
        metrics: Arc::new(http::metrics::Metrics::default()),
        node: config.node.clone().into(),
        openapi: Arc::new(http::openapi::document()),
        sites: zenoh.as_ref().map(|z| z.sites()),
    };
    if config.test_hooks {
        tracing::warn!(
            "TEST HOOKS ARE ON (--test-hooks): an admin may freeze a session's control loop \
             (POST /api/v1/test/sessions/{{id}}/freeze). Never on a lab with real rigs."
        );
    }
    let app = http::router_with(state, config.max_body_bytes, config.test_hooks);
    let scheme = config.scheme();
    tracing::info!(%addr, node = %config.node, db = %lab.db_path().display(), shards = config.shard_count(), client_certificates = config.tls_client_ca.is_some(), "pendulab-server listening on {scheme}://{addr}");
    let listen = http::listen::ListenOptions {
        max_connections: match config.max_connections {
            0 => http::listen::default_max_connections(),
            n => n,
        },
        header_timeout: Duration::from_secs_f64(config.header_timeout_s),
    };
    tracing::info!(
        max_connections = listen.max_connections,
        header_timeout_s = config.header_timeout_s,
        "accepting"
    );
    ready(addr);
    // telemetry: TCP_NODELAY and a bounded kernel send buffer on every connection.
    let served = http::listen::serve(
        listener,
        app,
        listen,
        conns,
        http::ws::tune_socket,
        tls,
        shutdown,
    )
    .await;
    tracing::info!("stopping sessions and closing the run store");
    lab.shutdown().await; // loops stop with zero torque, the store commits, hubs close
    if let Some(z) = zenoh {
        z.shutdown().await;
    }
    served?;
    tracing::info!("pendulab-server stopped");
    Ok(())
}

/// What the node answers on `pendulab/<node>/info`: its advertised URL, version and rigs.
fn node_info(
    config: &Config,
    bound: std::net::SocketAddr,
    lab: &Arc<pendulab_lab::Lab>,
) -> zenoh_link::sites::InfoSource {
    let url = config::advertised_url(config.public_url.as_deref(), config.scheme(), bound);
    let (node, lab) = (config.node.clone(), lab.clone());
    Arc::new(move || pendulab_protocol::sites::NodeInfo {
        v: pendulab_protocol::SCHEMA_VERSION,
        node: node.clone(),
        url: url.clone(),
        version: env!("CARGO_PKG_VERSION").to_string(),
        devices: lab.devices.list().unwrap_or_default(),
    })
}
