//! Hostile input through the real router: random bytes, random
//! JSON and mutations of valid bodies under every served route and every method, from
//! every kind of caller (admin, operator, observer, revoked, unknown and malformed
//! tokens, none), with every kind of `Content-Type` and `Origin`. The router runs in
//! process over a real [`Lab`] on a temporary data dir, driven by
//! `tower::ServiceExt::oneshot`: no socket.
//!
//! For every request:
//! - never a 5xx, not even a 503 (nothing here shuts down or fills a queue), never a panic
//!   (proptest catches one and shrinks the request that caused it);
//! - every 4xx is an `application/problem+json` document whose `status` is the response's,
//!   a 401 says `WWW-Authenticate: Bearer`, a 429 says `Retry-After`;
//! - after any 4xx, and after any read, what the lab shows (`GET /api/v1/sessions` with each
//!   session's config, state, owner and run; `GET /api/v1/tokens`; `GET /api/v1/devices`) is
//!   byte for byte what it showed before.
//!
//! A request that succeeds may change the lab; [`Fixture::settle`] then puts it back to the
//! known fixture (an idle session of the operator, a paused session of the admin, its
//! tokens, no devices), so the next request meets the same lab and no session runs on its
//! own between two snapshots. Runs are seeded and bounded ([`CASES`] per property, no
//! failure file), so CI sees the same requests every time; `HOSTILE_SEED`, `HOSTILE_CASES`
//! and `HOSTILE_TRACE` (each request's status) are for exploring by hand.

// Tests: a failed unwrap is a failed test, with its message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::cell::{Cell, RefCell};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::body::{Body, Bytes};
use axum::http::{header, HeaderMap, HeaderValue, Method, Request, StatusCode};
use axum::Router;
use pendulab_lab::access::Principal;
use pendulab_lab::Lab;
use pendulab_protocol::access::{CreateToken, Role};
use pendulab_protocol::session::{CreateSession, SessionCommands, SessionConfig, SessionInfo};
use pendulab_protocol::telemetry::ClientMsg;
use pendulab_protocol::{presets, ControllerSpec, Problem, RunConfig, SessionState};
use pendulab_server::http::{self, auth, AppState};
use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, RngAlgorithm, TestCaseError, TestRng, TestRunner};
use serde_json::{json, Value};
use tower::ServiceExt as _;

/// Cases per property: enough to reach every route with every kind of caller and body
/// many times over, few enough for a debug build to stay well under a minute in all.
const CASES: u32 = 512;
/// The body limit the router is built with (the server's default is 256 KiB; smaller here
/// so an oversized body is cheap to build).
const MAX_BODY: usize = 64 * 1024;
/// The `Host` every request names, so `Origin: http://lab.test` is the server's own.
const HOST: &str = "lab.test";
/// An origin the server is told to allow (`--allowed-origins`).
const LISTED_ORIGIN: &str = "http://dash.lab:3000";

/// A fixed seed per property: the same requests on every run. `HOSTILE_SEED=n` and
/// `HOSTILE_CASES=n` explore further by hand (CI sets neither).
fn runner(seed: u8, cases: u32) -> TestRunner {
    let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<u32>().ok());
    let seed = env("HOSTILE_SEED").map_or(seed, |s| seed.wrapping_add(s as u8));
    let config = Config {
        cases: env("HOSTILE_CASES").unwrap_or(cases),
        failure_persistence: None,
        // Each case is several requests; shrinking a failure needs no more than this.
        max_shrink_iters: 512,
        ..Config::default()
    };
    TestRunner::new_with_rng(
        config,
        TestRng::from_seed(RngAlgorithm::ChaCha, &[seed; 32]),
    )
}

// ---------------------------------------------------------------------------------------
// The lab under test.

/// The bearer secrets of the fixture's tokens.
struct Secrets {
    admin: String,
    operator: String,
    observer: String,
    /// Revoked at setup: must be refused like an unknown one.
    revoked: String,
}

/// A real lab behind the real router, and the fixture every request meets.
struct Fixture {
    rt: tokio::runtime::Runtime,
    lab: Arc<Lab>,
    app: Router,
    dir: PathBuf,
    admin: Principal,
    operator: Principal,
    secrets: Secrets,
    /// Token ids that stay (the admin's, the operator's, the observer's).
    keep_tokens: Vec<String>,
    /// A live token nobody authenticates with: the target of `DELETE /tokens/{id}`.
    victim: String,
    /// The operator's session, idle.
    idle: String,
    /// The admin's session, started and paused (so it neither steps nor ends on its own).
    paused: String,
    /// The paused session's run.
    run: String,
    /// The configuration both fixture sessions have.
    config: RunConfig,
}

static DIRS: AtomicU32 = AtomicU32::new(0);

impl Fixture {
    fn new() -> Fixture {
        let dir = std::env::temp_dir().join(format!(
            "pendulab-hostile-{}-{}",
            std::process::id(),
            DIRS.fetch_add(1, Ordering::Relaxed)
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .expect("runtime");
        let lab_config = pendulab_lab::lab::LabConfig {
            data_dir: dir.clone(),
            recorder_queue_batches: 1024,
            shards: 1,
            // Sleep to each deadline: the paused session must not spin a shared core.
            spin_margin: Duration::ZERO,
            rt: Default::default(),
            max_sessions: 64,
            max_sessions_per_owner: 16,
            // A 25 s maneuver at 1 ms, the presets' own, and no longer: batch runs stay short.
            max_run_steps: 30_000,
            max_devices: 4,
            ..pendulab_lab::lab::LabConfig::default()
        };
        let lab = Arc::new(rt.block_on(async { Lab::open(&lab_config) }).expect("lab"));
        let auth = auth::Auth::new(auth::AuthOptions {
            enabled: true,
            public_read: false,
            allowed_origins: vec![LISTED_ORIGIN.into()],
            // High enough that no case meets the rate limit (its own tests are elsewhere):
            // a 429 everywhere would hide every other path.
            rate_per_s: 1_000_000,
            rate_burst: 1_000_000,
            max_streams: 32,
            ..auth::AuthOptions::default()
        });
        let state = AppState {
            conns: Arc::new(http::listen::ConnStats::default()),
            auth: Arc::new(auth),
            lab: lab.clone(),
            metrics: Arc::new(http::metrics::Metrics::default()),
            node: "hostile".into(),
            openapi: Arc::new(http::openapi::document()),
            sites: None,
        };
        let app = http::router(state, MAX_BODY);
        let token = |name: &str, role| {
            lab.tokens
                .create(&CreateToken {
                    name: name.into(),
                    role,
                    expires_in_s: None,
                })
                .expect("token")
        };
        let admin = token("root", Role::Admin);
        let operator = token("alice", Role::Operator);
        let observer = token("olga", Role::Observer);
        let revoked = token("rex", Role::Operator);
        lab.tokens.revoke(&revoked.info.id).expect("revoke");
        let victim = token("victim", Role::Observer);
        let secrets = Secrets {
            admin: admin.token.clone(),
            operator: operator.token.clone(),
            observer: observer.token.clone(),
            revoked: revoked.token.clone(),
        };
        let mut f = Fixture {
            admin: lab.tokens.verify(&admin.token).expect("admin"),
            operator: lab.tokens.verify(&operator.token).expect("operator"),
            keep_tokens: vec![admin.info.id, operator.info.id, observer.info.id],
            victim: victim.info.id,
            secrets,
            rt,
            lab,
            app,
            dir,
            idle: String::new(),
            paused: String::new(),
            run: String::new(),
            config: presets::table1(),
        };
        f.settle();
        f
    }

    /// Whether session `s` is a fixture session of `owner` in `state`, untouched.
    fn intact(&self, s: &SessionInfo, state: SessionState, owner: &str) -> bool {
        s.state == state
            && s.config == self.config
            && s.real_time_factor == 1.0
            && s.commands == SessionCommands::default()
            && s.owner == owner
            && s.plant == "simulated"
    }

    /// Puts the lab back to the fixture after a request that may have changed it: other
    /// sessions, tokens and devices removed, the two sessions as they were (re-created when
    /// changed, deleted or no longer in their state).
    fn settle(&mut self) {
        let lab = self.lab.clone();
        let rt = self.rt.handle().clone();
        rt.block_on(async {
            let sessions = lab.sessions.list().expect("list");
            let find = |id: &str| sessions.iter().find(|s| s.id == id);
            let idle_ok = find(&self.idle)
                .is_some_and(|s| self.intact(s, SessionState::Idle, &self.operator.name));
            let paused_ok = find(&self.paused).is_some_and(|s| {
                self.intact(s, SessionState::Paused, &self.admin.name)
                    && s.run_id.as_deref() == Some(self.run.as_str())
            });
            for s in &sessions {
                let keep = (s.id == self.idle && idle_ok) || (s.id == self.paused && paused_ok);
                if !keep {
                    lab.sessions.delete(&s.id).await.expect("delete a session");
                }
            }
            let create = |who: &Principal| {
                lab.sessions
                    .create(CreateSession::default(), who)
                    .expect("create the fixture session")
            };
            if !idle_ok {
                self.idle = create(&self.operator).id;
            }
            if !paused_ok {
                let id = create(&self.admin).id;
                lab.sessions.start(&id, &self.admin).await.expect("start");
                let info = lab.sessions.pause_resume(&id, true).expect("pause");
                self.run = info.run_id.expect("a paused session has a run");
                self.paused = id;
            }
            for d in lab.devices.list().expect("devices") {
                lab.devices.delete(&d.id).await.expect("delete a device");
            }
            let mut victim_ok = false;
            for t in lab.tokens.list() {
                if t.id == self.victim {
                    victim_ok = true;
                } else if !self.keep_tokens.contains(&t.id) {
                    lab.tokens.revoke(&t.id).expect("revoke");
                }
            }
            if !victim_ok {
                let v = lab
                    .tokens
                    .create(&CreateToken {
                        name: "victim".into(),
                        role: Role::Observer,
                        expires_in_s: None,
                    })
                    .expect("victim");
                self.victim = v.info.id;
            }
        });
    }

    /// Sends one request through the router.
    fn send(&self, req: Request<Body>) -> Answer {
        self.rt.block_on(send(&self.app, req))
    }

    /// What the lab shows, as the admin reads it: sessions, tokens, devices.
    fn snapshot(&self) -> Vec<(&'static str, String)> {
        ["/api/v1/sessions", "/api/v1/tokens", "/api/v1/devices"]
            .into_iter()
            .map(|path| {
                let req = Request::get(path)
                    .header(
                        header::AUTHORIZATION,
                        format!("Bearer {}", self.secrets.admin),
                    )
                    .body(Body::empty())
                    .expect("request");
                let a = self.send(req);
                assert_eq!(a.status, StatusCode::OK, "GET {path}: {}", a.text());
                (path, a.text())
            })
            .collect()
    }
}

impl Drop for Fixture {
    fn drop(&mut self) {
        let lab = self.lab.clone();
        self.rt.block_on(lab.shutdown());
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A response, read whole.
struct Answer {
    status: StatusCode,
    headers: HeaderMap,
    body: Bytes,
}

impl Answer {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
}

async fn send(app: &Router, req: Request<Body>) -> Answer {
    let resp = app.clone().oneshot(req).await.expect("infallible");
    let (parts, body) = resp.into_parts();
    let body = axum::body::to_bytes(body, usize::MAX)
        .await
        .expect("response body");
    Answer {
        status: parts.status,
        headers: parts.headers,
        body,
    }
}

/// The properties every answer keeps (see the module's doc), given the lab before and
/// after. `what` describes the request for the failure message.
fn check_answer(
    what: &str,
    method: &Method,
    a: &Answer,
    before: &[(&'static str, String)],
    after: impl FnOnce() -> Vec<(&'static str, String)>,
) -> Result<(), TestCaseError> {
    let s = a.status;
    prop_assert!(!s.is_server_error(), "{what}\n→ {s}: {}", a.text());
    if s.is_client_error() {
        let ctype = a
            .headers
            .get(header::CONTENT_TYPE)
            .map(HeaderValue::as_bytes);
        prop_assert_eq!(
            ctype,
            Some(&b"application/problem+json"[..]),
            "{}\n→ {}: {}",
            what,
            s,
            a.text()
        );
        // A HEAD answer may have its body removed on the way; what is there must be whole.
        if !(method == Method::HEAD && a.body.is_empty()) {
            let p: Problem = serde_json::from_slice(&a.body).map_err(|e| {
                TestCaseError::fail(format!(
                    "{what}\n→ {s}: not a problem document ({e}): {}",
                    a.text()
                ))
            })?;
            prop_assert_eq!(p.status, s.as_u16(), "{}\n→ {}", what, a.text());
            prop_assert!(
                p.type_.starts_with("https://pendulab.invalid/problems/") && !p.title.is_empty(),
                "{what}\n→ {}",
                a.text()
            );
        }
        if s == StatusCode::UNAUTHORIZED {
            let www = a.headers.get(header::WWW_AUTHENTICATE);
            prop_assert!(
                www.is_some_and(|v| v.as_bytes().starts_with(b"Bearer")),
                "{what}\n→ 401 without WWW-Authenticate: Bearer"
            );
        }
        if s == StatusCode::TOO_MANY_REQUESTS && a.text().contains("rate-limited") {
            prop_assert!(a.headers.contains_key(header::RETRY_AFTER), "{what}");
        }
    }
    if s.is_client_error() || is_read(method) {
        let now = after();
        for ((path, was), (_, is)) in before.iter().zip(&now) {
            prop_assert_eq!(was, is, "{}\n→ {} changed GET {}", what, s, path);
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// What a request is made of.

/// The routes a request may go to: every served one, and a few that are not.
fn targets() -> Vec<(Method, String)> {
    let mut t: Vec<(Method, String)> = http::served_routes()
        .into_iter()
        .map(|(m, p)| (Method::from_bytes(m.as_bytes()).expect("method"), p))
        .collect();
    for p in [
        "/",
        "/api/v1",
        "/api/v1/nope",
        "/api/v1/sessions/{id}/nope",
        "/api/v1/sessions/{id}/start/more",
        "//api/v1/sessions",
    ] {
        t.push((Method::GET, p.into()));
        t.push((Method::POST, p.into()));
    }
    t
}

/// Whether the route reads a JSON body (the others ignore theirs).
fn takes_body(method: &Method, path: &str) -> bool {
    match *method {
        Method::PUT | Method::PATCH => true,
        Method::POST => matches!(
            path,
            "/api/v1/sessions"
                | "/api/v1/analysis"
                | "/api/v1/runs/simulate"
                | "/api/v1/tokens"
                | "/api/v1/devices"
        ),
        _ => false,
    }
}

/// Every method a case may use, including ones no route takes.
fn methods() -> Vec<Method> {
    vec![
        Method::GET,
        Method::POST,
        Method::PUT,
        Method::PATCH,
        Method::DELETE,
        Method::HEAD,
        Method::OPTIONS,
        Method::TRACE,
        Method::from_bytes(b"PURGE").expect("method"),
    ]
}

/// What fills `{id}` (and `{name}`) in a path.
#[derive(Debug, Clone)]
enum IdChoice {
    /// The fixture's own for the route: on a session route the operator's idle session
    /// (`true`) or the admin's paused one; the paused session's run, the victim token, a
    /// preset name on theirs.
    Right(bool),
    /// The idle session's id, wherever it is.
    Idle,
    /// The paused session's run, wherever it is.
    Run,
    /// The victim token, wherever it is.
    Victim,
    /// A preset name, wherever it is.
    Preset(Index),
    /// An id of the right shape that names nothing.
    Uuid(u128),
    /// One of [`SPECIAL_IDS`], as written (already a valid path segment).
    Special(Index),
    /// Arbitrary bytes, percent-encoded.
    Garbage(Vec<u8>),
}

/// Ids that have broken path handling elsewhere: traversal, encoded separators, bytes that
/// are not UTF-8, NUL, a direction override, very long ones, empty.
const SPECIAL_IDS: &[&str] = &[
    "",
    ".",
    "..",
    "%2e%2e",
    "%2F",
    "a%2Fb",
    "%FF",
    "%C0%AF",
    "%00",
    "%0A",
    "%E2%80%AE",
    "%",
    "%zz",
    "null",
    "0",
    "-1",
    "plb_",
    "*",
    "table1",
    "figure6",
    "00000000-0000-0000-0000-000000000000",
];

fn id_choice(f: Focus) -> impl Strategy<Value = IdChoice> {
    let (right, wrong) = f.odds();
    prop_oneof![
        right => any::<bool>().prop_map(IdChoice::Right),
        wrong => prop_oneof![
            Just(IdChoice::Idle),
            Just(IdChoice::Run),
            Just(IdChoice::Victim),
            any::<Index>().prop_map(IdChoice::Preset),
            any::<u128>().prop_map(IdChoice::Uuid),
            any::<Index>().prop_map(IdChoice::Special),
            prop::collection::vec(any::<u8>(), 0..48).prop_map(IdChoice::Garbage),
            // Long ids: a path id is looked up, never stored.
            (1usize..12_000).prop_map(|n| IdChoice::Garbage(vec![b'x'; n])),
        ],
    ]
}

/// What a property varies most: everything about a request, or its body (the rest of the
/// request then mostly right, so the body reaches the decoders and the lab).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Focus {
    Everything,
    Body,
}

impl Focus {
    /// The weights of a right and a wrong choice where there is a right one.
    fn odds(self) -> (u32, u32) {
        match self {
            Focus::Everything => (2, 1),
            Focus::Body => (9, 1),
        }
    }
}

fn percent_encode(bytes: &[u8]) -> String {
    bytes
        .iter()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'.' | b'_' | b'~' => {
                (*b as char).to_string()
            }
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// Who sends the request.
#[derive(Debug, Clone)]
enum AuthChoice {
    None,
    Admin,
    Operator,
    Observer,
    Revoked,
    /// A well-formed token the lab never issued.
    Unknown(u128),
    /// An `Authorization` header that is not `Bearer <token>`, or not text.
    Malformed(Index),
}

const MALFORMED_AUTH: &[&[u8]] = &[
    b"Bearer",
    b"Bearer ",
    b"Bearer  ",
    b"Basic cm9vdDpyb290",
    b"plb_0000",
    b"bearer plb_",
    b"Bearer plb_\xff\xfe",
    b"Bearer \tplb_x",
    b"Token plb_x",
];

fn auth_choice(f: Focus) -> impl Strategy<Value = AuthChoice> {
    let (right, wrong) = f.odds();
    prop_oneof![
        right => prop_oneof![
            6 => Just(AuthChoice::Admin),
            3 => Just(AuthChoice::Operator),
            1 => Just(AuthChoice::Observer),
        ],
        wrong => prop_oneof![
            Just(AuthChoice::None),
            Just(AuthChoice::Revoked),
            any::<u128>().prop_map(AuthChoice::Unknown),
            any::<Index>().prop_map(AuthChoice::Malformed),
        ],
    ]
}

/// The `Origin` header.
#[derive(Debug, Clone)]
enum OriginChoice {
    None,
    Own,
    Listed,
    Foreign,
    /// `null`, a lookalike, bytes that are not text.
    Odd(Index),
}

const ODD_ORIGINS: &[&[u8]] = &[
    b"null",
    b"http://lab.test.evil.example",
    b"https://lab.test:443",
    b"http://LAB.TEST",
    b"http://lab.test/",
    b"http://\xff\xfe",
    b"",
];

fn origin_choice(f: Focus) -> impl Strategy<Value = OriginChoice> {
    let (right, wrong) = f.odds();
    prop_oneof![
        right => prop_oneof![
            6 => Just(OriginChoice::None),
            2 => Just(OriginChoice::Own),
            1 => Just(OriginChoice::Listed),
        ],
        wrong => prop_oneof![
            Just(OriginChoice::Foreign),
            any::<Index>().prop_map(OriginChoice::Odd),
        ],
    ]
}

/// `Content-Type` headers, from right to wrong. `None` sends none.
const CONTENT_TYPES: &[Option<&[u8]>] = &[
    None,
    Some(b"application/json"),
    Some(b"application/json; charset=utf-8"),
    Some(b"application/merge-patch+json"),
    Some(b"APPLICATION/JSON"),
    Some(b"text/plain"),
    Some(b"text/plain; charset=utf-8"),
    Some(b"application/x-www-form-urlencoded"),
    Some(b"multipart/form-data; boundary=x"),
    Some(b"application/json, text/plain"),
    Some(b"application/jsonx"),
    Some(b"application/problem+json"),
    Some(b""),
    Some(b"\xff\xfe"),
];

/// Query strings: keys the routes take and ones they do not, values right and wrong.
const QUERY_KEYS: &[&str] = &[
    "limit",
    "offset",
    "session",
    "format",
    "batch_hz",
    "decimation",
    "fields",
    "queue",
    "observations",
    "token",
    "x",
    "",
    "%FF",
];
const QUERY_VALUES: &[&str] = &[
    "",
    "0",
    "1",
    "-1",
    "50",
    "1001",
    "NaN",
    "inf",
    "-inf",
    "1e400",
    "1e-400",
    "18446744073709551616",
    "9223372036854775808",
    "0.5",
    "abc",
    "true",
    "csv",
    "json",
    "mcap",
    "x,u,r",
    "x,,nope",
    "%FF",
    "%00",
    "a%26b%3Dc",
];

fn query(f: Focus) -> impl Strategy<Value = Option<Vec<(Index, Index)>>> {
    let p = if f == Focus::Body { 0.1 } else { 0.3 };
    prop::option::weighted(
        p,
        prop::collection::vec((any::<Index>(), any::<Index>()), 0..4),
    )
}

/// The `Content-Type` a request sends.
#[derive(Debug, Clone)]
enum ContentTypeChoice {
    /// The one its route takes (`application/merge-patch+json` for PATCH, else JSON).
    Right,
    /// Any of [`CONTENT_TYPES`].
    Any(Index),
}

fn content_type_choice(f: Focus) -> impl Strategy<Value = ContentTypeChoice> {
    let (right, wrong) = f.odds();
    prop_oneof![
        right => Just(ContentTypeChoice::Right),
        wrong => any::<Index>().prop_map(ContentTypeChoice::Any),
    ]
}

/// One request, before its ids are known.
#[derive(Debug, Clone)]
struct Case {
    /// Among the routes that take a body (`true`), or all of them.
    body_route: bool,
    route: Index,
    /// Use the route's own method (else `method`).
    own_method: bool,
    method: Index,
    id: IdChoice,
    query: Option<Vec<(Index, Index)>>,
    auth: AuthChoice,
    origin: OriginChoice,
    content_type: ContentTypeChoice,
    /// Send WebSocket upgrade headers.
    upgrade: bool,
    body: BodyChoice,
}

fn case(f: Focus, body: impl Strategy<Value = BodyChoice>) -> impl Strategy<Value = Case> {
    let (own, upgrade, body_route) = match f {
        Focus::Everything => (0.75, 0.1, 0.5),
        Focus::Body => (0.95, 0.02, 0.85),
    };
    (
        (
            (prop::bool::weighted(body_route), any::<Index>()),
            prop::bool::weighted(own),
            any::<Index>(),
            id_choice(f),
            query(f),
        ),
        (
            auth_choice(f),
            origin_choice(f),
            content_type_choice(f),
            prop::bool::weighted(upgrade),
            body,
        ),
    )
        .prop_map(
            |(
                ((body_route, route), own_method, method, id, query),
                (auth, origin, content_type, upgrade, body),
            )| {
                Case {
                    body_route,
                    route,
                    own_method,
                    method,
                    id,
                    query,
                    auth,
                    origin,
                    content_type,
                    upgrade,
                    body,
                }
            },
        )
}

// ---------------------------------------------------------------------------------------
// Bodies.

/// A request body, before it is rendered.
#[derive(Debug, Clone)]
enum BodyChoice {
    Empty,
    Bytes(Vec<u8>),
    Text(String),
    Json(Value),
    /// One of [`documents`], as is: one for the route (`true`) or any.
    Valid(Index, bool),
    /// One of [`documents`], mutated.
    Mutated(Index, bool, Vec<Mutation>),
    /// One of [`documents`], padded with whitespace to beyond [`MAX_BODY`].
    Oversized(Index, usize),
    /// `depth` nested arrays or objects.
    Deep(usize, bool),
}

/// A valid document, and the routes it is for.
struct Doc {
    routes: &'static [&'static str],
    value: Value,
}

/// Valid documents for the routes that take a body: creations (partial and whole), merge
/// patches, each part a `PUT` takes, a token, a device, a batch run, an analysis. Each is
/// sent to its own routes, and to any other.
fn documents() -> Vec<Doc> {
    const CREATE: &[&str] = &["/api/v1/sessions", "/api/v1/analysis"];
    const PATCH: &[&str] = &["/api/v1/sessions/{id}"];
    const PARAMS: &[&str] = &["/api/v1/sessions/{id}/params"];
    const CONTROLLER: &[&str] = &["/api/v1/sessions/{id}/controller"];
    const MANEUVER: &[&str] = &["/api/v1/sessions/{id}/maneuver"];
    const SENSOR: &[&str] = &["/api/v1/sessions/{id}/sensor"];
    const LOOP: &[&str] = &["/api/v1/sessions/{id}/loop"];
    const RUN: &[&str] = &["/api/v1/runs/simulate", "/api/v1/analysis"];
    let t1 = presets::table1();
    let f6 = presets::figure6();
    let d = |routes, value| Doc { routes, value };
    vec![
        d(CREATE, json!({})),
        d(CREATE, json!({"preset": "figure6"})),
        d(
            CREATE,
            json!({"params": {"m2": 0.1}, "maneuver": {"duration_s": 2}}),
        ),
        d(
            CREATE,
            json!({"commands": {"zenoh": true}, "real_time_factor": 2}),
        ),
        d(
            CREATE,
            v(&CreateSession {
                preset: Some("table1".into()),
                params: Some(t1.params),
                controller: Some(t1.controller.clone()),
                maneuver: Some(t1.maneuver.clone()),
                sensor: Some(t1.sensor.clone()),
                loop_: Some(t1.loop_.clone()),
                real_time_factor: Some(1.0),
                commands: Some(SessionCommands { zenoh: false }),
                ..CreateSession::default()
            }),
        ),
        d(PATCH, json!({"params": {"m2": 0.1}})),
        d(PATCH, json!({"real_time_factor": 2.0})),
        d(PATCH, json!({"controller": {"kind": "lqr", "rho": 10}})),
        d(PATCH, json!({"maneuver": {"final_state": [0.5, 0, 0, 0]}})),
        d(PATCH, json!({"commands": {"zenoh": true}})),
        d(
            PATCH,
            v(&SessionConfig::new(
                f6.clone(),
                1.0,
                SessionCommands::default(),
            )),
        ),
        d(PARAMS, v(&t1.params)),
        d(PARAMS, v(&f6.params)),
        d(CONTROLLER, v(&t1.controller)),
        d(CONTROLLER, v(&f6.controller)),
        d(CONTROLLER, v(&ControllerSpec::Lqr(Default::default()))),
        d(
            CONTROLLER,
            v(&ControllerSpec::PolePlacement(Default::default())),
        ),
        d(CONTROLLER, json!({"kind": "open_loop", "u": 0.01})),
        d(CONTROLLER, v(&ControllerSpec::External(Default::default()))),
        d(CONTROLLER, v(&ControllerSpec::SwingUp(Default::default()))),
        d(MANEUVER, v(&t1.maneuver)),
        d(SENSOR, v(&t1.sensor)),
        d(LOOP, v(&t1.loop_)),
        d(
            &["/api/v1/tokens"],
            json!({"name": "fuzz", "role": "observer", "expires_in_s": 60}),
        ),
        d(
            &["/api/v1/devices"],
            json!({"url": "udp://127.0.0.1:9", "name": "fuzz"}),
        ),
        d(RUN, json!({"config": {"maneuver": {"duration_s": 0.2}}})),
        d(
            RUN,
            json!({"preset": "table1", "config": {"controller": {"kind": "lqr"}, "maneuver": {"duration_s": 0.1}}}),
        ),
        d(RUN, json!({"config": v(&t1), "theta1": 0.1})),
        d(RUN, json!({"config": v(&t1)})),
    ]
}

/// The document a body choice names: among those for `route` when `matched` (and there
/// are any), else among all.
fn pick<'a>(docs: &'a [Doc], route: &str, i: &Index, matched: bool) -> &'a Value {
    let mine: Vec<&Doc> = docs.iter().filter(|d| d.routes.contains(&route)).collect();
    if matched && !mine.is_empty() {
        &mine[i.index(mine.len())].value
    } else {
        &docs[i.index(docs.len())].value
    }
}

/// A protocol value as JSON (so the list above reads as data).
fn v<T: serde::Serialize>(x: &T) -> Value {
    serde_json::to_value(x).expect("protocol types serialize")
}

/// One change to a valid document, at the node an [`Index`] picks (preorder).
#[derive(Debug, Clone)]
enum Mutation {
    /// The node is removed (the whole document: the body is empty).
    Remove(Index),
    /// The node becomes another value, most often of another type.
    Retype(Index, Index),
    /// The node becomes text that is not JSON, or JSON serde refuses (see [`RAW`]).
    Raw(Index, Index),
    /// The object at or above the node gains a member no type has.
    Unknown(Index, String),
    /// The object at or above the node names its first member twice.
    Duplicate(Index),
    /// The node is wrapped in this many arrays.
    Wrap(Index, usize),
}

/// Values a node may be replaced with: wrong types, extreme numbers, strings that look
/// like numbers serde must not take for one.
fn retyped() -> Vec<Value> {
    vec![
        Value::Null,
        json!(true),
        json!(false),
        json!(0),
        json!(-1),
        json!(1e308),
        json!(-1e308),
        json!(f64::MIN_POSITIVE),
        json!(u64::MAX),
        json!(i64::MIN),
        json!(0.1),
        json!(4.5e15),
        json!(""),
        json!("NaN"),
        json!("nan"),
        json!("Infinity"),
        json!("-inf"),
        json!("1e999"),
        json!("0x10"),
        json!("\u{0}\n\u{1b}[2J"),
        json!("x".repeat(5000)),
        json!([]),
        json!([null]),
        json!([1e308, 1e308, 1e308, 1e308]),
        json!({}),
        json!({"kind": "lqr"}),
        json!({"kind": "nope"}),
        json!([[[[[[[[[[]]]]]]]]]]),
    ]
}

/// Text put where a value was, so the body is no longer what serde_json writes.
const RAW: &[&str] = &[
    "NaN",
    "-NaN",
    "Infinity",
    "-Infinity",
    "inf",
    "1e400",
    "-1e400",
    "1e-400",
    "18446744073709551616",
    "-9223372036854775809",
    "123456789012345678901234567890",
    "-0",
    "0e0",
    "01",
    "1.",
    ".5",
    "+1",
    "0x1F",
    "1_000",
    "\"\\ud800\"",
    "\"\\udc00\\ud800\"",
    "\"\\u0000\"",
    "\"\\x41\"",
    "'single'",
    "undefined",
    "",
    "[",
    "}",
    "1 2",
    "true false",
    "/* comment */ 1",
    "\"\u{feff}\"",
];

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        3 => any::<Index>().prop_map(Mutation::Remove),
        4 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Mutation::Retype(a, b)),
        3 => (any::<Index>(), any::<Index>()).prop_map(|(a, b)| Mutation::Raw(a, b)),
        2 => (any::<Index>(), prop_oneof![Just("mass".to_string()), "[a-z_]{1,12}", ".{0,8}"])
            .prop_map(|(a, k)| Mutation::Unknown(a, k)),
        1 => any::<Index>().prop_map(Mutation::Duplicate),
        1 => (any::<Index>(), prop_oneof![1usize..8, 120usize..140, 500usize..3000])
            .prop_map(|(a, d)| Mutation::Wrap(a, d)),
    ]
}

/// JSON pointers of every node of `v`, in preorder (the root is `""`).
fn pointers(v: &Value) -> Vec<String> {
    fn walk(v: &Value, at: String, out: &mut Vec<String>) {
        out.push(at.clone());
        match v {
            Value::Object(m) => {
                for (k, x) in m {
                    walk(
                        x,
                        format!("{at}/{}", k.replace('~', "~0").replace('/', "~1")),
                        out,
                    );
                }
            }
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(x, format!("{at}/{i}"), out);
                }
            }
            _ => {}
        }
    }
    let mut out = Vec::new();
    walk(v, String::new(), &mut out);
    out
}

/// The pointer of the nearest object at or above `at`.
fn object_at<'a>(doc: &'a mut Value, at: &str) -> Option<&'a mut serde_json::Map<String, Value>> {
    let mut p = at.to_string();
    loop {
        if doc.pointer(&p).is_some_and(Value::is_object) {
            return doc.pointer_mut(&p).and_then(Value::as_object_mut);
        }
        let cut = p.rfind('/')?;
        p.truncate(cut);
    }
}

/// A valid document with `muts` applied, as the bytes sent.
fn mutate(doc: &Value, muts: &[Mutation]) -> Vec<u8> {
    let mut doc = doc.clone();
    // Text substitutions made after serialization: (marker as serde_json writes it, text).
    let mut subst: Vec<(String, String)> = Vec::new();
    let mut whole: Option<String> = None;
    let retyped = retyped();
    for (n, m) in muts.iter().enumerate() {
        let ptrs = pointers(&doc);
        let at = |i: &Index| ptrs[i.index(ptrs.len())].clone();
        match m {
            Mutation::Remove(i) => {
                let p = at(i);
                match p.rfind('/') {
                    None => whole = Some(String::new()),
                    Some(cut) => {
                        let key = p[cut + 1..].replace("~1", "/").replace("~0", "~");
                        match doc.pointer_mut(&p[..cut]) {
                            Some(Value::Object(o)) => {
                                o.remove(&key);
                            }
                            Some(Value::Array(a)) => {
                                if let Ok(k) = key.parse::<usize>() {
                                    if k < a.len() {
                                        a.remove(k);
                                    }
                                }
                            }
                            _ => {}
                        }
                    }
                }
            }
            Mutation::Retype(i, j) => {
                if let Some(node) = doc.pointer_mut(&at(i)) {
                    *node = retyped[j.index(retyped.len())].clone();
                }
            }
            Mutation::Raw(i, j) => {
                let marker = format!("@@raw{n}@@");
                if let Some(node) = doc.pointer_mut(&at(i)) {
                    *node = Value::String(marker.clone());
                    subst.push((format!("\"{marker}\""), RAW[j.index(RAW.len())].to_string()));
                }
            }
            Mutation::Unknown(i, key) => {
                if let Some(o) = object_at(&mut doc, &at(i)) {
                    o.insert(key.clone(), json!(1));
                }
            }
            Mutation::Duplicate(i) => {
                let marker = format!("@@dup{n}@@");
                if let Some(o) = object_at(&mut doc, &at(i)) {
                    if let Some(first) = o.keys().next().cloned() {
                        let value = o[&first].clone();
                        o.insert(marker.clone(), value);
                        subst.push((
                            format!("\"{marker}\""),
                            serde_json::to_string(&first).expect("a key"),
                        ));
                    }
                }
            }
            Mutation::Wrap(i, depth) => {
                let marker = format!("@@wrap{n}@@");
                if let Some(node) = doc.pointer_mut(&at(i)) {
                    let inner = serde_json::to_string(node).expect("a value");
                    *node = Value::String(marker.clone());
                    subst.push((
                        format!("\"{marker}\""),
                        format!("{}{inner}{}", "[".repeat(*depth), "]".repeat(*depth)),
                    ));
                }
            }
        }
    }
    let mut text = whole.unwrap_or_else(|| serde_json::to_string(&doc).expect("a document"));
    // Later markers may sit inside earlier substitutions (a wrapped raw node): last first.
    for (marker, with) in subst.iter().rev() {
        text = text.replace(marker, with);
    }
    text.into_bytes()
}

/// Random JSON whose keys are often the protocol's own, so it reaches the decoders' inner
/// paths instead of stopping at the first unknown field.
fn json_value() -> impl Strategy<Value = Value> {
    const KEYS: &[&str] = &[
        "preset",
        "params",
        "controller",
        "maneuver",
        "sensor",
        "loop",
        "kind",
        "m1",
        "m2",
        "l1",
        "rho",
        "duration_s",
        "final_state",
        "initial_state",
        "ts",
        "seed",
        "substeps",
        "real_time_factor",
        "commands",
        "zenoh",
        "plant",
        "device",
        "name",
        "role",
        "expires_in_s",
        "url",
        "config",
        "session",
        "theta1",
        "type",
        "token",
        "k",
        "u",
    ];
    let key = prop_oneof![
        4 => prop::sample::select(KEYS).prop_map(str::to_string),
        1 => ".{0,10}",
    ];
    let leaf = prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::Bool),
        any::<i64>().prop_map(Value::from),
        any::<u64>().prop_map(Value::from),
        any::<f64>()
            .prop_map(|f| serde_json::Number::from_f64(f).map_or(Value::Null, Value::Number)),
        (-10.0f64..10.0).prop_map(Value::from),
        prop::sample::select(KEYS).prop_map(Value::from),
        prop::sample::select(vec![
            "lqr",
            "lqg",
            "pole_placement",
            "open_loop",
            "external",
            "simulated",
            "device",
            "table1",
            "figure6",
            "admin",
            "observer",
            "operator"
        ])
        .prop_map(Value::from),
        ".{0,24}".prop_map(Value::String),
    ];
    leaf.prop_recursive(5, 96, 8, move |inner| {
        prop_oneof![
            prop::collection::vec(inner.clone(), 0..8).prop_map(Value::Array),
            prop::collection::vec((key.clone(), inner), 0..8)
                .prop_map(|kv| Value::Object(kv.into_iter().collect())),
        ]
    })
}

fn random_body() -> impl Strategy<Value = BodyChoice> {
    prop_oneof![
        1 => Just(BodyChoice::Empty),
        3 => prop::collection::vec(any::<u8>(), 0..600).prop_map(BodyChoice::Bytes),
        2 => ".{0,200}".prop_map(BodyChoice::Text),
        6 => json_value().prop_map(BodyChoice::Json),
        1 => (any::<Index>(), 1usize..4096).prop_map(|(i, extra)| BodyChoice::Oversized(i, extra)),
        1 => (prop_oneof![100usize..140, 1000usize..20_000], any::<bool>())
            .prop_map(|(d, obj)| BodyChoice::Deep(d, obj)),
    ]
}

fn mutated_body() -> impl Strategy<Value = BodyChoice> {
    prop_oneof![
        1 => (any::<Index>(), prop::bool::weighted(0.8)).prop_map(|(i, m)| BodyChoice::Valid(i, m)),
        8 => (any::<Index>(), prop::bool::weighted(0.8), prop::collection::vec(mutation(), 1..4))
            .prop_map(|(i, matched, m)| BodyChoice::Mutated(i, matched, m)),
    ]
}

// ---------------------------------------------------------------------------------------
// A case, rendered against the fixture.

impl Fixture {
    fn id(&self, id: &IdChoice, route: &str) -> String {
        match id {
            IdChoice::Right(first) => {
                let preset = presets::NAMES[usize::from(!*first)];
                if route.starts_with("/api/v1/runs/") {
                    self.run.clone()
                } else if route.starts_with("/api/v1/tokens/") {
                    self.victim.clone()
                } else if route.starts_with("/api/v1/presets/") {
                    preset.into()
                } else if *first {
                    self.idle.clone()
                } else {
                    self.paused.clone()
                }
            }
            IdChoice::Idle => self.idle.clone(),
            IdChoice::Run => self.run.clone(),
            IdChoice::Victim => self.victim.clone(),
            IdChoice::Preset(i) => presets::NAMES[i.index(presets::NAMES.len())].into(),
            IdChoice::Uuid(n) => uuid::Uuid::from_u128(*n).to_string(),
            IdChoice::Special(i) => SPECIAL_IDS[i.index(SPECIAL_IDS.len())].into(),
            IdChoice::Garbage(b) => percent_encode(b),
        }
    }

    fn authorization(&self, a: &AuthChoice) -> Option<Vec<u8>> {
        let bearer = |s: &str| Some(format!("Bearer {s}").into_bytes());
        match a {
            AuthChoice::None => None,
            AuthChoice::Admin => bearer(&self.secrets.admin),
            AuthChoice::Operator => bearer(&self.secrets.operator),
            AuthChoice::Observer => bearer(&self.secrets.observer),
            AuthChoice::Revoked => bearer(&self.secrets.revoked),
            AuthChoice::Unknown(n) => bearer(&format!("plb_{n:032x}{n:032x}")),
            AuthChoice::Malformed(i) => {
                Some(MALFORMED_AUTH[i.index(MALFORMED_AUTH.len())].to_vec())
            }
        }
    }

    /// The request of `c`, and a one-line description of it for failure messages.
    fn request(
        &self,
        c: &Case,
        targets: &[(Method, String)],
        docs: &[Doc],
    ) -> (Method, Request<Body>, String) {
        let with_body: Vec<&(Method, String)> =
            targets.iter().filter(|(m, p)| takes_body(m, p)).collect();
        let (own, route) = if c.body_route {
            with_body[c.route.index(with_body.len())]
        } else {
            &targets[c.route.index(targets.len())]
        };
        let all = methods();
        let method = if c.own_method {
            own.clone()
        } else {
            all[c.method.index(all.len())].clone()
        };
        let id = self.id(&c.id, route);
        let mut uri = route
            .replace("{id}", &id)
            .replace("{name}", &id)
            .replace("{node}", &id);
        if let Some(pairs) = &c.query {
            let q: Vec<String> = pairs
                .iter()
                .map(|(k, v)| {
                    format!(
                        "{}={}",
                        QUERY_KEYS[k.index(QUERY_KEYS.len())],
                        QUERY_VALUES[v.index(QUERY_VALUES.len())]
                    )
                })
                .collect();
            uri = format!("{uri}?{}", q.join("&"));
        }
        let body: Vec<u8> = match &c.body {
            BodyChoice::Empty => Vec::new(),
            BodyChoice::Bytes(b) => b.clone(),
            BodyChoice::Text(t) => t.clone().into_bytes(),
            BodyChoice::Json(v) => serde_json::to_vec(v).expect("json"),
            BodyChoice::Valid(i, matched) => {
                serde_json::to_vec(pick(docs, route, i, *matched)).expect("json")
            }
            BodyChoice::Mutated(i, matched, m) => mutate(pick(docs, route, i, *matched), m),
            BodyChoice::Oversized(i, extra) => {
                let mut b = serde_json::to_vec(pick(docs, route, i, true)).expect("json");
                b.resize(MAX_BODY + extra, b' ');
                b
            }
            BodyChoice::Deep(d, obj) => {
                let (open, close) = if *obj {
                    ("{\"params\":", "}")
                } else {
                    ("[", "]")
                };
                format!("{}1{}", open.repeat(*d), close.repeat(*d)).into_bytes()
            }
        };
        let mut b = Request::builder().method(method.clone()).uri(&uri);
        b = b.header(header::HOST, HOST);
        if let Some(a) = self.authorization(&c.auth) {
            b = b.header(
                header::AUTHORIZATION,
                HeaderValue::from_bytes(&a).expect("header"),
            );
        }
        let origin: Option<&[u8]> = match &c.origin {
            OriginChoice::None => None,
            OriginChoice::Own => Some(b"http://lab.test"),
            OriginChoice::Listed => Some(LISTED_ORIGIN.as_bytes()),
            OriginChoice::Foreign => Some(b"http://evil.example"),
            OriginChoice::Odd(i) => Some(ODD_ORIGINS[i.index(ODD_ORIGINS.len())]),
        };
        if let Some(o) = origin {
            b = b.header(header::ORIGIN, HeaderValue::from_bytes(o).expect("header"));
        }
        let ctype = match &c.content_type {
            ContentTypeChoice::Right if method == Method::PATCH => {
                Some(&b"application/merge-patch+json"[..])
            }
            ContentTypeChoice::Right => Some(&b"application/json"[..]),
            ContentTypeChoice::Any(i) => CONTENT_TYPES[i.index(CONTENT_TYPES.len())],
        };
        if let Some(t) = ctype {
            b = b.header(
                header::CONTENT_TYPE,
                HeaderValue::from_bytes(t).expect("header"),
            );
        }
        if c.upgrade {
            b = b
                .header(header::CONNECTION, "upgrade")
                .header(header::UPGRADE, "websocket")
                .header(header::SEC_WEBSOCKET_VERSION, "13")
                .header(header::SEC_WEBSOCKET_KEY, "dGhlIHNhbXBsZSBub25jZQ==")
                .header(header::SEC_WEBSOCKET_PROTOCOL, "foxglove.websocket.v1");
        }
        let what = format!(
            "{method} {} auth={:?} origin={:?} content-type={:?} upgrade={} body({} bytes)={}",
            if uri.len() > 200 {
                format!("{}…", &uri[..200])
            } else {
                uri.clone()
            },
            c.auth,
            c.origin,
            ctype.map(String::from_utf8_lossy),
            c.upgrade,
            body.len(),
            String::from_utf8_lossy(&body[..body.len().min(300)])
        );
        let req = b
            .body(Body::from(body))
            .expect("a request a client could send");
        (method, req, what)
    }

    /// Runs `cases` seeded requests whose bodies come from `body`; returns how many of them
    /// were refused (4xx) and how many were sent.
    fn hammer(
        &mut self,
        seed: u8,
        focus: Focus,
        cases: u32,
        body: impl Strategy<Value = BodyChoice>,
    ) -> (u32, u32) {
        let targets = targets();
        let docs = documents();
        let before = RefCell::new(self.snapshot());
        let counts = Cell::new((0u32, 0u32));
        let statuses = RefCell::new(std::collections::BTreeMap::<u16, u32>::new());
        let this = RefCell::new(self);
        let result = runner(seed, cases).run(&case(focus, body), |c| {
            let mut f = this.borrow_mut();
            let (method, req, what) = f.request(&c, &targets, &docs);
            let a = f.send(req);
            let (refused, total) = counts.get();
            counts.set((refused + u32::from(a.status.is_client_error()), total + 1));
            *statuses.borrow_mut().entry(a.status.as_u16()).or_default() += 1;
            if std::env::var_os("HOSTILE_TRACE").is_some() {
                eprintln!("{} {}", a.status.as_u16(), &what[..what.len().min(160)]);
            }
            let checked = check_answer(&what, &method, &a, &before.borrow(), || f.snapshot());
            // A success may have changed the lab, and so may a failing case: either way the
            // next case (or the shrinker's) meets the fixture again.
            let untouched = checked.is_ok() && (a.status.is_client_error() || is_read(&method));
            if !untouched {
                f.settle();
                *before.borrow_mut() = f.snapshot();
            }
            checked
        });
        if let Err(e) = result {
            panic!("{e}");
        }
        eprintln!("statuses: {:?}", statuses.borrow());
        counts.get()
    }
}

fn is_read(method: &Method) -> bool {
    matches!(*method, Method::GET | Method::HEAD)
}

// ---------------------------------------------------------------------------------------
// The properties.

#[test]
fn random_bodies_on_every_route_are_refused_cleanly() {
    let t = Instant::now();
    let mut f = Fixture::new();
    let (refused, total) = f.hammer(1, Focus::Everything, CASES, random_body());
    eprintln!(
        "random bodies: {total} requests, {refused} refused, {:.1?}",
        t.elapsed()
    );
}

#[test]
fn mutated_valid_bodies_on_every_route_are_refused_cleanly() {
    let t = Instant::now();
    let mut f = Fixture::new();
    let (refused, total) = f.hammer(2, Focus::Body, CASES, mutated_body());
    eprintln!(
        "mutated bodies: {total} requests, {refused} refused, {:.1?}",
        t.elapsed()
    );
}

/// Not left to chance: every target × every method, from an admin and from nobody, with no
/// body and with a broken one.
#[test]
fn every_route_and_method_answers_with_a_problem_or_success() {
    let t = Instant::now();
    let mut f = Fixture::new();
    let mut n = 0;
    for (_, route) in targets() {
        for method in methods() {
            for auth in [AuthChoice::Admin, AuthChoice::None, AuthChoice::Observer] {
                for (ctype, body) in [
                    (None, &b""[..]),
                    (Some("application/json"), &b"{\"params\":"[..]),
                ] {
                    let before = f.snapshot();
                    let uri = route
                        .replace("{id}", &f.paused)
                        .replace("{name}", "table1")
                        .replace("{node}", "hostile");
                    let mut b = Request::builder()
                        .method(method.clone())
                        .uri(&uri)
                        .header(header::HOST, HOST);
                    if let Some(a) = f.authorization(&auth) {
                        b = b.header(header::AUTHORIZATION, a);
                    }
                    if let Some(c) = ctype {
                        b = b.header(header::CONTENT_TYPE, c);
                    }
                    let req = b.body(Body::from(body.to_vec())).expect("request");
                    let what = format!(
                        "{method} {uri} auth={auth:?} body={}",
                        String::from_utf8_lossy(body)
                    );
                    let a = f.send(req);
                    n += 1;
                    let r = check_answer(&what, &method, &a, &before, || f.snapshot());
                    if let Err(e) = r {
                        panic!("{e}");
                    }
                    if a.status.is_success() && !is_read(&method) {
                        f.settle();
                    }
                }
            }
        }
    }
    eprintln!("sweep: {n} requests, {:.1?}", t.elapsed());
}

/// The checker itself: a property that cannot fail proves nothing.
#[test]
fn the_checker_refuses_what_it_must() {
    let answer = |status: u16, ctype: &'static str, body: &str| {
        let mut headers = HeaderMap::new();
        headers.insert(header::CONTENT_TYPE, HeaderValue::from_static(ctype));
        Answer {
            status: StatusCode::from_u16(status).expect("status"),
            headers,
            body: Bytes::from(body.to_string()),
        }
    };
    let problem = |status: u16| {
        format!(
            r#"{{"type":"https://pendulab.invalid/problems/not-found","title":"Not found","status":{status},"detail":"x"}}"#
        )
    };
    let lab = vec![("/api/v1/sessions", "[]".to_string())];
    let same = || lab.clone();
    let changed = || vec![("/api/v1/sessions", "[1]".to_string())];
    let ok = answer(404, "application/problem+json", &problem(404));
    assert!(check_answer("ok", &Method::POST, &ok, &lab, same).is_ok());
    assert!(check_answer("changed", &Method::POST, &ok, &lab, changed).is_err());
    let plain = answer(404, "text/plain", "no");
    assert!(check_answer("plain", &Method::POST, &plain, &lab, same).is_err());
    let wrong = answer(404, "application/problem+json", &problem(400));
    assert!(check_answer("status", &Method::POST, &wrong, &lab, same).is_err());
    let empty = answer(405, "application/problem+json", "");
    assert!(check_answer("empty", &Method::PUT, &empty, &lab, same).is_err());
    assert!(check_answer("head", &Method::HEAD, &empty, &lab, same).is_ok());
    let unavailable = answer(503, "application/problem+json", &problem(503));
    assert!(check_answer("503", &Method::GET, &unavailable, &lab, same).is_err());
    let no_www = answer(401, "application/problem+json", &problem(401));
    assert!(check_answer("401", &Method::GET, &no_www, &lab, same).is_err());
    // A read that succeeds must not change the lab either; a write that succeeds may.
    let read = answer(200, "application/json", "{}");
    assert!(check_answer("read", &Method::GET, &read, &lab, changed).is_err());
    assert!(check_answer("write", &Method::POST, &read, &lab, changed).is_ok());
}

/// Found by the properties: axum answered a path asked with a method it does not take
/// with an empty 405. Now a problem document, and axum's `Allow` stays.
#[test]
fn regression_a_method_the_path_does_not_take_is_a_problem_with_allow() {
    let f = Fixture::new();
    for (method, path, auth) in [
        (Method::PUT, "/api/v1/sessions".to_string(), true),
        // (OPTIONS is not here: with --allowed-origins, as in this fixture, it is the CORS
        // preflight, which the CORS layer answers for every path.)
        (Method::DELETE, "/healthz".to_string(), false),
        (
            Method::PATCH,
            format!("/api/v1/sessions/{}/start", f.idle),
            true,
        ),
    ] {
        let mut b = Request::builder()
            .method(method.clone())
            .uri(&path)
            .header(header::HOST, HOST);
        if auth {
            b = b.header(header::AUTHORIZATION, format!("Bearer {}", f.secrets.admin));
        }
        let a = f.send(b.body(Body::empty()).expect("request"));
        assert_eq!(a.status, StatusCode::METHOD_NOT_ALLOWED, "{method} {path}");
        let p: Problem = serde_json::from_slice(&a.body).expect("a problem document");
        assert_eq!(
            (p.status, p.title.as_str()),
            (405, "Method not allowed"),
            "{method} {path}"
        );
        assert!(
            a.headers.contains_key(header::ALLOW),
            "{method} {path}: {:?}",
            a.headers
        );
    }
}

/// Found by the properties: a path id that is not UTF-8 once percent-decoded (`%FF`) got
/// axum's plain-text 400. Now a problem document on every route with a path parameter
/// (a session route's guard looks the raw id up first: not found).
#[test]
fn regression_a_path_id_that_is_not_utf8_is_a_problem() {
    let f = Fixture::new();
    for (method, path, kind) in [
        (Method::GET, "/api/v1/sessions/%FF", "bad-path"),
        (Method::GET, "/api/v1/runs/%80/samples", "bad-path"),
        (Method::DELETE, "/api/v1/tokens/%FF", "bad-path"),
        (Method::GET, "/api/v1/presets/%FE", "bad-path"),
        (Method::GET, "/api/v1/devices/%FF", "bad-path"),
        (Method::POST, "/api/v1/devices/%FF/connect", "bad-path"),
        (Method::POST, "/api/v1/sessions/%C0%AF/start", "not-found"),
    ] {
        let req = Request::builder()
            .method(method.clone())
            .uri(path)
            .header(header::HOST, HOST)
            .header(header::AUTHORIZATION, format!("Bearer {}", f.secrets.admin))
            .body(Body::empty())
            .expect("request");
        let a = f.send(req);
        let p: Problem = serde_json::from_slice(&a.body)
            .unwrap_or_else(|e| panic!("{method} {path}: not a problem ({e}): {}", a.text()));
        assert_eq!(
            p.type_,
            format!("https://pendulab.invalid/problems/{kind}"),
            "{method} {path}"
        );
        assert_eq!(p.status, a.status.as_u16(), "{method} {path}");
    }
}

// ---------------------------------------------------------------------------------------
// The stream WebSocket's client messages.

/// Mutations of the stream's valid client messages, and arbitrary text.
fn stream_text() -> impl Strategy<Value = String> {
    let valid: Vec<Value> = vec![
        json!({"type": "subscribe"}),
        json!({"type": "subscribe", "batch_hz": 20, "decimation": 10, "fields": "x,u", "queue": 64}),
        json!({"type": "set_reference", "theta1": 0.5}),
        json!({"type": "estop"}),
        json!({"type": "torque", "k": 3, "u": -0.1}),
        json!({"type": "auth", "token": "plb_0123"}),
    ];
    prop_oneof![
        1 => ".{0,64}",
        1 => prop::collection::vec(any::<u8>(), 0..64).prop_map(|b| String::from_utf8_lossy(&b).into_owned()),
        2 => json_value().prop_map(|v| v.to_string()),
        4 => (prop::sample::select(valid), prop::collection::vec(mutation(), 0..3))
            .prop_map(|(doc, m)| String::from_utf8_lossy(&mutate(&doc, &m)).into_owned()),
    ]
}

#[test]
fn stream_client_messages_parse_or_say_why() {
    let mut runner = runner(3, 1024);
    runner
        .run(&stream_text(), |text| {
            // The auth message: a token only from {"type":"auth","token":<string>}, nothing
            // more (duplicate members are refused too, which the value below cannot show).
            let token = auth::auth_message(&text);
            let doc: Option<Value> = serde_json::from_str(&text).ok();
            let exact = doc.as_ref().and_then(Value::as_object).is_some_and(|o| {
                o.len() == 2
                    && o.get("type") == Some(&json!("auth"))
                    && o.get("token").is_some_and(Value::is_string)
            });
            if let Some(t) = &token {
                prop_assert!(exact, "a token from {}", text);
                prop_assert_eq!(Some(&json!(t)), doc.as_ref().and_then(|d| d.get("token")));
            }
            if let (true, Some(d)) = (exact, &doc) {
                let canonical = d.to_string();
                if canonical.len() <= 4096 {
                    prop_assert_eq!(
                        auth::auth_message(&canonical).as_ref().map(|t| json!(t)),
                        d.get("token").cloned(),
                        "{}",
                        canonical
                    );
                }
            }
            // A command: parsed, or refused with an error that says which kind: syntax (with
            // its position) for text that is not JSON, else what is wrong with the document.
            // The socket answers it and stays open.
            match serde_json::from_str::<ClientMsg>(&text) {
                Ok(cmd) => {
                    prop_assert!(
                        doc.is_some(),
                        "a command from text that is not JSON: {}",
                        text
                    );
                    let again: ClientMsg =
                        serde_json::from_str(&serde_json::to_string(&cmd).expect("ser"))
                            .expect("round trip");
                    prop_assert_eq!(again, cmd);
                }
                Err(e) => {
                    use serde_json::error::Category;
                    let msg = e.to_string();
                    match e.classify() {
                        // Never "syntax" for a JSON document, and always with a position.
                        Category::Syntax | Category::Eof => prop_assert!(
                            doc.is_none() && e.line() > 0,
                            "{} → {:?}: {}",
                            text,
                            e.classify(),
                            msg
                        ),
                        // Else it says what is wrong. (It names the field only when serde
                        // can: inside the tagged variants it cannot, e.g. `invalid type:
                        // string "x", expected f64` for `{"type":"torque","k":1,"u":"x"}`.)
                        Category::Data => prop_assert!(!msg.is_empty(), "{}", text),
                        Category::Io => prop_assert!(false, "an I/O error from a string: {}", msg),
                    }
                }
            }
            Ok(())
        })
        .unwrap_or_else(|e| panic!("{e}"));
}
