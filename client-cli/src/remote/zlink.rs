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

use crate::remote::args::ZenohArgs;
use crate::remote::client::Remote;
use crate::CliError;

/// How long the CLI waits for the server's zenoh side to answer before giving up.
pub const READY_TIMEOUT: Duration = Duration::from_secs(20);

/// The client configuration: `--zenoh-config` (or zenoh's defaults), `--zenoh-connect`
/// (or the file's endpoints: one of them is needed), then client mode, no listen
/// endpoint and no scouting whatever the file says.
pub fn config(a: &ZenohArgs) -> Result<zenoh::Config, CliError> {
    let mut c = match &a.config {
        Some(path) => zenoh::Config::from_file(path)
            .map_err(|e| CliError::usage(format!("--zenoh-config {}: {e}", path.display())))?,
        None => zenoh::Config::default(),
    };
    let mut set = |k: &str, v: serde_json::Value| {
        c.insert_json5(k, &v.to_string())
            .map_err(|e| CliError::usage(format!("zenoh config {k}: {e}")))
    };
    if !a.connect.is_empty() {
        set("connect/endpoints", serde_json::json!(a.connect))?;
    }
    set("mode", serde_json::json!("client"))?;
    set("listen/endpoints", serde_json::json!([]))?;
    set("scouting/multicast/enabled", serde_json::json!(false))?;
    set("scouting/gossip/enabled", serde_json::json!(false))?;
    if connect_endpoints(&c).is_empty() {
        return Err(CliError::usage(
            "--transport zenoh needs --zenoh-connect ENDPOINT (the server's --zenoh-listen, \
             e.g. tcp/127.0.0.1:7447, or a router it is connected to), or a --zenoh-config \
             file that names one",
        ));
    }
    Ok(c)
}

/// The client-mode connect endpoints of `c` (a plain list, or the `client` entry of a
/// per-mode one).
fn connect_endpoints(c: &zenoh::Config) -> Vec<String> {
    let v = c
        .get_json("connect/endpoints")
        .ok()
        .and_then(|j| serde_json::from_str::<serde_json::Value>(&j).ok());
    let list = match v {
        Some(serde_json::Value::Object(mut m)) => m.remove("client"),
        other => other,
    };
    serde_json::from_value(list.unwrap_or_default()).unwrap_or_default()
}

/// Opens a client session ([`config`]).
pub fn open(a: &ZenohArgs) -> Result<zenoh::Session, CliError> {
    let c = config(a)?;
    let to = connect_endpoints(&c).join(", ");
    zenoh::open(c)
        .wait()
        .map_err(|e| anyhow!("zenoh: connecting to {to}: {e}").into())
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn args(connect: &[&str], config: Option<std::path::PathBuf>) -> ZenohArgs {
        ZenohArgs {
            connect: connect.iter().map(|s| s.to_string()).collect(),
            node: None,
            config,
        }
    }

    fn get(c: &zenoh::Config, key: &str) -> serde_json::Value {
        serde_json::from_str(&c.get_json(key).unwrap()).unwrap()
    }

    #[test]
    fn a_file_gives_the_user_and_endpoints_and_the_client_rules_stay() {
        let dir = std::env::temp_dir().join(format!("pendulab-zlink-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("z.json5");
        std::fs::write(
            &path,
            r#"{ mode: "peer", connect: { endpoints: ["tcp/127.0.0.1:7999"] },
                 listen: { endpoints: ["tcp/0.0.0.0:7998"] },
                 scouting: { multicast: { enabled: true } },
                 transport: { auth: { usrpwd: { user: "u", password: "p" } } } }"#,
        )
        .unwrap();
        let c = config(&args(&[], Some(path.clone()))).unwrap();
        assert_eq!(get(&c, "mode"), "client");
        assert_eq!(connect_endpoints(&c), ["tcp/127.0.0.1:7999"]);
        assert_eq!(get(&c, "listen/endpoints"), serde_json::json!([]));
        assert_eq!(get(&c, "scouting/multicast/enabled"), false);
        assert_eq!(get(&c, "transport/auth/usrpwd/user"), "u");
        let c = config(&args(&["tcp/127.0.0.1:7000"], Some(path))).unwrap();
        assert_eq!(connect_endpoints(&c), ["tcp/127.0.0.1:7000"]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn no_endpoint_and_a_bad_file_are_usage_errors() {
        let e = config(&args(&[], None)).unwrap_err();
        assert!(matches!(e, CliError::Usage(_)), "{e}");
        assert!(e.to_string().contains("--zenoh-connect"), "{e}");
        let e = config(&args(&[], Some("/nonexistent/z.json5".into()))).unwrap_err();
        assert!(matches!(e, CliError::Usage(_)), "{e}");
        assert!(e.to_string().contains("/nonexistent/z.json5"), "{e}");
    }
}
