//! What every handler sees: the lab, the HTTP counters, the node name, the OpenAPI
//! document, the access state.

use std::sync::Arc;

use pendulab_lab::Lab;

use super::auth::Auth;
use super::listen::ConnStats;
use super::metrics::Metrics;

/// The router's state, cheap to clone.
#[derive(Clone)]
pub struct AppState {
    /// The lab behind the API.
    pub lab: Arc<Lab>,
    /// Request counters.
    pub metrics: Arc<Metrics>,
    /// This node's name.
    pub node: Arc<str>,
    /// The OpenAPI document, built once.
    pub openapi: Arc<serde_json::Value>,
    /// Access: options, rate limiter, open streams per token.
    pub auth: Arc<Auth>,
    /// The accept loop's counters.
    pub conns: Arc<ConnStats>,
    /// The zenoh network's nodes (`None` under `--no-zenoh`).
    pub sites: Option<crate::zenoh_link::sites::SitesView>,
}
