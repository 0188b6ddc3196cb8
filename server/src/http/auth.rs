//! The one check every request passes through: where it comes from (`Origin`), who sends
//! it (a bearer token, verified by [`pendulab_lab::tokens::Tokens`]), what its route needs
//! ([`need`]: one table for every route), whether it is the caller's session to drive
//! ([`pendulab_lab::session::Sessions::authorize`]) and whether the caller is over their
//! request rate. Handlers read the [`Caller`] this layer inserts.
//!
//! WebSocket upgrades may come without a token (browsers cannot set headers on them):
//! their [`Caller`] is then unidentified and the socket's first message must be
//! `{"type":"auth","token":…}` ([`authenticate_first`]).

use std::collections::HashMap;
use std::num::NonZeroU32;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use axum::extract::ws::{CloseFrame, Message, WebSocket};
use axum::extract::{MatchedPath, Request};
use axum::http::{header, HeaderMap, Method};
use axum::middleware::Next;
use axum::response::{IntoResponse as _, Response};
use governor::{DefaultKeyedRateLimiter, Quota, RateLimiter};
use pendulab_lab::access::{Act, Principal};
use pendulab_lab::LabError;
use pendulab_protocol::access::Role;

use super::problem::ApiError;
use pendulab_lab::Lab;

/// How long a WebSocket without a token header has to send its auth message.
pub const FIRST_MESSAGE_WAIT: Duration = Duration::from_secs(5);
/// WebSocket close code for a refused or revoked token (RFC 6455 "policy violation").
pub const CLOSE_POLICY: u16 = 1008;

/// The access options of a server.
#[derive(Debug, Clone, PartialEq)]
pub struct AuthOptions {
    /// Check tokens at all (`--no-auth` turns it off: one user on a laptop).
    pub enabled: bool,
    /// Let reads (GET) through without a token, as the `public` observer.
    pub public_read: bool,
    /// Origins besides the server's own whose pages may send mutating requests and open
    /// WebSockets (exact `scheme://host[:port]`).
    pub allowed_origins: Vec<String>,
    /// Requests per second a token below admin may make (its bucket refills at this rate).
    pub rate_per_s: u32,
    /// Requests a token below admin may make at once before the rate applies.
    pub rate_burst: u32,
    /// WebSockets (stream and Foxglove) one token may hold open at once.
    pub max_streams: usize,
    /// Stream WebSockets open on one session at once, whoever holds them (admins too:
    /// this bounds memory, not people).
    pub max_streams_per_session: usize,
    /// WebSockets open on the server at once, whoever holds them.
    pub max_streams_total: usize,
}

impl Default for AuthOptions {
    fn default() -> Self {
        AuthOptions {
            enabled: true,
            public_read: false,
            allowed_origins: Vec::new(),
            rate_per_s: 100,
            rate_burst: 200,
            max_streams: 32,
            max_streams_per_session: 256,
            max_streams_total: 1024,
        }
    }
}

/// The access state of a server: its options, the rate limiter, open streams per token.
pub struct Auth {
    opts: AuthOptions,
    limiter: DefaultKeyedRateLimiter<String>,
    streams: Mutex<Streams>,
}

/// Open WebSockets: per token, per session, and in all.
#[derive(Default)]
struct Streams {
    by_token: HashMap<String, usize>,
    by_session: HashMap<String, usize>,
    total: usize,
}

/// Counts one more under `key`.
fn bump(map: &mut HashMap<String, usize>, key: &str) {
    *map.entry(key.to_string()).or_insert(0) += 1;
}

/// Counts one less under `key`, forgetting keys that reach zero (the maps stay as small as
/// what is open).
fn unbump(map: &mut HashMap<String, usize>, key: &str) {
    if let Some(n) = map.get_mut(key) {
        *n = n.saturating_sub(1);
        if *n == 0 {
            map.remove(key);
        }
    }
}

impl Auth {
    /// Access state for `opts` (rates of 0 are raised to 1).
    pub fn new(opts: AuthOptions) -> Auth {
        let per_s = NonZeroU32::new(opts.rate_per_s).unwrap_or(NonZeroU32::MIN);
        let burst = NonZeroU32::new(opts.rate_burst).unwrap_or(NonZeroU32::MIN);
        Auth {
            limiter: RateLimiter::keyed(Quota::per_second(per_s).allow_burst(burst)),
            streams: Mutex::new(Streams::default()),
            opts,
        }
    }

    /// The options.
    pub fn options(&self) -> &AuthOptions {
        &self.opts
    }

    /// Whether `origin` may send mutating requests to a server reached as `host`.
    fn origin_allowed(&self, origin: &str, host: Option<&str>) -> bool {
        if let Some(h) = host {
            if origin == format!("http://{h}") || origin == format!("https://{h}") {
                return true;
            }
        }
        self.opts.allowed_origins.iter().any(|o| o == origin)
    }

    /// Refuses (403) a request whose `Origin` is neither the server's own nor allowed: a page
    /// on another site must not drive the lab through a student's browser. Requests without
    /// `Origin` (the CLI, scripts) are not from a page and pass.
    fn check_origin(&self, headers: &HeaderMap) -> Result<(), ApiError> {
        let Some(origin) = headers.get(header::ORIGIN) else {
            return Ok(());
        };
        let origin = origin.to_str().unwrap_or("(not text)");
        let host = headers.get(header::HOST).and_then(|h| h.to_str().ok());
        if self.origin_allowed(origin, host) {
            Ok(())
        } else {
            Err(ApiError::Denied {
                status: axum::http::StatusCode::FORBIDDEN,
                detail: format!(
                    "requests from the page of origin {} may not act on this server \
                     (its own origin, or one given with --allowed-origins, may)",
                    pendulab_protocol::access::log_safe(origin)
                ),
            })
        }
    }

    /// One request of `who` against their rate: 429 with the seconds to wait when over.
    /// Admins and the single user of `--no-auth` are not limited.
    fn check_rate(&self, who: &Principal) -> Result<(), ApiError> {
        if !self.opts.enabled || who.role == Role::Admin {
            return Ok(());
        }
        let key = who.token_id.clone().unwrap_or_else(|| who.name.clone());
        self.limiter.check_key(&key).map_err(|not_until| {
            let wait = not_until.wait_time_from(governor::clock::Clock::now(
                &governor::clock::DefaultClock::default(),
            ));
            ApiError::RateLimited {
                retry_after_s: wait.as_secs_f64().ceil().max(1.0) as u64,
                detail: format!(
                    "{} is over {} requests per second (burst {})",
                    who.name, self.opts.rate_per_s, self.opts.rate_burst
                ),
            }
        })
    }

    /// Takes one of `who`'s open-stream places (on `session`, for a session's stream), or
    /// says which limit refuses it: the token's, the session's or the server's.
    pub fn open_stream(
        self: &Arc<Self>,
        who: &Principal,
        session: Option<&str>,
    ) -> Result<StreamPlace, LabError> {
        let key = who.token_id.clone().unwrap_or_else(|| who.name.clone());
        let mut s = self
            .streams
            .lock()
            .map_err(|_| LabError::Internal("stream table poisoned".into()))?;
        if s.total >= self.opts.max_streams_total {
            return Err(LabError::Limit(format!(
                "the server has {} open streams; at most {}",
                s.total, self.opts.max_streams_total
            )));
        }
        if let Some(id) = session {
            let n = s.by_session.get(id).copied().unwrap_or(0);
            if n >= self.opts.max_streams_per_session {
                return Err(LabError::Limit(format!(
                    "session {id} has {n} open streams; at most {}",
                    self.opts.max_streams_per_session
                )));
            }
        }
        let n = s.by_token.get(&key).copied().unwrap_or(0);
        if self.opts.enabled && who.role < Role::Admin && n >= self.opts.max_streams {
            return Err(LabError::Limit(format!(
                "{} already holds {n} open streams; at most {}",
                who.name, self.opts.max_streams
            )));
        }
        bump(&mut s.by_token, &key);
        if let Some(id) = session {
            bump(&mut s.by_session, id);
        }
        s.total += 1;
        Ok(StreamPlace {
            auth: self.clone(),
            key,
            session: session.map(str::to_string),
        })
    }

    /// WebSockets open on the server now.
    pub fn open_streams(&self) -> usize {
        self.streams.lock().map(|s| s.total).unwrap_or(0)
    }
}

/// One open stream of a token (on a session), given back when dropped.
pub struct StreamPlace {
    auth: Arc<Auth>,
    key: String,
    session: Option<String>,
}

impl Drop for StreamPlace {
    fn drop(&mut self) {
        if let Ok(mut s) = self.auth.streams.lock() {
            unbump(&mut s.by_token, &self.key);
            if let Some(id) = &self.session {
                unbump(&mut s.by_session, id);
            }
            s.total = s.total.saturating_sub(1);
        }
    }
}

/// Who is calling: identified by a token (or `--no-auth`, `--public-read`), or, for a
/// WebSocket upgrade without a token header, not yet (its first message must say).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Caller(pub Option<Principal>);

/// What a route needs of its caller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Nothing: health, the OpenAPI document, the web page and its assets.
    Public,
    /// An identified caller of any role (or none under `--public-read`).
    Read,
    /// At least this role.
    Role(Role),
    /// To act on the session in the path.
    Session(Act),
    /// A WebSocket: a token now or in its first message; commands are checked one by one.
    Stream,
}

/// The one table of what each route needs. Anything not listed needs an admin: a route
/// added without a rule is closed, not open.
pub fn need(method: &Method, route: &str) -> Need {
    let read = matches!(*method, Method::GET | Method::HEAD);
    match route {
        "/healthz" | "/api/v1/openapi.json" => Need::Public,
        _ if *method == Method::OPTIONS => Need::Public,
        "/api/v1/sessions/{id}/stream"
        | "/api/v1/studies/{id}/events"
        | "/api/v1/sites/{node}/sessions/{id}/stream"
        | "/foxglove"
            if read =>
        {
            Need::Stream
        }
        r if r.starts_with("/api/v1/tokens") => Need::Role(Role::Admin),
        "/api/v1/whoami" if read => Need::Read,
        r if read && (r.starts_with("/api/") || r == "/metrics") => Need::Read,
        // The web page and its assets: the login form must load without a token.
        _ if read => Need::Public,
        // A computation that changes nothing.
        "/api/v1/analysis" => Need::Read,
        "/api/v1/sessions" | "/api/v1/runs/simulate" | "/api/v1/runs/import" => {
            Need::Role(Role::Operator)
        }
        // Cancelling is the owner's or an admin's: the lab checks whose study it is.
        "/api/v1/studies" | "/api/v1/studies/{id}/cancel" => Need::Role(Role::Operator),
        // A fit reads a run and changes nothing recorded; it costs a core for a moment.
        "/api/v1/runs/{id}/identify" | "/api/v1/identify/{id}/cancel" => Need::Role(Role::Operator),
        r if r.starts_with("/api/v1/sessions/{id}") => Need::Session(Act::Drive),
        r if r.starts_with("/api/v1/devices/{id}/lease") => Need::Role(Role::Operator),
        _ => Need::Role(Role::Admin),
    }
}

fn unauthorized(detail: impl Into<String>) -> ApiError {
    ApiError::Denied {
        status: axum::http::StatusCode::UNAUTHORIZED,
        detail: detail.into(),
    }
}

/// The bearer token of a request: `None` without an `Authorization` header, an error when
/// the header is not `Bearer <token>`.
fn bearer(headers: &HeaderMap) -> Result<Option<&str>, ApiError> {
    let Some(v) = headers.get(header::AUTHORIZATION) else {
        return Ok(None);
    };
    let v = v
        .to_str()
        .map_err(|_| unauthorized("the Authorization header is not text"))?;
    match v.split_once(' ') {
        Some((scheme, token)) if scheme.eq_ignore_ascii_case("bearer") && !token.is_empty() => {
            Ok(Some(token.trim()))
        }
        _ => Err(unauthorized(
            "the Authorization header must be 'Bearer <token>'",
        )),
    }
}

fn is_upgrade(headers: &HeaderMap) -> bool {
    headers
        .get(header::UPGRADE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.eq_ignore_ascii_case("websocket"))
}

/// Whether a method changes something.
pub fn is_mutating(method: &Method) -> bool {
    !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS)
}

/// The session id of a `/api/v1/sessions/{id}/…` path (as sent: an id that only matches
/// after percent-decoding is simply not found, which refuses rather than admits).
fn session_id(path: &str) -> Option<&str> {
    path.strip_prefix("/api/v1/sessions/")
        .map(|rest| rest.split('/').next().unwrap_or(rest))
}

/// Whether the request's sender may read at all (auth off, public reads, or a live
/// token): what the lab tells a reader, such as the ids a shortened one could mean, it
/// tells no one else. The route's own rule is still checked later by [`check`].
pub fn may_read(auth: &Auth, lab: &Lab, headers: &HeaderMap) -> bool {
    if !auth.opts.enabled || auth.opts.public_read {
        return true;
    }
    matches!(bearer(headers), Ok(Some(token)) if lab.tokens.verify(token).is_ok())
}

/// Decides whether `req` may proceed, and who sends it.
pub fn check(auth: &Auth, lab: &Lab, req: &Request) -> Result<Caller, ApiError> {
    let route = req.extensions().get::<MatchedPath>().map(|m| m.as_str());
    // An unmatched route is answered 404 by the fallback, whoever asks.
    let need = route.map_or(Need::Public, |r| need(req.method(), r));
    let headers = req.headers();
    if is_mutating(req.method()) || is_upgrade(headers) {
        auth.check_origin(headers)?;
    }
    let who = if !auth.opts.enabled {
        Some(Principal::anonymous())
    } else {
        match bearer(headers)? {
            Some(token) => Some(lab.tokens.verify(token).map_err(ApiError::from)?),
            None => match need {
                Need::Public => None,
                Need::Stream if auth.opts.public_read => Some(Principal::public()),
                Need::Stream => return Ok(Caller(None)),
                Need::Read if auth.opts.public_read => Some(Principal::public()),
                _ => {
                    return Err(unauthorized(
                        "this needs a token: send 'Authorization: Bearer <token>'",
                    ))
                }
            },
        }
    };
    let Some(who) = who else {
        return Ok(Caller(None));
    };
    auth.check_rate(&who)?;
    match need {
        Need::Public | Need::Read | Need::Stream => {}
        Need::Role(r) => who.require(r)?,
        Need::Session(act) => {
            let id = session_id(req.uri().path()).unwrap_or_default();
            lab.sessions.authorize(&who, id, act)?;
        }
    }
    Ok(Caller(Some(who)))
}

/// The middleware's body: refuses what [`check`] refuses, else hands the [`Caller`] on.
pub async fn guard(auth: &Auth, lab: &Lab, mut req: Request, next: Next) -> Response {
    match check(auth, lab, &req) {
        Ok(caller) => {
            req.extensions_mut().insert(caller);
            next.run(req).await
        }
        Err(e) => e.into_response(),
    }
}

/// Whether `who` may send `command` (`subscribe`, `set_reference`, `estop`, `torque`) on
/// the stream of `session`: subscribing is reading, the rest is driving.
pub fn authorize_command(
    auth: &Auth,
    lab: &Lab,
    who: &Principal,
    session: &str,
    command: &str,
) -> Result<(), LabError> {
    let act = if command == "subscribe" {
        Act::Read
    } else {
        Act::Drive
    };
    if act == Act::Drive && auth.opts.enabled {
        if let Some(id) = &who.token_id {
            if !lab.tokens.is_live(id) {
                return Err(LabError::Unauthorized("the token was revoked".into()));
            }
        }
    }
    lab.sessions.authorize(who, session, act)
}

/// Closes `socket` with the policy code and `reason` (best effort: the client may be gone).
pub async fn close_policy(socket: &mut WebSocket, reason: &str) {
    let frame = CloseFrame {
        code: CLOSE_POLICY,
        reason: reason.to_string().into(),
    };
    let _ = tokio::time::timeout(
        Duration::from_secs(1),
        socket.send(Message::Close(Some(frame))),
    )
    .await;
}

/// The token of a `{"type":"auth","token":…}` message, if `text` is one.
pub fn auth_message(text: &str) -> Option<String> {
    #[derive(serde::Deserialize)]
    #[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
    enum AuthMsg {
        Auth { token: String },
    }
    if text.len() > 4096 {
        return None;
    }
    match serde_json::from_str::<AuthMsg>(text) {
        Ok(AuthMsg::Auth { token }) => Some(token),
        Err(_) => None,
    }
}

/// The first message of a socket opened without a token header: `{"type":"auth",
/// "token":…}` within [`FIRST_MESSAGE_WAIT`]. Anything else closes the socket (1008).
pub async fn authenticate_first(lab: &Lab, socket: &mut WebSocket) -> Option<Principal> {
    let msg = tokio::time::timeout(FIRST_MESSAGE_WAIT, socket.recv()).await;
    let why = match msg {
        Ok(Some(Ok(Message::Text(t)))) => match auth_message(t.as_str()) {
            Some(token) => match lab.tokens.verify(&token) {
                Ok(who) => return Some(who),
                Err(e) => e.to_string(),
            },
            None => "the first message must be {\"type\":\"auth\",\"token\":…}".into(),
        },
        Err(_) => "no auth message in time".into(),
        _ => "the first message must be {\"type\":\"auth\",\"token\":…}".into(),
    };
    close_policy(socket, &format!("unauthorized: {why}")).await;
    None
}

/// Resolves when the token `who` holds stops working (revoked, or expired): streams
/// select on it and close. Never resolves for a caller without a token.
pub async fn token_gone(lab: &Lab, who: &Principal) {
    let Some(id) = who.token_id.clone() else {
        return std::future::pending().await;
    };
    let mut revoked = lab.tokens.revocations();
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            changed = revoked.changed() => if changed.is_err() {
                return std::future::pending().await;
            },
            _ = tick.tick() => {}
        }
        if !lab.tokens.is_live(&id) {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_served_route_has_its_rule() {
        use Need::*;
        let expect = |m: &str, p: &str| -> Need {
            match (m, p) {
                (_, "/healthz") | ("GET", "/api/v1/openapi.json") => Public,
                ("GET", "/api/v1/sessions/{id}/stream")
                | ("GET", "/api/v1/studies/{id}/events")
                | ("GET", "/api/v1/sites/{node}/sessions/{id}/stream")
                | ("GET", "/foxglove") => Stream,
                (_, p) if p.starts_with("/api/v1/tokens") => {
                    Role(pendulab_protocol::access::Role::Admin)
                }
                ("GET", _) => Read,
                ("POST", "/api/v1/analysis") => Read,
                ("POST", "/api/v1/sessions")
                | ("POST", "/api/v1/runs/simulate")
                | ("POST", "/api/v1/runs/import")
                | ("POST", "/api/v1/studies")
                | ("POST", "/api/v1/studies/{id}/cancel")
                | ("POST", "/api/v1/runs/{id}/identify")
                | ("POST", "/api/v1/identify/{id}/cancel") => {
                    Role(pendulab_protocol::access::Role::Operator)
                }
                (_, p) if p.starts_with("/api/v1/sessions/{id}") => Session(Act::Drive),
                (_, p) if p.starts_with("/api/v1/devices/{id}/lease") => {
                    Role(pendulab_protocol::access::Role::Operator)
                }
                _ => Role(pendulab_protocol::access::Role::Admin),
            }
        };
        for (m, p) in super::super::served_routes() {
            let method = Method::from_bytes(m.as_bytes()).expect("method");
            assert_eq!(need(&method, &p), expect(&m, &p), "{m} {p}");
        }
        // Closed by default.
        assert_eq!(
            need(&Method::POST, "/api/v1/new-thing"),
            Role(pendulab_protocol::access::Role::Admin)
        );
        assert_eq!(need(&Method::GET, "/"), Public);
    }

    #[test]
    fn stream_places_are_bounded_per_token_per_session_and_in_all() {
        let auth = Arc::new(Auth::new(AuthOptions {
            max_streams: 3,
            max_streams_per_session: 2,
            max_streams_total: 4,
            ..AuthOptions::default()
        }));
        let who = |name: &str, role| Principal {
            name: name.into(),
            role,
            token_id: Some(name.into()),
        };
        let (ann, bob, root) = (
            who("ann", pendulab_protocol::access::Role::Operator),
            who("bob", pendulab_protocol::access::Role::Observer),
            who("root", pendulab_protocol::access::Role::Admin),
        );
        let a1 = auth.open_stream(&ann, Some("s1")).unwrap();
        let _a2 = auth.open_stream(&bob, Some("s1")).unwrap();
        // The session is full, for an admin too: the limit bounds memory, not people.
        let e = auth
            .open_stream(&root, Some("s1"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("session s1 has 2 open streams"), "{e}");
        let _a3 = auth.open_stream(&ann, Some("s2")).unwrap();
        let _a4 = auth.open_stream(&ann, None).unwrap();
        let e = auth
            .open_stream(&ann, Some("s3"))
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("the server has 4 open streams"), "{e}");
        drop(a1);
        let again = auth.open_stream(&ann, Some("s3"));
        assert!(again.is_ok(), "a place given back is free again");
        assert_eq!(auth.open_streams(), 4);
        let s = auth.streams.lock().unwrap();
        assert_eq!(s.by_session.get("s1"), Some(&1));
    }

    #[test]
    fn origins_are_the_servers_own_or_listed() {
        let auth = Auth::new(AuthOptions {
            allowed_origins: vec!["http://dash.lab:3000".into()],
            ..AuthOptions::default()
        });
        assert!(auth.origin_allowed("http://127.0.0.1:8080", Some("127.0.0.1:8080")));
        assert!(auth.origin_allowed("http://dash.lab:3000", Some("127.0.0.1:8080")));
        assert!(!auth.origin_allowed("http://evil.example", Some("127.0.0.1:8080")));
        assert!(!auth.origin_allowed("null", Some("127.0.0.1:8080")));
        assert!(!auth.origin_allowed("http://127.0.0.1:8080.evil", Some("127.0.0.1:8080")));
    }

    #[test]
    fn bearer_headers_are_parsed_strictly() {
        let mut h = HeaderMap::new();
        assert!(matches!(bearer(&h), Ok(None)));
        h.insert(header::AUTHORIZATION, "Bearer plb_x".parse().expect("hv"));
        assert_eq!(bearer(&h).ok().flatten(), Some("plb_x"));
        h.insert(header::AUTHORIZATION, "Basic abc".parse().expect("hv"));
        assert!(bearer(&h).is_err());
    }
}
