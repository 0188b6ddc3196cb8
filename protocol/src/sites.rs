//! `GET /api/v1/sites`: every node of the zenoh network, as one node's dashboard sees it.
//!
//! Each node answers `pendulab/<node>/info` with its [`NodeInfo`] (where its HTTP API is,
//! its rigs) and `pendulab/<node>/sessions` with its session list; a [`Site`] is both, or
//! what could not be had.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

use crate::rig::DeviceInfo;
use crate::session::SessionInfo;

/// What a node says about itself on `pendulab/<node>/info`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct NodeInfo {
    /// Schema version.
    pub v: u32,
    /// The node's name.
    pub node: String,
    /// The base URL of its HTTP API and dashboard (`--public-url`), without a trailing `/`.
    pub url: String,
    /// The server's version.
    pub version: String,
    /// Its registered rigs.
    pub devices: Vec<DeviceInfo>,
}

/// One node of the zenoh network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Site {
    /// The node's name (its liveliness token `pendulab/<node>`).
    pub node: String,
    /// Whether it is the node that answered this request.
    pub this_node: bool,
    /// The base URL of its HTTP API and dashboard, when it said.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub url: Option<String>,
    /// Its server's version, when it said.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub version: Option<String>,
    /// Its sessions (empty when it did not answer).
    pub sessions: Vec<SessionInfo>,
    /// Its rigs (empty when it did not say).
    pub devices: Vec<DeviceInfo>,
    /// What could not be had from it (a query with no answer in time, a reply that was
    /// not understood); absent when it answered both queries.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// `GET /api/v1/sites`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct SiteList {
    /// Every live node, by name; this node is always there.
    pub sites: Vec<Site>,
    /// Whether the node is on zenoh at all (`false` under `--no-zenoh`: only itself).
    pub zenoh: bool,
}
