//! `GET /healthz`: liveness, and what the operating system granted the real-time loop.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// The scheduling policy the shard threads run under.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum RtPolicy {
    /// SCHED_FIFO: the shards preempt every normal thread.
    Fifo,
    /// The normal (CFS/EEVDF) scheduler: refused, or turned off with `--no-rt`.
    #[default]
    Other,
}

impl RtPolicy {
    /// The name, as on the wire.
    pub fn as_str(self) -> &'static str {
        match self {
            RtPolicy::Fifo => "fifo",
            RtPolicy::Other => "other",
        }
    }
}

/// What the real-time loop asked for at start and what it got.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct RtStatus {
    /// The policy every shard thread got (`fifo` only if all of them did).
    pub policy: RtPolicy,
    /// The SCHED_FIFO priority in force (0 under `other`).
    pub priority: u8,
    /// The priority asked for (`--rt-priority`; 0: `--no-rt`).
    pub requested_priority: u8,
    /// Real-time shard threads.
    pub shards: usize,
    /// The process's memory is locked (`mlockall(MCL_CURRENT | MCL_FUTURE)`).
    pub mlockall: bool,
    /// CPUs the shard threads are pinned to (the rest of the server runs off them); empty:
    /// not pinned.
    pub shard_cpus: Vec<usize>,
    /// What was asked for and refused, and why; absent when everything was granted.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub warning: Option<String>,
}

/// `GET /healthz`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Health {
    /// `ok` while the server runs.
    pub status: String,
    /// This node's name.
    pub node: String,
    /// The real-time loop's scheduling.
    pub rt: RtStatus,
}
