//! The zenoh network as one dashboard sees it: every node (its liveliness token), what it
//! says about itself (`pendulab/<node>/info`), its sessions (`pendulab/<node>/sessions`),
//! and a remote session's telemetry.
//!
//! Nothing is cached: each [`SitesView::list`] asks the network, so a node that leaves is
//! gone from the next answer: at once when it stops (its token is undeclared first), within
//! zenoh's lease (10 s unless the zenoh configuration changes it) when it dies or is cut
//! off. Every query has [`QUERY_TIMEOUT`].

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::Duration;

use pendulab_protocol::keys;
use pendulab_protocol::session::SessionList;
use pendulab_protocol::sites::{NodeInfo, Site, SiteList};
use tokio::sync::{mpsc, watch};
use tokio::task::JoinHandle;
use zenoh::bytes::Encoding;
use zenoh::query::Query;
use zenoh::sample::SampleKind;

use super::{zerr, ZenohError};

/// Longest wait for the answers to one query (liveliness, info, sessions).
pub const QUERY_TIMEOUT: Duration = Duration::from_secs(1);
/// Queued info queries before new ones are dropped.
const INFO_QUERY_QUEUE: usize = 16;

/// What the node answers on `pendulab/<node>/info`, made at each query.
pub type InfoSource = Arc<dyn Fn() -> NodeInfo + Send + Sync>;

/// Serves `pendulab/<node>/info` until aborted (the queryable goes with the task).
pub(super) async fn serve_info(
    session: zenoh::Session,
    node: String,
    info: InfoSource,
) -> Result<JoinHandle<()>, ZenohError> {
    let (tx, mut queries) = mpsc::channel::<Query>(INFO_QUERY_QUEUE);
    let key = keys::info(&node);
    let queryable = session
        .declare_queryable(&key)
        .callback(move |q| {
            if tx.try_send(q).is_err() {
                tracing::debug!("info query dropped: queue full");
            }
        })
        .await
        .map_err(zerr("declaring the info queryable"))?;
    Ok(tokio::spawn(async move {
        let _queryable = queryable;
        while let Some(q) = queries.recv().await {
            let body = match serde_json::to_vec(&info()) {
                Ok(b) => b,
                Err(e) => {
                    tracing::error!(error = %e, "cannot serialize the node info");
                    continue;
                }
            };
            if let Err(e) = q
                .reply(&key, body)
                .encoding(Encoding::APPLICATION_JSON)
                .await
            {
                tracing::debug!(error = %e, "info reply failed");
            }
        }
    }))
}

/// Why a remote session cannot be watched.
#[derive(Debug, thiserror::Error)]
pub enum WatchError {
    /// No liveliness token `pendulab/<node>/sessions/<id>` answered.
    #[error("no session {id:?} on node {node:?} in the zenoh network")]
    NotFound {
        /// The node asked for.
        node: String,
        /// The session asked for.
        id: String,
    },
    /// zenoh refused a declaration or a query.
    #[error(transparent)]
    Zenoh(#[from] ZenohError),
}

/// The network view, cheap to clone: the node's zenoh session and its name.
#[derive(Clone)]
pub struct SitesView {
    session: zenoh::Session,
    node: Arc<str>,
}

impl SitesView {
    pub(super) fn new(session: zenoh::Session, node: Arc<str>) -> SitesView {
        SitesView { session, node }
    }

    /// This node's name.
    pub fn node(&self) -> &str {
        &self.node
    }

    /// The names of the live nodes (liveliness tokens `pendulab/*`), sorted.
    pub async fn nodes(&self) -> Result<Vec<String>, ZenohError> {
        let replies = self
            .session
            .liveliness()
            .get(format!("{}/*", keys::ROOT))
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(zerr("asking for the nodes' liveliness tokens"))?;
        let mut nodes = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                if let Some(n) = keys::parse_node(sample.key_expr().as_str()) {
                    nodes.push(n.to_string());
                }
            }
        }
        nodes.sort();
        nodes.dedup();
        Ok(nodes)
    }

    /// Every live node with its info and sessions, asked of all of them at once; this node
    /// is there even when zenoh does not list it yet.
    pub async fn list(&self) -> Result<SiteList, ZenohError> {
        let mut nodes = self.nodes().await?;
        if !nodes.iter().any(|n| **n == *self.node) {
            nodes.push(self.node.to_string());
            nodes.sort();
        }
        let asks = nodes.into_iter().map(|n| self.site(n));
        let sites = futures_util::future::join_all(asks).await;
        Ok(SiteList { sites, zenoh: true })
    }

    async fn site(&self, node: String) -> Site {
        let (info, sessions) = tokio::join!(
            self.ask::<NodeInfo>(keys::info(&node)),
            self.ask::<SessionList>(keys::sessions(&node)),
        );
        let mut errors = Vec::new();
        let info = info.map_err(|e| errors.push(format!("info: {e}"))).ok();
        let sessions = sessions
            .map_err(|e| errors.push(format!("sessions: {e}")))
            .ok();
        Site {
            this_node: node == *self.node,
            url: info.as_ref().map(|i| i.url.clone()),
            version: info.as_ref().map(|i| i.version.clone()),
            devices: info.map(|i| i.devices).unwrap_or_default(),
            sessions: sessions.map(|s| s.sessions).unwrap_or_default(),
            error: (!errors.is_empty()).then(|| errors.join("; ")),
            node,
        }
    }

    /// The URL every node that answers in time advertises (`pendulab/*/info`, one query
    /// for all), this node's too; a reply that is not understood is left out.
    pub async fn urls(&self) -> Result<Vec<String>, ZenohError> {
        let replies = self
            .session
            .get(keys::info("*"))
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(zerr("asking for the nodes' info"))?;
        let mut urls = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            let Ok(sample) = reply.result() else { continue };
            if let Ok(info) = serde_json::from_slice::<NodeInfo>(&sample.payload().to_bytes()) {
                urls.push(info.url);
            }
        }
        urls.sort();
        urls.dedup();
        Ok(urls)
    }

    /// The first answer to `key`, parsed.
    async fn ask<T: serde::de::DeserializeOwned>(&self, key: String) -> Result<T, String> {
        let replies = self
            .session
            .get(&key)
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(|e| e.to_string())?;
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                return serde_json::from_slice(&sample.payload().to_bytes())
                    .map_err(|e| format!("a reply that is not understood ({e})"));
            }
        }
        Err(format!(
            "no answer within {} s",
            QUERY_TIMEOUT.as_secs_f64()
        ))
    }

    /// Subscribes to session `id` of `node`: its telemetry and events as the JSON the node
    /// put (its stream's message schema), in a queue of `queue` messages; when it is full
    /// the newest are dropped and counted ([`RemoteFeed::take_dropped`]).
    pub async fn watch(
        &self,
        node: &str,
        id: &str,
        queue: usize,
    ) -> Result<RemoteFeed, WatchError> {
        let not_found = || WatchError::NotFound {
            node: node.to_string(),
            id: id.to_string(),
        };
        if !keys::is_valid_chunk(node) || !keys::is_valid_chunk(id) {
            return Err(not_found());
        }
        let token = keys::session(node, id);
        let (gone_tx, gone) = watch::channel(false);
        // Declared before the token is asked for, so a session that ends in between is
        // still seen to go.
        let liveliness = self
            .session
            .liveliness()
            .declare_subscriber(&token)
            .callback(move |s| {
                if s.kind() == SampleKind::Delete {
                    gone_tx.send_replace(true);
                }
            })
            .await
            .map_err(zerr("subscribing to a session's liveliness"))?;
        let replies = self
            .session
            .liveliness()
            .get(&token)
            .timeout(QUERY_TIMEOUT)
            .await
            .map_err(zerr("asking for a session's liveliness token"))?;
        let mut alive = false;
        while let Ok(reply) = replies.recv_async().await {
            alive |= reply.result().is_ok();
        }
        if !alive {
            return Err(not_found());
        }
        let (tx, rx) = mpsc::channel::<Vec<u8>>(queue.max(1));
        let dropped = Arc::new(AtomicU64::new(0));
        let mut subscribers = Vec::with_capacity(2);
        for key in [keys::telemetry(node, id), keys::events(node, id)] {
            let (tx, dropped) = (tx.clone(), dropped.clone());
            let sub = self
                .session
                .declare_subscriber(&key)
                .callback(move |s| {
                    if s.kind() != SampleKind::Put {
                        return;
                    }
                    if tx.try_send(s.payload().to_bytes().into_owned()).is_err() {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    }
                })
                .await
                .map_err(zerr("subscribing to a remote session's telemetry"))?;
            subscribers.push(sub);
        }
        Ok(RemoteFeed {
            rx,
            gone,
            dropped,
            _subscribers: subscribers,
            _liveliness: liveliness,
        })
    }
}

/// A remote session's messages; its subscribers are undeclared when it is dropped.
pub struct RemoteFeed {
    rx: mpsc::Receiver<Vec<u8>>,
    gone: watch::Receiver<bool>,
    dropped: Arc<AtomicU64>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
    _liveliness: zenoh::pubsub::Subscriber<()>,
}

impl RemoteFeed {
    /// The next message (JSON), or `None` once the session's liveliness token has gone
    /// (the session was deleted, its node stopped or left the network).
    pub async fn next(&mut self) -> Option<Vec<u8>> {
        if *self.gone.borrow() {
            return None;
        }
        tokio::select! {
            biased;
            m = self.rx.recv() => m,
            _ = self.gone.wait_for(|g| *g) => None,
        }
    }

    /// Messages dropped since the last call (the queue was full).
    pub fn take_dropped(&self) -> u64 {
        self.dropped.swap(0, Ordering::Relaxed)
    }
}
