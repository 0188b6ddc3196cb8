//! The CLI on zenoh: a client-mode session to the lab server's endpoint, and its node name.
//!
//! The CLI joins as a zenoh *client* (a peer behind a router does not see every
//! declaration in zenoh 1.10), connects only to the endpoints it is given, listens on
//! none and never scouts (multicast would leave the machine). zenoh's synchronous API
//! (`Wait`) is used throughout: zenoh runs its own runtime, the CLI has none.

use std::time::{Duration, Instant};

use anyhow::anyhow;
use pendulab_protocol::keys;
use zenoh::Wait as _;

use crate::args::ZenohArgs;
use crate::remote::client::Remote;
use crate::CliError;

/// How long the CLI waits for the server's zenoh side to answer before giving up.
pub const READY_TIMEOUT: Duration = Duration::from_secs(20);

/// Opens a client session to `a.connect` (required).
pub fn open(a: &ZenohArgs) -> Result<zenoh::Session, CliError> {
    if a.connect.is_empty() {
        return Err(CliError::usage(
            "--transport zenoh needs --zenoh-connect ENDPOINT (the server's --zenoh-listen, \
             e.g. tcp/127.0.0.1:7447, or a router it is connected to)",
        ));
    }
    let mut c = zenoh::Config::default();
    for (k, v) in [
        ("mode", serde_json::json!("client")),
        ("connect/endpoints", serde_json::json!(a.connect)),
        ("listen/endpoints", serde_json::json!([])),
        ("scouting/multicast/enabled", serde_json::json!(false)),
        ("scouting/gossip/enabled", serde_json::json!(false)),
    ] {
        c.insert_json5(k, &v.to_string())
            .map_err(|e| CliError::usage(format!("zenoh config {k}: {e}")))?;
    }
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("zenoh: connecting to {}: {e}", a.connect.join(", ")).into())
}

/// The server's node name: `--node`, or the server's `GET /healthz`.
pub fn node(a: &ZenohArgs, remote: &Remote) -> Result<String, CliError> {
    let node = match &a.node {
        Some(n) => n.clone(),
        None => {
            let v = remote.get("/healthz")?.value;
            v["node"]
                .as_str()
                .ok_or_else(|| anyhow!("GET /healthz: no node name in {v} (pass --node)"))?
                .to_string()
        }
    };
    if !keys::is_valid_chunk(&node) {
        return Err(CliError::usage(format!(
            "node name {node:?} cannot be used in zenoh keys"
        )));
    }
    Ok(node)
}

/// Waits (bounded) until session `id` of `node` answers on zenoh (its state queryable):
/// routing is up, and the declarations made before this call have reached the server.
pub fn wait_ready(z: &zenoh::Session, node: &str, id: &str) -> Result<(), CliError> {
    let key = keys::state(node, id);
    let deadline = Instant::now() + READY_TIMEOUT;
    loop {
        let replies = z
            .get(&key)
            .timeout(Duration::from_secs(1))
            .wait()
            .map_err(|e| anyhow!("zenoh get {key}: {e}"))?;
        while let Ok(Some(reply)) = replies.recv_timeout(Duration::from_secs(2)) {
            if reply.result().is_ok() {
                return Ok(());
            }
        }
        if Instant::now() >= deadline {
            return Err(anyhow!(
                "session {id} of node {node} did not answer on zenoh ({key}) within \
                 {READY_TIMEOUT:?}: wrong --zenoh-connect or --node, or the server runs without zenoh?"
            )
            .into());
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}
