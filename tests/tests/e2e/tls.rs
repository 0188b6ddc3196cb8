//! TLS: HTTPS for the API, the WebSocket stream and the CLI with the lab's own CA; mutual
//! TLS for HTTP clients; zenoh links over TLS with mutual TLS between a router and a node.
//! Every refusal asserted here is a failed TLS handshake: a client that does not trust the
//! CA, a client without a certificate, a certificate another CA signed.
//!
//! The certificates are made in the test with rcgen: one CA, a server certificate for
//! 127.0.0.1 and `localhost`, client certificates, and a second CA nobody trusts.

use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use ::zenoh::Wait as _;
use pendulab_protocol::keys;
use pendulab_test_support::zenoh_peer::{self, free_port};
use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};
use rustls::pki_types::pem::PemObject as _;
use rustls::pki_types::{CertificateDer, ServerName};
use tungstenite::Message;

use crate::serial;

/// Longest wait for zenoh (a session opening, a token, a sample) and for one WebSocket read.
const WAIT: Duration = Duration::from_secs(20);

/// A CA and the certificates it signed, written as PEM files into a scratch directory.
struct Pki {
    dir: PathBuf,
    ca: CertifiedIssuer<'static, KeyPair>,
}

impl Pki {
    fn new(dir: &Path, name: &str) -> Pki {
        let mut p = CertificateParams::new(Vec::<String>::new()).unwrap();
        p.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        p.distinguished_name.push(DnType::CommonName, name);
        p.key_usages = vec![
            KeyUsagePurpose::KeyCertSign,
            KeyUsagePurpose::CrlSign,
            KeyUsagePurpose::DigitalSignature,
        ];
        let ca = CertifiedIssuer::self_signed(p, KeyPair::generate().unwrap()).unwrap();
        let dir = dir.join(name);
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join("ca.pem"), ca.pem()).unwrap();
        Pki { dir, ca }
    }

    fn ca_path(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }

    fn ca_pem(&self) -> Vec<u8> {
        self.ca.pem().into_bytes()
    }

    /// A certificate for `names` (DNS names or IP addresses), good for both ends of a link
    /// (a zenoh node listens and connects with the same one): (cert, key) paths.
    fn issue(&self, file: &str, names: &[&str]) -> (PathBuf, PathBuf) {
        let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
        let mut p = CertificateParams::new(names).unwrap();
        p.distinguished_name.push(DnType::CommonName, file);
        p.extended_key_usages = vec![
            ExtendedKeyUsagePurpose::ServerAuth,
            ExtendedKeyUsagePurpose::ClientAuth,
        ];
        let key = KeyPair::generate().unwrap();
        let cert = p.signed_by(&key, &self.ca).unwrap();
        let (c, k) = (
            self.dir.join(format!("{file}.pem")),
            self.dir.join(format!("{file}.key")),
        );
        std::fs::write(&c, cert.pem()).unwrap();
        std::fs::write(&k, key.serialize_pem()).unwrap();
        (c, k)
    }
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// An HTTPS client that trusts `ca` only (none: the built-in web roots), showing
/// `identity` (cert, key) when given.
fn https_client(ca: Option<&[u8]>, identity: Option<(&Path, &Path)>) -> reqwest::blocking::Client {
    let mut b = reqwest::blocking::Client::builder()
        .use_rustls_tls()
        .timeout(Duration::from_secs(10))
        .no_proxy();
    if let Some(pem) = ca {
        b = b
            .tls_built_in_root_certs(false)
            .add_root_certificate(reqwest::Certificate::from_pem(pem).unwrap());
    }
    if let Some((cert, key)) = identity {
        let mut pem = std::fs::read(cert).unwrap();
        pem.extend(std::fs::read(key).unwrap());
        b = b.identity(reqwest::Identity::from_pem(&pem).unwrap());
    }
    b.build().unwrap()
}

/// The whole error chain, for assertions on why a request failed.
fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut out = e.to_string();
    let mut source = e.source();
    while let Some(s) = source {
        out.push_str(": ");
        out.push_str(&s.to_string());
        source = s.source();
    }
    out
}

/// `GET {base}/healthz` must fail in the TLS handshake; returns the error chain.
fn refused(client: &reqwest::blocking::Client, base: &str) -> String {
    match client.get(format!("{base}/healthz")).send() {
        Ok(r) => panic!(
            "the server answered {} to a client it must refuse",
            r.status()
        ),
        Err(e) => {
            assert!(e.is_connect() || e.is_request(), "{e:?}");
            chain(&e)
        }
    }
}

/// ring, as the server builds it (see the server's `http::tls`).
#[allow(deprecated)]
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

/// A WebSocket over TLS to the session stream of `id`, trusting `ca_pem` only.
fn wss(
    srv: &Server,
    ca_pem: &[u8],
    id: &str,
) -> tungstenite::WebSocket<rustls::StreamOwned<rustls::ClientConnection, TcpStream>> {
    let hostport = srv.base.strip_prefix("https://").unwrap();
    let mut roots = rustls::RootCertStore::empty();
    for c in CertificateDer::pem_slice_iter(ca_pem) {
        roots.add(c.unwrap()).unwrap();
    }
    let config = rustls::ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .unwrap()
        .with_root_certificates(roots)
        .with_no_client_auth();
    let host = hostport.rsplit_once(':').unwrap().0;
    let conn = rustls::ClientConnection::new(
        Arc::new(config),
        ServerName::try_from(host.to_string()).unwrap(),
    )
    .unwrap();
    let tcp = TcpStream::connect(hostport).unwrap();
    tcp.set_read_timeout(Some(WAIT)).unwrap();
    tcp.set_write_timeout(Some(WAIT)).unwrap();
    let uri = format!("wss://{hostport}/api/v1/sessions/{id}/stream")
        .parse()
        .unwrap();
    let req = tungstenite::client::ClientRequestBuilder::new(uri)
        .with_header("Authorization", format!("Bearer {}", srv.token().unwrap()));
    let (ws, resp) = tungstenite::client::client(req, rustls::StreamOwned::new(conn, tcp)).unwrap();
    assert_eq!(resp.status().as_u16(), 101);
    ws
}

fn create(srv: &Server, body: Value) -> String {
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

fn start(srv: &Server, id: &str) {
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
}

#[test]
fn https_serves_the_api_a_wss_stream_and_the_cli_to_clients_that_trust_the_ca() {
    let _s = serial();
    let dir = TempDir::new("tls-https").unwrap();
    let pki = Pki::new(dir.path(), "lab-ca");
    let (cert, key) = pki.issue("server", &["127.0.0.1", "localhost"]);
    let data = dir.path().join("data");
    let srv = Server::start_tls(
        &data,
        &["--no-zenoh", "--tls-cert", s(&cert), "--tls-key", s(&key)],
        &pki.ca_pem(),
    )
    .unwrap();
    assert!(srv.base.starts_with("https://127.0.0.1:"), "{}", srv.base);

    let (st, v) = json_of(srv.get("/healthz").unwrap()).unwrap();
    assert_eq!((st, v["status"].as_str()), (StatusCode::OK, Some("ok")));
    // Authenticated: the token is checked over TLS as over TCP.
    let (st, v) = json_of(srv.get("/api/v1/whoami").unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["role"], "admin", "{v}");
    let anonymous = srv.as_token(None);
    assert_eq!(
        anonymous.get("/api/v1/sessions").unwrap().status(),
        StatusCode::UNAUTHORIZED
    );
    // The dashboard's page.
    let page = srv.get("/").unwrap();
    assert_eq!(page.status(), StatusCode::OK);

    // Telemetry over wss: frames of a real-time run.
    let id = create(&srv, json!({"maneuver": {"duration_s": 1.0}}));
    let mut ws = wss(&srv, &pki.ca_pem(), &id);
    start(&srv, &id);
    let mut samples = 0;
    while samples == 0 {
        match ws.read().unwrap() {
            Message::Text(t) => {
                let m: Value = serde_json::from_str(t.as_str()).unwrap();
                if m["type"] == "frames" {
                    samples += m["samples"].as_array().unwrap().len();
                }
            }
            Message::Close(c) => panic!("closed before any frame: {c:?}"),
            _ => {}
        }
    }
    drop(ws);

    // A client that trusts only the web's roots, and one that trusts another CA: the
    // handshake fails on the server's certificate, before any request is sent.
    let why = refused(&https_client(None, None), &srv.base);
    assert!(why.contains("certificate"), "{why}");
    let other = Pki::new(dir.path(), "other-ca");
    let why = refused(&https_client(Some(&other.ca_pem()), None), &srv.base);
    assert!(why.contains("UnknownIssuer"), "{why}");
    // Plain HTTP to the TLS port gets no HTTP answer.
    let plain = reqwest::blocking::Client::builder()
        .timeout(Duration::from_secs(10))
        .no_proxy()
        .build()
        .unwrap();
    let http_base = srv.base.replace("https://", "http://");
    assert!(plain.get(format!("{http_base}/healthz")).send().is_err());

    // The CLI with --ca-cert (and PENDULAB_CA_CERT) reaches it; without, it names the cause.
    let out = srv
        .cli()
        .unwrap()
        .args([
            "session",
            "show",
            &id,
            "--json",
            "--ca-cert",
            s(&pki.ca_path()),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let shown: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(shown["id"], id.as_str());
    let out = srv
        .cli()
        .unwrap()
        .args(["session", "show", &id, "--json"])
        .env("PENDULAB_CA_CERT", pki.ca_path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = srv
        .cli()
        .unwrap()
        .args(["session", "show", &id, "--json"])
        .env_remove("PENDULAB_CA_CERT")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("certificate"), "{err}");

    // Every refused handshake was counted.
    let metrics = srv.get("/metrics").unwrap().text().unwrap();
    let refusals: u64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("pendulab_tls_handshakes_refused_total "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(refusals >= 4, "{refusals} refusals counted");
    assert!(srv.terminate().unwrap());
}

#[test]
fn mutual_tls_refuses_http_clients_without_a_certificate_the_ca_signed() {
    let _s = serial();
    let dir = TempDir::new("tls-mtls").unwrap();
    let pki = Pki::new(dir.path(), "lab-ca");
    let (cert, key) = pki.issue("server", &["127.0.0.1"]);
    let (alice, alice_key) = pki.issue("alice", &["alice.lab.invalid"]);
    let other = Pki::new(dir.path(), "other-ca");
    let (mallory, mallory_key) = other.issue("mallory", &["mallory.invalid"]);
    let data = dir.path().join("data");
    let srv = Server::start_tls(
        &data,
        &[
            "--no-zenoh",
            "--tls-cert",
            s(&cert),
            "--tls-key",
            s(&key),
            "--tls-client-ca",
            s(&pki.ca_path()),
        ],
        &pki.ca_pem(),
    )
    .unwrap();
    let token = srv.token().unwrap().to_string();

    // The harness's own client shows no certificate: refused.
    let why = srv.get("/healthz").unwrap_err();
    assert!(!why.is_empty());
    let none = refused(&https_client(Some(&pki.ca_pem()), None), &srv.base);
    let foreign = refused(
        &https_client(Some(&pki.ca_pem()), Some((&mallory, &mallory_key))),
        &srv.base,
    );
    for why in [&none, &foreign] {
        assert!(
            why.contains("alert") || why.contains("closed") || why.contains("reset"),
            "{why}"
        );
    }

    // A certificate the CA signed: in, and the token still decides what it may do.
    let alice_client = https_client(Some(&pki.ca_pem()), Some((&alice, &alice_key)));
    let r = alice_client
        .get(format!("{}/api/v1/whoami", srv.base))
        .bearer_auth(&token)
        .send()
        .unwrap();
    assert_eq!(r.status(), StatusCode::OK);
    let r = alice_client
        .get(format!("{}/api/v1/sessions", srv.base))
        .send()
        .unwrap();
    assert_eq!(r.status(), StatusCode::UNAUTHORIZED);
    let metrics = alice_client
        .get(format!("{}/metrics", srv.base))
        .bearer_auth(&token)
        .send()
        .unwrap()
        .text()
        .unwrap();
    let refusals: u64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("pendulab_tls_handshakes_refused_total "))
        .unwrap()
        .parse()
        .unwrap();
    assert!(refusals >= 3, "{refusals} refusals counted");
}

#[test]
fn tls_options_that_do_not_go_together_or_cannot_be_read_stop_the_start() {
    let _s = serial();
    let dir = TempDir::new("tls-options").unwrap();
    let pki = Pki::new(dir.path(), "lab-ca");
    let (cert, key) = pki.issue("server", &["127.0.0.1"]);
    let bin = pendulab_test_support::server_binary().unwrap();
    let run = |args: &[&str]| {
        let out = std::process::Command::new(&bin)
            .args([
                "--listen",
                "127.0.0.1:0",
                "--no-zenoh",
                "--no-rt",
                "--data-dir",
            ])
            .arg(dir.path().join("data"))
            .args(args)
            .env("PENDULAB_LOG", "error")
            .output()
            .unwrap();
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, err) = run(&["--tls-cert", s(&cert)]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("--tls-cert") && err.contains("--tls-key"),
        "{err}"
    );
    let (code, err) = run(&["--tls-key", s(&key)]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("needs --tls-cert"), "{err}");
    let (code, err) = run(&["--tls-client-ca", s(&pki.ca_path())]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--tls-client-ca"), "{err}");
    let missing = dir.path().join("nowhere.pem");
    let (code, err) = run(&["--tls-cert", s(&missing), "--tls-key", s(&key)]);
    assert!(code.is_some_and(|c| c != 0), "{err}");
    assert!(
        err.contains("--tls-cert") && err.contains("nowhere.pem"),
        "{err}"
    );
    // A key that is not the certificate's.
    let (_, other_key) = pki.issue("other", &["127.0.0.1"]);
    let (code, err) = run(&["--tls-cert", s(&cert), "--tls-key", s(&other_key)]);
    assert!(code.is_some_and(|c| c != 0), "{err}");
    assert!(err.contains("--tls-key"), "{err}");
    let (code, err) = run(&["--zenoh-tls-cert", s(&cert), "--zenoh-tls-key", s(&key)]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("--zenoh-tls-ca"), "{err}");
}

/// A zenoh configuration for `mode` with these endpoints and TLS files: `ca` to check the
/// other end, `identity` (cert, key) to show on both ends, mutual TLS when it has one.
fn zenoh_tls(
    mode: &str,
    listen: &[String],
    connect: &[String],
    ca: Option<&Path>,
    identity: Option<(&Path, &Path)>,
) -> ::zenoh::Config {
    let mut c = zenoh_peer::config(mode, listen, connect).unwrap();
    let mut set = |k: &str, v: Value| c.insert_json5(k, &v.to_string()).unwrap();
    if let Some(ca) = ca {
        set("transport/link/tls/root_ca_certificate", json!(s(ca)));
    }
    if let Some((cert, key)) = identity {
        for side in ["listen", "connect"] {
            set(
                &format!("transport/link/tls/{side}_certificate"),
                json!(s(cert)),
            );
            set(
                &format!("transport/link/tls/{side}_private_key"),
                json!(s(key)),
            );
        }
        set("transport/link/tls/enable_mtls", json!(true));
    }
    c
}

/// Opening a client of `endpoint` must fail (zenoh's client mode gives up at once when its
/// one endpoint refuses), not hang.
fn zenoh_refused(endpoint: &str, ca: Option<&Path>, identity: Option<(&Path, &Path)>) {
    let c = zenoh_tls("client", &[], &[endpoint.to_string()], ca, identity);
    match zenoh_peer::open_within(c, WAIT) {
        Ok(_) => panic!("a zenoh client of {endpoint} was let in"),
        Err(e) => assert!(!e.contains("no answer within"), "{e}"),
    }
}

#[test]
fn zenoh_over_mutual_tls_carries_telemetry_and_refuses_nodes_without_a_signed_certificate() {
    let _s = serial();
    let dir = TempDir::new("tls-zenoh").unwrap();
    let pki = Pki::new(dir.path(), "lab-ca");
    let (router_cert, router_key) = pki.issue("router", &["127.0.0.1"]);
    let (node_cert, node_key) = pki.issue("node-a", &["127.0.0.1"]);
    let (watch_cert, watch_key) = pki.issue("watcher", &["watcher.lab.invalid"]);
    let other = Pki::new(dir.path(), "other-ca");
    let (mallory, mallory_key) = other.issue("mallory", &["127.0.0.1"]);
    let ca = pki.ca_path();

    // The lab's router: TLS only, mutual.
    let router_ep = format!("tls/127.0.0.1:{}", free_port().unwrap());
    let router = zenoh_peer::open(zenoh_tls(
        "router",
        std::slice::from_ref(&router_ep),
        &[],
        Some(&ca),
        Some((&router_cert, &router_key)),
    ))
    .unwrap();

    // A node: listens on TLS itself and joins the router over TLS with its certificate.
    let node_ep = format!("tls/127.0.0.1:{}", free_port().unwrap());
    let data = dir.path().join("data");
    let srv = Server::start_with(
        &data,
        &[
            "--node",
            "tls-a",
            "--zenoh-listen",
            &node_ep,
            "--zenoh-connect",
            &router_ep,
            "--zenoh-tls-ca",
            s(&ca),
            "--zenoh-tls-cert",
            s(&node_cert),
            "--zenoh-tls-key",
            s(&node_key),
        ],
    )
    .unwrap();
    let id = create(&srv, json!({"maneuver": {"duration_s": 2.0}}));

    // A dashboard: a client of the router with its own certificate.
    let watcher = zenoh_peer::open_within(
        zenoh_tls(
            "client",
            &[],
            std::slice::from_ref(&router_ep),
            Some(&ca),
            Some((&watch_cert, &watch_key)),
        ),
        WAIT,
    )
    .unwrap();
    let live = watcher
        .liveliness()
        .declare_subscriber(keys::session("tls-a", &id))
        .history(true)
        .wait()
        .unwrap();
    assert!(
        live.recv_timeout(WAIT).unwrap().is_some(),
        "the node's session token reached the watcher through the router"
    );
    let telemetry = watcher
        .declare_subscriber(keys::telemetry("tls-a", &id))
        .wait()
        .unwrap();
    // The subscription reaches the node through the router before the run starts.
    std::thread::sleep(Duration::from_millis(300));
    start(&srv, &id);
    let sample = telemetry
        .recv_timeout(WAIT)
        .unwrap()
        .expect("telemetry through the router over TLS");
    assert!(!sample.payload().is_empty());
    // Undeclared now: its bounded queue, full and unread, would block the watcher's receive.
    drop(telemetry);
    wait_for(Duration::from_secs(10), || {
        let (_, v) = json_of(srv.get(&format!("/api/v1/sessions/{id}"))?)?;
        Ok((v["state"] != "running").then_some(()))
    })
    .unwrap();

    // The node's own listener lets a signed client in.
    let direct = zenoh_peer::open_within(
        zenoh_tls(
            "client",
            &[],
            std::slice::from_ref(&node_ep),
            Some(&ca),
            Some((&watch_cert, &watch_key)),
        ),
        WAIT,
    )
    .unwrap();
    drop(direct);

    // Refused, at the node and at the router: no certificate, one another CA signed, and
    // a client that does not trust the lab's CA (so the other end's certificate fails).
    for ep in [&node_ep, &router_ep] {
        zenoh_refused(ep, Some(&ca), None);
        zenoh_refused(ep, Some(&ca), Some((&mallory, &mallory_key)));
        zenoh_refused(ep, Some(&other.ca_path()), Some((&watch_cert, &watch_key)));
    }
    drop(watcher);
    assert!(srv.terminate().unwrap());
    drop(router);
}
