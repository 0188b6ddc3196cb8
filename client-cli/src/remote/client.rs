//! The one HTTP and WebSocket client every server command uses: the server's URL (`http://`
//! or `https://`, checked against the web's roots and `--ca-cert`), the bearer token (`--token`, `PENDULAB_TOKEN`, or `<data dir>/admin.token`), requests whose
//! refusals become [`ServerError`]s, and the stream's upgrade with the same token.
//!
//! The token is never printed, logged or put in a URL: it travels only in the
//! `Authorization` header (of every request and of the WebSocket upgrade).

use std::io::Write;
use std::net::TcpStream;
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::{anyhow, Context as _};
use reqwest::blocking::{RequestBuilder, Response};
use reqwest::Method;
use serde::de::DeserializeOwned;
use serde_json::Value;
use tungstenite::client::IntoClientRequest as _;
use tungstenite::http::header::{HeaderValue, AUTHORIZATION};
use tungstenite::WebSocket;

use super::args::ServerArgs;
use super::problem::ServerError;
use super::tls::{self, Conn};
use crate::CliError;

/// Most requests answer at once; `stop` and `DELETE` wait for the loop's end (seconds).
const REQUEST_TIMEOUT: Duration = Duration::from_secs(60);
/// A batch run is computed while its request waits, and an export of a long run is large.
const LONG_REQUEST_TIMEOUT: Duration = Duration::from_secs(30 * 60);
/// Connecting to the server's port.
const CONNECT_TIMEOUT: Duration = Duration::from_secs(10);
/// The token file's name in the server's data directory.
const TOKEN_FILE: &str = "admin.token";
/// The media type `PATCH /api/v1/sessions/{id}` takes (RFC 7396).
const MERGE_PATCH: &str = "application/merge-patch+json";

/// Where the server is and who the CLI is to it.
pub struct Remote {
    /// `http://host:port` or `https://host:port` plus any path prefix, without a trailing `/`.
    base: String,
    /// The host of `base` as its certificate names it (TLS).
    host: String,
    /// For `https://`: the WebSocket's TLS configuration (the web's roots and `--ca-cert`).
    tls: Option<Arc<rustls::ClientConfig>>,
    /// `host:port` of `base`, for the WebSocket's TCP connection.
    authority: String,
    /// The path prefix of `base` (`""` or `/prefix`), for the WebSocket's URL.
    prefix: String,
    /// The bearer token, if any.
    token: Option<String>,
    /// One connection pool for the command's requests.
    http: reqwest::blocking::Client,
}

impl std::fmt::Debug for Remote {
    /// Never the token itself: a debug print must not leak it.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Remote")
            .field("base", &self.base)
            .field("token", &self.token.as_ref().map(|_| "<redacted>"))
            .finish_non_exhaustive()
    }
}

impl Remote {
    /// Checks `--server` (`http://` or `https://`), reads `--ca-cert`, finds the token.
    pub fn new(args: &ServerArgs) -> Result<Remote, CliError> {
        let raw = args.server.trim();
        let (scheme, rest, default_port) = if let Some(rest) = raw.strip_prefix("http://") {
            ("http", rest, 80)
        } else if let Some(rest) = raw.strip_prefix("https://") {
            ("https", rest, 443)
        } else {
            return Err(CliError::usage(format!(
                "--server must be an http:// or https://HOST[:PORT] URL, not '{raw}'"
            )));
        };
        let rest = rest.trim_end_matches('/');
        let (host, prefix) = match rest.find('/') {
            Some(i) => (&rest[..i], &rest[i..]),
            None => (rest, ""),
        };
        if host.is_empty() {
            return Err(CliError::usage(format!("--server '{raw}' names no host")));
        }
        // An IPv6 literal ends in `]`; a port after it, or after a name, follows a `:`.
        let has_port = host.rsplit_once(':').is_some_and(|(_, p)| !p.contains(']'));
        let (authority, name) = if has_port {
            let (name, _) = host.rsplit_once(':').unwrap_or((host, ""));
            (host.to_string(), name.to_string())
        } else {
            (format!("{host}:{default_port}"), host.to_string())
        };
        let mut http = reqwest::blocking::Client::builder()
            .timeout(REQUEST_TIMEOUT)
            .connect_timeout(CONNECT_TIMEOUT)
            // The server closes a kept-alive connection idle for its header timeout (10 s
            // by default); reusing one it is closing is a "connection reset".
            .pool_idle_timeout(Duration::from_secs(5));
        let extra = match &args.ca_cert {
            Some(path) => tls::ca_certificates(path)?,
            None => Vec::new(),
        };
        for c in &extra {
            let c = reqwest::Certificate::from_der(c)
                .map_err(|e| CliError::usage(format!("--ca-cert: {e}")))?;
            http = http.add_root_certificate(c);
        }
        let tls = match scheme {
            "https" => Some(tls::client_config(&extra)?),
            _ => None,
        };
        let http = http.build().context("HTTP client")?;
        Ok(Remote {
            base: format!("{scheme}://{rest}"),
            host: name,
            tls,
            authority,
            prefix: prefix.to_string(),
            token: resolve_token(args.token.as_deref()),
            http,
        })
    }

    /// The server's base URL, e.g. `http://127.0.0.1:8080`.
    pub fn base(&self) -> &str {
        &self.base
    }

    fn request(&self, method: Method, path: &str) -> RequestBuilder {
        let rb = self.http.request(method, format!("{}{path}", self.base));
        match &self.token {
            Some(t) => rb.bearer_auth(t),
            None => rb,
        }
    }

    /// Sends a request; a refusal becomes [`CliError::Server`], an unreachable server a
    /// failure naming it.
    fn send(
        &self,
        method: Method,
        path: &str,
        body: Body<'_>,
        timeout: Duration,
    ) -> Result<Response, CliError> {
        let what = format!("{method} {path}");
        let rb = self.request(method, path).timeout(timeout);
        let rb = match body {
            Body::None => rb,
            Body::Json(v) => rb.json(v),
            Body::MergePatch(v) => rb
                .header(reqwest::header::CONTENT_TYPE, MERGE_PATCH)
                .body(v.to_string()),
            Body::Csv(text) => rb
                .header(reqwest::header::CONTENT_TYPE, "text/csv")
                .body(text.to_string()),
        };
        let resp = rb.send().map_err(|e| {
            CliError::Failed(anyhow!(
                "{what}: cannot reach the server at {}: {}",
                self.base,
                cause(&e)
            ))
        })?;
        let status = resp.status();
        if status.is_success() {
            return Ok(resp);
        }
        let bytes = resp.bytes().map(|b| b.to_vec()).unwrap_or_default();
        Err(CliError::Server(ServerError::new(
            what,
            status.as_u16(),
            &bytes,
        )))
    }

    /// GET, the body as JSON.
    pub fn get(&self, path: &str) -> Result<Reply, CliError> {
        let resp = self.send(Method::GET, path, Body::None, REQUEST_TIMEOUT)?;
        Reply::read(resp, path)
    }

    /// POST with a JSON body.
    pub fn post(&self, path: &str, body: &Value) -> Result<Reply, CliError> {
        let resp = self.send(Method::POST, path, Body::Json(body), REQUEST_TIMEOUT)?;
        Reply::read(resp, path)
    }

    /// POST with a JSON body that may take minutes to answer (a batch run).
    pub fn post_long(&self, path: &str, body: &Value) -> Result<Reply, CliError> {
        let resp = self.send(Method::POST, path, Body::Json(body), LONG_REQUEST_TIMEOUT)?;
        Reply::read(resp, path)
    }

    /// POST with a CSV file as the body (an import; it may take a while to store).
    pub fn post_csv(&self, path: &str, text: &str) -> Result<Reply, CliError> {
        let resp = self.send(Method::POST, path, Body::Csv(text), LONG_REQUEST_TIMEOUT)?;
        Reply::read(resp, path)
    }

    /// POST with no body (the lifecycle actions).
    pub fn post_empty(&self, path: &str) -> Result<Reply, CliError> {
        let resp = self.send(Method::POST, path, Body::None, REQUEST_TIMEOUT)?;
        Reply::read(resp, path)
    }

    /// PATCH with an RFC 7396 merge patch (`application/merge-patch+json`).
    pub fn patch(&self, path: &str, patch: &Value) -> Result<Reply, CliError> {
        let resp = self.send(
            Method::PATCH,
            path,
            Body::MergePatch(patch),
            REQUEST_TIMEOUT,
        )?;
        Reply::read(resp, path)
    }

    /// DELETE (204, no body).
    pub fn delete(&self, path: &str) -> Result<(), CliError> {
        self.send(Method::DELETE, path, Body::None, REQUEST_TIMEOUT)?;
        Ok(())
    }

    /// GET, copying the body to `w` as it arrives (exports: CSV, JSON, MCAP).
    pub fn download(&self, path: &str, w: &mut impl Write) -> Result<u64, CliError> {
        let mut resp = self.send(Method::GET, path, Body::None, LONG_REQUEST_TIMEOUT)?;
        resp.copy_to(w)
            .map_err(|e| CliError::Failed(anyhow!("GET {path}: reading the body: {e}")))
    }

    /// Opens the WebSocket at `path_and_query` (under `/api/v1`), the token in the upgrade's
    /// `Authorization` header; reads time out after `read_timeout`. A refused upgrade is a
    /// [`ServerError`] like any refused request.
    pub fn websocket(
        &self,
        path_and_query: &str,
        read_timeout: Duration,
    ) -> Result<WebSocket<Conn>, CliError> {
        let scheme = if self.tls.is_some() { "wss" } else { "ws" };
        let url = format!(
            "{scheme}://{}{}{path_and_query}",
            self.authority, self.prefix
        );
        let mut req = url
            .as_str()
            .into_client_request()
            .map_err(|e| CliError::usage(format!("--server: not a valid URL: {e}")))?;
        if let Some(t) = &self.token {
            let value = HeaderValue::from_str(&format!("Bearer {t}"))
                .map_err(|_| CliError::usage("the token has characters a header cannot carry"))?;
            req.headers_mut().insert(AUTHORIZATION, value);
        }
        let tcp = TcpStream::connect(&self.authority)
            .with_context(|| format!("connecting to {}", self.authority))?;
        tcp.set_nodelay(true).context("TCP_NODELAY")?;
        tcp.set_read_timeout(Some(read_timeout)).context("socket")?;
        tcp.set_write_timeout(Some(read_timeout))
            .context("socket")?;
        let what = format!("GET {path_and_query} (WebSocket)");
        let conn = match &self.tls {
            Some(config) => Conn::tls(config.clone(), &self.host, tcp)?,
            None => Conn::Plain(tcp),
        };
        match tungstenite::client::client(req, conn) {
            Ok((ws, _)) => Ok(ws),
            Err(tungstenite::HandshakeError::Failure(tungstenite::Error::Http(r))) => {
                let body = r.body().clone().unwrap_or_default();
                Err(CliError::Server(ServerError::new(
                    what,
                    r.status().as_u16(),
                    &body,
                )))
            }
            Err(e) => Err(anyhow!("{what}: handshake: {e}").into()),
        }
    }
}

/// `s` as one URL path segment or query value: every byte but the unreserved ones
/// (RFC 3986 §2.3) percent-encoded, so an id cannot reach another route (`../x`, `a?b`).
pub fn seg(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for b in s.bytes() {
        if b.is_ascii_alphanumeric() || matches!(b, b'-' | b'.' | b'_' | b'~') {
            out.push(b as char);
        } else {
            out.push_str(&format!("%{b:02X}"));
        }
    }
    out
}

/// A request's body.
enum Body<'a> {
    /// None.
    None,
    /// `application/json`.
    Json(&'a Value),
    /// `application/merge-patch+json`.
    MergePatch(&'a Value),
    /// `text/csv`.
    Csv(&'a str),
}

/// A successful answer's body.
#[derive(Debug, Clone)]
pub struct Reply {
    /// The body as the server sent it (printed as is for `--json`).
    pub text: String,
    /// The body parsed (`Null` when empty).
    pub value: Value,
}

impl Reply {
    fn read(resp: Response, path: &str) -> Result<Reply, CliError> {
        let text = resp
            .text()
            .map_err(|e| CliError::Failed(anyhow!("{path}: reading the body: {e}")))?;
        let value = if text.trim().is_empty() {
            Value::Null
        } else {
            serde_json::from_str(&text)
                .map_err(|e| CliError::Failed(anyhow!("{path}: the answer is not JSON: {e}")))?
        };
        Ok(Reply { text, value })
    }

    /// The body as a typed document.
    pub fn parse<T: DeserializeOwned>(&self, what: &str) -> Result<T, CliError> {
        serde_json::from_value(self.value.clone())
            .map_err(|e| CliError::Failed(anyhow!("the server's {what} document: {e}")))
    }

    /// Prints the body as the server sent it, one document on one line (`--json`).
    pub fn print(&self, out: &mut impl Write) -> Result<(), CliError> {
        writeln!(out, "{}", self.text.trim_end()).context("stdout")?;
        Ok(())
    }

    /// A string member, or `""`.
    pub fn str(&self, name: &str) -> &str {
        self.value.get(name).and_then(Value::as_str).unwrap_or("")
    }
}

/// The token: the flag (or `PENDULAB_TOKEN`, which clap puts in the flag), else the server's
/// `<PENDULAB_DATA_DIR or ./pendulab-data>/admin.token` when it exists, else none.
fn resolve_token(flag: Option<&str>) -> Option<String> {
    if let Some(t) = flag.map(str::trim).filter(|t| !t.is_empty()) {
        return Some(t.to_string());
    }
    let dir = std::env::var_os("PENDULAB_DATA_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("pendulab-data"));
    let path = dir.join(TOKEN_FILE);
    match std::fs::read_to_string(&path) {
        Ok(t) => Some(t.trim().to_string()).filter(|t| !t.is_empty()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => None,
        Err(e) => {
            // A token that cannot be read is worth knowing before the server says 401.
            eprintln!("pendulab: warning: cannot read {}: {e}", path.display());
            None
        }
    }
}

/// The whole chain of an error, innermost last: reqwest's own text ("error sending
/// request") says nothing a person can act on, its sources ("Connection refused") do.
pub fn cause(e: &(dyn std::error::Error + 'static)) -> String {
    let mut parts = vec![e.to_string()];
    let mut source = e.source();
    while let Some(s) = source {
        let text = s.to_string();
        if !parts.iter().any(|p| p.contains(&text)) {
            parts.push(text);
        }
        source = s.source();
    }
    parts.join(": ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn remote(server: &str) -> Result<Remote, CliError> {
        Remote::new(&ServerArgs {
            server: server.into(),
            token: Some("plb_test".into()),
            ca_cert: None,
        })
    }

    #[test]
    fn server_urls_split_into_authority_and_prefix() {
        let r = remote("http://127.0.0.1:8080/").unwrap();
        assert_eq!(
            (r.base(), r.authority.as_str(), r.prefix.as_str()),
            ("http://127.0.0.1:8080", "127.0.0.1:8080", "")
        );
        let r = remote("http://lab.example/pendulab").unwrap();
        assert_eq!(
            (r.base(), r.authority.as_str(), r.prefix.as_str()),
            ("http://lab.example/pendulab", "lab.example:80", "/pendulab")
        );
        let r = remote("http://[::1]:9000").unwrap();
        assert_eq!(r.authority, "[::1]:9000");
        let r = remote("http://[::1]").unwrap();
        assert_eq!(r.authority, "[::1]:80");
        let r = remote("https://lab.example").unwrap();
        assert_eq!(
            (r.base(), r.authority.as_str(), r.host.as_str()),
            ("https://lab.example", "lab.example:443", "lab.example")
        );
        assert!(r.tls.is_some());
        let r = remote("https://127.0.0.1:8443/x").unwrap();
        assert_eq!(
            (r.authority.as_str(), r.host.as_str()),
            ("127.0.0.1:8443", "127.0.0.1")
        );
        for bad in ["ftp://lab:21", "127.0.0.1:8080", "http://", "https:///x"] {
            let e = remote(bad).unwrap_err();
            assert_eq!(e.exit_code(), 2, "{bad}");
        }
    }

    #[test]
    fn ids_stay_one_path_segment() {
        assert_eq!(seg("3f2a-b_c.d~"), "3f2a-b_c.d~");
        assert_eq!(seg("../runs?x=1"), "..%2Fruns%3Fx%3D1");
        assert_eq!(seg("θ"), "%CE%B8");
    }

    #[test]
    fn the_flag_wins_and_an_empty_one_is_none() {
        assert_eq!(resolve_token(Some(" plb_x \n")).as_deref(), Some("plb_x"));
        let r = remote("http://127.0.0.1:1").unwrap();
        assert_eq!(r.token.as_deref(), Some("plb_test"));
        let debug = format!("{r:?}");
        assert!(
            debug.contains("<redacted>") && !debug.contains("plb_test"),
            "{debug}"
        );
    }
}
