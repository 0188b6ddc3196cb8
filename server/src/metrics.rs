//! `/metrics` in the Prometheus text format, and the HTTP request counter behind it.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;

use crate::api::AppState;
use pendulab_protocol::external::ExternalStats;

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
    render_external(&mut o, state);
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

/// A counter series: name, help, and how to read it.
type Counter = (&'static str, &'static str, fn(&ExternalStats) -> u64);

/// external: per-session counters and round-trip quantiles of external controllers.
fn render_external(o: &mut String, state: &AppState) {
    let stats = state.sessions.external_stats();
    if stats.is_empty() {
        return;
    }
    let node = escape(&state.node);
    let counters: [Counter; 5] = [
        (
            "pendulab_external_commands_total",
            "External torques applied in time.",
            |s| s.commands,
        ),
        (
            "pendulab_external_fallbacks_total",
            "Periods whose external torque was late or missing (fallback applied).",
            |s| s.fallbacks,
        ),
        (
            "pendulab_external_late_commands_total",
            "External torques that arrived after their deadline.",
            |s| s.late_commands,
        ),
        (
            "pendulab_external_stale_commands_total",
            "External torques for another step than the current one.",
            |s| s.stale_commands,
        ),
        (
            "pendulab_external_observation_drops_total",
            "Observations an external controller's queue lost.",
            |s| s.observation_drops,
        ),
    ];
    for (name, help, get) in counters {
        let _ = writeln!(o, "# HELP {name} {help}\n# TYPE {name} counter");
        for (id, s) in &stats {
            let _ = writeln!(
                o,
                "{name}{{node=\"{node}\",session=\"{}\"}} {}",
                escape(id),
                get(s)
            );
        }
    }
    let name = "pendulab_external_rtt_us";
    let _ = writeln!(
        o,
        "# HELP {name} External controller round trip, observation published to torque received (µs).\n# TYPE {name} gauge"
    );
    for (id, s) in &stats {
        for (q, v) in [
            ("0.5", s.rtt_us.p50),
            ("0.99", s.rtt_us.p99),
            ("1", s.rtt_us.max),
        ] {
            let _ = writeln!(
                o,
                "{name}{{node=\"{node}\",session=\"{}\",quantile=\"{q}\"}} {v}",
                escape(id)
            );
        }
    }
}
