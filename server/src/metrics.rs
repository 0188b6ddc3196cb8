//! `/metrics` in the Prometheus text format, and the HTTP request counter behind it.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;

use crate::api::AppState;

/// Counters kept outside the sessions.
#[derive(Default)]
pub struct Metrics {
    /// Requests by (route template, method, status).
    http: Mutex<BTreeMap<(String, String, u16), u64>>,
    /// Batch runs completed.
    pub batch_runs: AtomicU64,
    /// Batch steps simulated.
    pub batch_steps: AtomicU64,
}

impl Metrics {
    fn count(&self, route: String, method: String, status: u16) {
        if let Ok(mut m) = self.http.lock() {
            *m.entry((route, method, status)).or_insert(0) += 1;
        }
    }
}

/// Middleware counting every request by its route template (not its path: ids would
/// grow the label set without bound).
pub async fn layer(State(state): State<AppState>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "unmatched".to_string());
    let method = req.method().as_str().to_string();
    let resp = next.run(req).await;
    state.metrics.count(route, method, resp.status().as_u16());
    resp
}

fn escape(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// The exposition text.
pub fn render(state: &AppState) -> String {
    let mut o = String::new();
    let node = escape(&state.node);
    let _ = writeln!(
        o,
        "# HELP pendulab_sessions Sessions by state.\n# TYPE pendulab_sessions gauge"
    );
    for (st, n) in state.sessions.by_state() {
        let _ = writeln!(
            o,
            "pendulab_sessions{{node=\"{node}\",state=\"{}\"}} {n}",
            st.as_str()
        );
    }
    let t = state.sessions.totals();
    let series = [
        (
            "pendulab_rt_steps_total",
            "Real-time control periods executed.",
            t.steps,
        ),
        (
            "pendulab_rt_deadline_misses_total",
            "Real-time deadline misses.",
            t.misses,
        ),
        (
            "pendulab_telemetry_drops_total",
            "Frames dropped for telemetry consumers.",
            t.drops,
        ),
        (
            "pendulab_batch_runs_total",
            "Batch runs completed.",
            state.metrics.batch_runs.load(Ordering::Relaxed),
        ),
        (
            "pendulab_batch_steps_total",
            "Batch control periods simulated.",
            state.metrics.batch_steps.load(Ordering::Relaxed),
        ),
    ];
    for (name, help, v) in series {
        let _ = writeln!(
            o,
            "# HELP {name} {help}\n# TYPE {name} counter\n{name}{{node=\"{node}\"}} {v}"
        );
    }
    let _ = writeln!(
        o,
        "# HELP pendulab_http_requests_total HTTP requests by route and status.\n# TYPE pendulab_http_requests_total counter"
    );
    if let Ok(m) = state.metrics.http.lock() {
        for ((route, method, status), n) in m.iter() {
            let _ = writeln!(
                o,
                "pendulab_http_requests_total{{route=\"{}\",method=\"{method}\",status=\"{status}\"}} {n}",
                escape(route)
            );
        }
    }
    o
}
