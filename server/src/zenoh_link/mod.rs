//! The server on zenoh: one session per process, how a lab grows past one machine.
//!
//! Key layout: see [`pendulab_protocol::keys`]. The node declares a liveliness token
//! `pendulab/<node>` and a queryable `pendulab/<node>/sessions` (the list, as
//! `GET /api/v1/sessions`); each session gets its own task ([`session_link`]) with its
//! publishers, state queryable, command subscribers and token.
//!
//! # Layout
//! - [`conf`]: the options and the one place they become a `zenoh::Config`.
//! - `session_link`: one session's zenoh entities, owned by one task.
//! - `feed`: the session hub's telemetry as JSON payloads.
//! - `commands`: `cmd/reference`, `cmd/estop`, `cmd/torque`: parsed, validated, applied.
//!
//! Tasks: [`ZenohLink::start`] spawns the node task; it starts a session task for each
//! session that exists and stops it when the session is deleted (it follows
//! [`Sessions::changes`]). [`ZenohLink::shutdown`] stops the node task, which stops
//! every session task, and then closes the zenoh session. [`ZenohLink::publish_studies`]
//! puts design studies' progress on `pendulab/<node>/studies/<id>/progress`;
//! [`ZenohLink::publish_info`] answers `pendulab/<node>/info`; [`ZenohLink::sites`] is the
//! view of every node ([`sites`]). Both tasks are aborted at shutdown.

pub mod conf;
pub mod sites;

mod commands;
mod feed;
mod session_link;

use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

use pendulab_protocol::keys;
use pendulab_protocol::session::SessionList;
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use zenoh::bytes::Encoding;
use zenoh::query::Query;

pub use conf::{ZenohMode, ZenohOptions};

use pendulab_lab::session::Sessions;
use session_link::SessionLink;

/// Queued session-list queries before new ones are dropped.
const QUERY_QUEUE: usize = 32;
/// How long the node task may take to stop its session tasks.
const SHUTDOWN_TIMEOUT: Duration = Duration::from_secs(5);

/// Why zenoh could not start, or a declaration failed.
#[derive(Debug, thiserror::Error)]
pub enum ZenohError {
    /// The configuration could not be built.
    #[error(transparent)]
    Conf(#[from] conf::ConfError),
    /// A zenoh call failed (zenoh's errors are boxed trait objects; kept as text).
    #[error("zenoh: {what}: {message}")]
    Zenoh {
        /// What was being done.
        what: &'static str,
        /// zenoh's message.
        message: String,
    },
    /// The node name cannot be a key-expression chunk.
    #[error("node name {0:?} cannot be used in zenoh keys (no '/', '*', '$', '#', '?', spaces)")]
    Node(String),
}

/// Maps a zenoh error to [`ZenohError::Zenoh`] with what was being done.
fn zerr(what: &'static str) -> impl Fn(zenoh::Error) -> ZenohError {
    move |e| ZenohError::Zenoh {
        what,
        message: e.to_string(),
    }
}

/// What the node task and every session task share.
struct NodeCtx {
    session: zenoh::Session,
    node: Arc<str>,
    sessions: Arc<Sessions>,
    /// Telemetry batches per second per session.
    batch_hz: f64,
}

/// The open zenoh session and the node task that serves it.
pub struct ZenohLink {
    session: zenoh::Session,
    stop: watch::Sender<bool>,
    task: JoinHandle<()>,
    /// Publishes design-study progress ([`ZenohLink::publish_studies`]); aborted at shutdown.
    studies: Option<JoinHandle<()>>,
    /// Answers `pendulab/<node>/info` ([`ZenohLink::publish_info`]); aborted at shutdown.
    info: Option<JoinHandle<()>>,
    node: Arc<str>,
}

impl ZenohLink {
    /// Opens the zenoh session for node `node`, declares the node's token and queryable,
    /// and starts following `sessions`. `Ok(None)` when zenoh is disabled.
    pub async fn start(
        opts: &ZenohOptions,
        node: &str,
        sessions: Arc<Sessions>,
    ) -> Result<Option<ZenohLink>, ZenohError> {
        if !opts.enabled {
            tracing::info!("zenoh disabled (--no-zenoh)");
            return Ok(None);
        }
        if !keys::is_valid_chunk(node) {
            return Err(ZenohError::Node(node.to_string()));
        }
        let (session, listen) = open(opts, node).await?;
        tracing::info!(
            zid = %session.zid(),
            node,
            listen = %listen,
            connect = %opts.connect.join(","),
            "zenoh session open; publishing under {}/**",
            keys::node(node)
        );
        let ctx = Arc::new(NodeCtx {
            session: session.clone(),
            node: node.into(),
            sessions,
            batch_hz: opts.batch_hz,
        });
        let (qtx, queries) = mpsc::channel::<Query>(QUERY_QUEUE);
        let list_queryable = session
            .declare_queryable(keys::sessions(node))
            .callback(move |q| {
                if qtx.try_send(q).is_err() {
                    tracing::debug!("sessions query dropped: queue full");
                }
            })
            .await
            .map_err(zerr("declaring the sessions queryable"))?;
        let token = session
            .liveliness()
            .declare_token(keys::node(node))
            .await
            .map_err(zerr("declaring the node's liveliness token"))?;
        let (stop, stopped) = watch::channel(false);
        let task = tokio::spawn(async move {
            node_task(ctx, queries, stopped).await;
            // Token first, so a watcher sees the node go before its queryable.
            if let Err(e) = token.undeclare().await {
                tracing::debug!(error = %e, "undeclaring the node token");
            }
            if let Err(e) = list_queryable.undeclare().await {
                tracing::debug!(error = %e, "undeclaring the sessions queryable");
            }
        });
        Ok(Some(ZenohLink {
            session,
            stop,
            task,
            studies: None,
            info: None,
            node: node.into(),
        }))
    }

    /// The zenoh session (for tests and benchmarks in-process).
    pub fn session(&self) -> &zenoh::Session {
        &self.session
    }

    /// Answers `pendulab/<node>/info` with what `info` makes at each query.
    pub async fn publish_info(&mut self, info: sites::InfoSource) -> Result<(), ZenohError> {
        let task = sites::serve_info(self.session.clone(), self.node.to_string(), info).await?;
        self.info = Some(task);
        Ok(())
    }

    /// The view of every node on the network, for the HTTP API.
    pub fn sites(&self) -> sites::SitesView {
        sites::SitesView::new(self.session.clone(), self.node.clone())
    }

    /// Puts every design study's progress on `pendulab/<node>/studies/<id>/progress`
    /// (StudyProgress JSON), from the lab's event channel. A subscriber that lags loses
    /// the oldest events (a later one says more), never blocking the studies.
    pub fn publish_studies(
        &mut self,
        node: &str,
        mut events: tokio::sync::broadcast::Receiver<pendulab_protocol::study::StudyProgress>,
    ) {
        let (session, node) = (self.session.clone(), node.to_string());
        self.studies = Some(tokio::spawn(async move {
            use tokio::sync::broadcast::error::RecvError;
            loop {
                let p = match events.recv().await {
                    Ok(p) => p,
                    Err(RecvError::Lagged(n)) => {
                        tracing::debug!(missed = n, "study progress events skipped");
                        continue;
                    }
                    Err(RecvError::Closed) => break,
                };
                let Ok(body) = serde_json::to_vec(&p) else {
                    continue;
                };
                if let Err(e) = session
                    .put(keys::study_progress(&node, &p.id), body)
                    .encoding(Encoding::APPLICATION_JSON)
                    .await
                {
                    tracing::debug!(error = %e, "study progress put failed");
                }
            }
        }));
    }

    /// Stops every session task, undeclares the node's entities and closes the session.
    pub async fn shutdown(self) {
        for t in [&self.studies, &self.info].into_iter().flatten() {
            t.abort();
        }
        // The node task may have ended already; then there is nothing to tell.
        let _ = self.stop.send(true);
        let abort = self.task.abort_handle();
        if tokio::time::timeout(SHUTDOWN_TIMEOUT, self.task)
            .await
            .is_err()
        {
            tracing::warn!("the zenoh node task did not stop in time; aborted");
            abort.abort();
        }
        if let Err(e) = self.session.close().await {
            tracing::warn!(error = %e, "closing the zenoh session");
        }
        tracing::info!("zenoh session closed");
    }
}

/// Opens the session and says what it listens on; a busy default listen port falls back
/// to a free one the OS picks.
async fn open(opts: &ZenohOptions, node: &str) -> Result<(zenoh::Session, String), ZenohError> {
    let built = opts.build(node)?;
    let mut config = built.config;
    if built.default_listen && !conf::tcp_endpoint_free(conf::DEFAULT_LISTEN) {
        let endpoint = conf::free_loopback_endpoint();
        tracing::warn!(
            "zenoh port {} is busy (another server or a router?); listening on {endpoint} \
             instead (pass --zenoh-listen to choose)",
            conf::DEFAULT_LISTEN
        );
        config
            .insert_json5(
                "listen/endpoints",
                &serde_json::json!([endpoint]).to_string(),
            )
            .map_err(zerr("setting the fallback listen endpoint"))?;
    }
    let listen = config
        .get_json("listen/endpoints")
        .unwrap_or_else(|_| "?".into());
    if opts.plain_beside_tls(&listen) {
        tracing::warn!(
            %listen,
            "zenoh has a TLS certificate but also listens on plain tcp/: peers there are \
             neither encrypted nor checked (list only tls/ endpoints in --zenoh-listen)"
        );
    }
    let session = zenoh::open(config)
        .await
        .map_err(zerr("opening the session"))?;
    Ok((session, listen))
}

async fn node_task(
    ctx: Arc<NodeCtx>,
    mut queries: mpsc::Receiver<Query>,
    mut stopped: watch::Receiver<bool>,
) {
    let mut changes = ctx.sessions.changes();
    let mut links: HashMap<String, SessionLink> = HashMap::new();
    reconcile(&ctx, &mut links).await;
    loop {
        tokio::select! {
            r = stopped.changed() => {
                if r.is_err() || *stopped.borrow() {
                    break;
                }
            }
            r = changes.changed() => {
                if r.is_err() {
                    break;
                }
                reconcile(&ctx, &mut links).await;
            }
            q = queries.recv() => {
                let Some(q) = q else { break };
                answer_list(&ctx, q).await;
            }
        }
    }
    for (_, link) in links.drain() {
        link.stop().await;
    }
}

/// Starts a task for each new session and stops those of deleted ones.
async fn reconcile(ctx: &Arc<NodeCtx>, links: &mut HashMap<String, SessionLink>) {
    let ids = ctx.sessions.ids();
    let gone: Vec<String> = links
        .keys()
        .filter(|id| !ids.contains(id))
        .cloned()
        .collect();
    for id in gone {
        if let Some(link) = links.remove(&id) {
            link.stop().await;
        }
    }
    for id in ids {
        match links.get(&id) {
            Some(link) if !link.is_finished() => {}
            // Ended with an error (logged): not retried, to avoid a hot loop.
            Some(_) => {}
            None => {
                let link = SessionLink::spawn(ctx.clone(), id.clone());
                links.insert(id, link);
            }
        }
    }
}

async fn answer_list(ctx: &NodeCtx, q: Query) {
    let body = match ctx.sessions.list() {
        Ok(sessions) => serde_json::to_vec(&SessionList {
            total: sessions.len(),
            sessions,
        }),
        Err(e) => {
            tracing::error!(error = %e, "sessions query");
            return;
        }
    };
    match body {
        Ok(body) => {
            if let Err(e) = q
                .reply(keys::sessions(&ctx.node), body)
                .encoding(Encoding::APPLICATION_JSON)
                .await
            {
                tracing::debug!(error = %e, "sessions reply failed");
            }
        }
        Err(e) => tracing::error!(error = %e, "cannot serialize the session list"),
    }
}
