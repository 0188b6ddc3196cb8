//! The zenoh options of the server and the one place they become a [`zenoh::Config`].
//!
//! Defaults keep traffic on the machine: peer mode, listening on
//! [`DEFAULT_LISTEN`] (loopback only), multicast and gossip scouting off. A standard zenoh
//! JSON5 file (`--zenoh-config`) replaces the defaults; the flags then override the file
//! (mode, listen, connect), and scouting stays off unless the file or `--zenoh-scouting`
//! turns it on.
//!
//! TLS (`tls/HOST:PORT` endpoints): the CA goes to `transport/link/tls/root_ca_certificate`;
//! the node's certificate and key serve both sides of a link (`listen_*` when a peer
//! connects to it, `connect_*` when it connects to a router), and `enable_mtls` makes the
//! listening side ask every peer for a certificate the CA signed. One certificate for both
//! sides: a node is the same identity whichever end opened the link.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

/// The listen endpoint when neither a flag nor a config file names one. If its port is
/// busy the server warns and listens on an OS-chosen port instead.
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:7447";
/// The fallback when [`DEFAULT_LISTEN`] is busy and no free port can be found.
pub const FALLBACK_LISTEN: &str = "tcp/127.0.0.1:0";
/// Telemetry batches per second published per session (1 ms batches at 1 kHz).
pub const DEFAULT_BATCH_HZ: f64 = 1000.0;

/// Which zenoh role the server's session takes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum ZenohMode {
    /// Talks to peers and routers it connects to or that connect to it (the default).
    Peer,
    /// Talks through exactly one router or peer (`--zenoh-connect`).
    Client,
    /// Routes for others: a small lab can run without a separate `zenohd`.
    Router,
}

impl ZenohMode {
    /// The name zenoh's configuration uses.
    pub fn as_str(self) -> &'static str {
        match self {
            ZenohMode::Peer => "peer",
            ZenohMode::Client => "client",
            ZenohMode::Router => "router",
        }
    }
}

/// `[zenoh]` in the TOML file. Each field is written once: its doc is the flag's help, its
/// `id` the file key (`zenoh.listen`), its `long` the flag (`--zenoh-listen`, variable
/// `PENDULAB_ZENOH_LISTEN`), its `default_value_t` the default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, clap::Args)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohOptions {
    /// Open a zenoh session at all (`--no-zenoh` turns it off).
    #[arg(skip = true)]
    pub enabled: bool,
    /// A standard zenoh JSON5 config file to start from (the zenoh flags override it).
    #[arg(id = "zenoh.config", long = "zenoh-config", value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// zenoh role; unset: the zenoh config file's, or peer.
    #[arg(id = "zenoh.mode", long = "zenoh-mode", value_name = "MODE")]
    pub mode: Option<ZenohMode>,
    /// zenoh endpoint to listen on, repeatable; none: the zenoh config file's, or
    /// tcp/127.0.0.1:7447 (an OS-chosen port when that one is busy).
    #[arg(
        id = "zenoh.listen",
        long = "zenoh-listen",
        value_name = "ENDPOINT",
        value_delimiter = ','
    )]
    pub listen: Vec<String>,
    /// zenoh endpoint (router or peer) to connect to, repeatable, e.g. tcp/router:7447.
    #[arg(
        id = "zenoh.connect",
        long = "zenoh-connect",
        value_name = "ENDPOINT",
        value_delimiter = ','
    )]
    pub connect: Vec<String>,
    /// Turn on zenoh multicast and gossip scouting (off by default: multicast leaves the machine).
    #[arg(id = "zenoh.scouting", long = "zenoh-scouting")]
    pub scouting: bool,
    /// Telemetry batches per second per session on zenoh, 1..=1000.
    #[arg(id = "zenoh.batch_hz", long = "zenoh-batch-hz", value_name = "HZ",
          default_value_t = DEFAULT_BATCH_HZ)]
    pub batch_hz: f64,
    /// zenoh over TLS: the CA (PEM) that signed the router's and the nodes' certificates;
    /// peers and routers this node connects to, and nodes that connect to it, must show one.
    #[arg(id = "zenoh.tls_ca", long = "zenoh-tls-ca", value_name = "PEM")]
    pub tls_ca: Option<PathBuf>,
    /// zenoh over TLS: this node's certificate (PEM), shown on tls/ links it listens on and
    /// connects with (mutual TLS); needs --zenoh-tls-key and --zenoh-tls-ca.
    #[arg(id = "zenoh.tls_cert", long = "zenoh-tls-cert", value_name = "PEM")]
    pub tls_cert: Option<PathBuf>,
    /// zenoh over TLS: the private key of --zenoh-tls-cert (PEM).
    #[arg(id = "zenoh.tls_key", long = "zenoh-tls-key", value_name = "PEM")]
    pub tls_key: Option<PathBuf>,
}

impl Default for ZenohOptions {
    fn default() -> Self {
        crate::options::defaults()
    }
}

/// Why the zenoh configuration could not be built.
#[derive(Debug, thiserror::Error)]
#[error("zenoh configuration: {0}")]
pub struct ConfError(pub String);

/// A zenoh configuration and whether its listen endpoint is the replaceable default.
pub struct Built {
    /// The configuration to open.
    pub config: zenoh::Config,
    /// True when the listen endpoint is [`DEFAULT_LISTEN`] (nobody asked for it), so a
    /// busy port may fall back to [`FALLBACK_LISTEN`].
    pub default_listen: bool,
}

fn set(c: &mut zenoh::Config, key: &str, value: serde_json::Value) -> Result<(), ConfError> {
    c.insert_json5(key, &value.to_string())
        .map_err(|e| ConfError(format!("{key}: {e}")))
}

/// Whether `key` is left unset in `c` (zenoh reports unset optional values as `null`).
fn unset(c: &zenoh::Config, key: &str) -> bool {
    c.get_json(key).map(|v| v == "null").unwrap_or(true)
}

/// Whether the listen endpoints of `c` are empty for every mode.
fn no_listen(c: &zenoh::Config) -> bool {
    let Ok(json) = c.get_json("listen/endpoints") else {
        return true;
    };
    match serde_json::from_str::<serde_json::Value>(&json) {
        Ok(serde_json::Value::Array(a)) => a.is_empty(),
        Ok(serde_json::Value::Object(m)) => m
            .values()
            .all(|v| v.as_array().is_none_or(|a| a.is_empty())),
        _ => true,
    }
}

impl ZenohOptions {
    /// Checks the values that zenoh does not check itself.
    pub fn check(&self) -> Result<(), &'static str> {
        if !(self.batch_hz.is_finite() && (1.0..=1000.0).contains(&self.batch_hz)) {
            return Err("zenoh.batch_hz must be within 1..=1000");
        }
        if self.tls_cert.is_some() != self.tls_key.is_some() {
            return Err(
                "--zenoh-tls-cert and --zenoh-tls-key (zenoh.tls_cert, zenoh.tls_key) \
                        go together: give both or neither",
            );
        }
        if self.tls_cert.is_some() && self.tls_ca.is_none() {
            return Err(
                "--zenoh-tls-cert (zenoh.tls_cert) needs --zenoh-tls-ca (zenoh.tls_ca): \
                        mutual TLS checks every peer's certificate against that CA",
            );
        }
        Ok(())
    }

    /// The zenoh configuration for node `node`: the file (or zenoh's defaults), then the
    /// options on top, scouting off unless asked.
    pub fn build(&self, node: &str) -> Result<Built, ConfError> {
        let mut c = match &self.config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| ConfError(format!("{}: {e}", path.display())))?,
            None => zenoh::Config::default(),
        };
        let from_file = self.config.is_some();
        match self.mode {
            Some(m) => set(&mut c, "mode", m.as_str().into())?,
            None if !from_file || unset(&c, "mode") => set(&mut c, "mode", "peer".into())?,
            None => {}
        }
        let mut default_listen = false;
        if !self.listen.is_empty() {
            set(&mut c, "listen/endpoints", self.listen.clone().into())?;
        } else if !from_file || no_listen(&c) {
            set(&mut c, "listen/endpoints", vec![DEFAULT_LISTEN].into())?;
            default_listen = true;
        }
        if !self.connect.is_empty() {
            set(&mut c, "connect/endpoints", self.connect.clone().into())?;
        }
        for key in ["scouting/multicast/enabled", "scouting/gossip/enabled"] {
            if self.scouting {
                set(&mut c, key, true.into())?;
            } else if !from_file || unset(&c, key) {
                set(&mut c, key, false.into())?;
            }
        }
        self.set_tls(&mut c)?;
        if unset(&c, "metadata") {
            set(
                &mut c,
                "metadata",
                serde_json::json!({"name": node, "software": "pendulab-server"}),
            )?;
        }
        Ok(Built {
            config: c,
            default_listen,
        })
    }
}

impl ZenohOptions {
    /// The TLS keys under `transport/link/tls` for the files given (the file's own are kept
    /// where no flag names one).
    fn set_tls(&self, c: &mut zenoh::Config) -> Result<(), ConfError> {
        const TLS: &str = "transport/link/tls";
        let path = |p: &PathBuf, flag: &str| -> Result<serde_json::Value, ConfError> {
            p.to_str()
                .map(|s| s.into())
                .ok_or_else(|| ConfError(format!("{flag} {}: not UTF-8", p.display())))
        };
        if let Some(ca) = &self.tls_ca {
            set(
                c,
                &format!("{TLS}/root_ca_certificate"),
                path(ca, "--zenoh-tls-ca")?,
            )?;
        }
        if let (Some(cert), Some(key)) = (&self.tls_cert, &self.tls_key) {
            let cert = path(cert, "--zenoh-tls-cert")?;
            let key = path(key, "--zenoh-tls-key")?;
            for side in ["listen", "connect"] {
                set(c, &format!("{TLS}/{side}_certificate"), cert.clone())?;
                set(c, &format!("{TLS}/{side}_private_key"), key.clone())?;
            }
            set(c, &format!("{TLS}/enable_mtls"), true.into())?;
        }
        Ok(())
    }

    /// Whether zenoh here has a certificate of its own and still listens on plain TCP,
    /// where peers are neither encrypted nor authenticated.
    pub fn plain_beside_tls(&self, listen: &str) -> bool {
        self.tls_cert.is_some() && listen.contains("tcp/")
    }
}

/// Whether the TCP port of a `tcp/HOST:PORT` endpoint can be bound right now (a busy
/// default port means another server or a zenoh router already has it).
pub fn tcp_endpoint_free(endpoint: &str) -> bool {
    let Some(addr) = endpoint.strip_prefix("tcp/") else {
        return true;
    };
    let addr = addr.split(['?', '#']).next().unwrap_or(addr);
    std::net::TcpListener::bind(addr).is_ok()
}

/// `tcp/127.0.0.1:PORT` with a port the OS just found free (so the log can name it), or
/// [`FALLBACK_LISTEN`].
pub fn free_loopback_endpoint() -> String {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| format!("tcp/127.0.0.1:{}", a.port()))
        .unwrap_or_else(|_| FALLBACK_LISTEN.to_string())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn get(c: &zenoh::Config, key: &str) -> serde_json::Value {
        serde_json::from_str(&c.get_json(key).unwrap()).unwrap()
    }

    #[test]
    fn defaults_stay_on_loopback_without_scouting() {
        let b = ZenohOptions::default().build("rig1").unwrap();
        assert!(b.default_listen);
        assert_eq!(get(&b.config, "mode"), "peer");
        assert_eq!(
            get(&b.config, "listen/endpoints"),
            serde_json::json!([DEFAULT_LISTEN])
        );
        assert_eq!(get(&b.config, "scouting/multicast/enabled"), false);
        assert_eq!(get(&b.config, "scouting/gossip/enabled"), false);
        assert_eq!(get(&b.config, "metadata")["name"], "rig1");
    }

    #[test]
    fn flags_override_and_file_is_respected() {
        let dir = std::env::temp_dir().join(format!("pendulab-zconf-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("z.json5");
        std::fs::write(
            &path,
            r#"{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:7999"] },
                 scouting: { multicast: { enabled: true } } }"#,
        )
        .unwrap();
        let o = ZenohOptions {
            config: Some(path.clone()),
            ..ZenohOptions::default()
        };
        let b = o.build("n").unwrap();
        assert_eq!(get(&b.config, "mode"), "client");
        assert_eq!(get(&b.config, "scouting/multicast/enabled"), true);
        assert_eq!(get(&b.config, "scouting/gossip/enabled"), false);
        let o = ZenohOptions {
            config: Some(path),
            mode: Some(ZenohMode::Router),
            listen: vec!["tcp/127.0.0.1:7998".into()],
            ..ZenohOptions::default()
        };
        let b = o.build("n").unwrap();
        assert!(!b.default_listen);
        assert_eq!(get(&b.config, "mode"), "router");
        assert_eq!(
            get(&b.config, "listen/endpoints"),
            serde_json::json!(["tcp/127.0.0.1:7998"])
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn tls_files_become_zenohs_tls_keys_with_mutual_tls() {
        let o = ZenohOptions {
            listen: vec!["tls/127.0.0.1:7446".into()],
            tls_ca: Some("/certs/ca.pem".into()),
            tls_cert: Some("/certs/node.pem".into()),
            tls_key: Some("/certs/node.key".into()),
            ..ZenohOptions::default()
        };
        assert!(o.check().is_ok());
        let c = o.build("n").unwrap().config;
        let tls = get(&c, "transport/link/tls");
        assert_eq!(tls["root_ca_certificate"], "/certs/ca.pem");
        assert_eq!(tls["listen_certificate"], "/certs/node.pem");
        assert_eq!(tls["listen_private_key"], "/certs/node.key");
        assert_eq!(tls["connect_certificate"], "/certs/node.pem");
        assert_eq!(tls["connect_private_key"], "/certs/node.key");
        assert_eq!(tls["enable_mtls"], true);
        // A CA alone: this node checks the router, shows nothing, asks nothing of peers.
        let ca_only = ZenohOptions {
            tls_ca: Some("/certs/ca.pem".into()),
            ..ZenohOptions::default()
        };
        let tls = get(&ca_only.build("n").unwrap().config, "transport/link/tls");
        assert_eq!(tls["root_ca_certificate"], "/certs/ca.pem");
        assert_ne!(tls["enable_mtls"], true);
        assert!(tls["connect_certificate"].is_null());
        assert!(!ca_only.plain_beside_tls("[\"tcp/127.0.0.1:7447\"]"));
        assert!(o.plain_beside_tls("[\"tls/0.0.0.0:7446\",\"tcp/127.0.0.1:7447\"]"));
        assert!(!o.plain_beside_tls("[\"tls/0.0.0.0:7446\"]"));
    }

    #[test]
    fn tls_cert_and_key_go_together_and_need_the_ca() {
        let cert_only = ZenohOptions {
            tls_ca: Some("/c/ca.pem".into()),
            tls_cert: Some("/c/n.pem".into()),
            ..ZenohOptions::default()
        };
        assert!(cert_only.check().unwrap_err().contains("--zenoh-tls-key"));
        let no_ca = ZenohOptions {
            tls_cert: Some("/c/n.pem".into()),
            tls_key: Some("/c/n.key".into()),
            ..ZenohOptions::default()
        };
        assert!(no_ca.check().unwrap_err().contains("--zenoh-tls-ca"));
    }

    #[test]
    fn batch_rate_bounds() {
        let mut o = ZenohOptions::default();
        assert!(o.check().is_ok());
        o.batch_hz = 0.0;
        assert!(o.check().is_err());
        o.batch_hz = f64::NAN;
        assert!(o.check().is_err());
    }
}
