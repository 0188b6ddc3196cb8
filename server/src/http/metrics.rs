//! `/metrics` in the Prometheus text format, and the HTTP request counter behind it.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::sync::{Arc, Mutex};

use axum::extract::{MatchedPath, Request, State};
use axum::middleware::Next;
use axum::response::Response;

use axum::http::Method;
use pendulab_lab::Lab;
use pendulab_protocol::external::ExternalStats;

/// HTTP request counters. Every label is drawn from a closed set the server owns (route
/// templates, a fixed list of methods, the statuses it sends), never from what a client
/// sends, so the series cannot grow without bound.
#[derive(Default)]
pub struct Metrics {
    /// Requests by (route template, method, status).
    http: Mutex<BTreeMap<(String, &'static str, u16), u64>>,
}

impl Metrics {
    fn count(&self, route: String, method: &'static str, status: u16) {
        if let Ok(mut m) = self.http.lock() {
            *m.entry((route, method, status)).or_insert(0) += 1;
        }
    }
}

/// The method as a label: the standard methods by name, anything else `other`.
fn method_label(m: &Method) -> &'static str {
    const KNOWN: [(Method, &str); 9] = [
        (Method::GET, "GET"),
        (Method::POST, "POST"),
        (Method::PUT, "PUT"),
        (Method::PATCH, "PATCH"),
        (Method::DELETE, "DELETE"),
        (Method::HEAD, "HEAD"),
        (Method::OPTIONS, "OPTIONS"),
        (Method::CONNECT, "CONNECT"),
        (Method::TRACE, "TRACE"),
    ];
    KNOWN
        .iter()
        .find(|(k, _)| k == m)
        .map(|(_, name)| *name)
        .unwrap_or("other")
}

/// Middleware counting every request by its route template (not its path: ids would
/// grow the label set without bound).
pub async fn layer(State(metrics): State<Arc<Metrics>>, req: Request, next: Next) -> Response {
    let route = req
        .extensions()
        .get::<MatchedPath>()
        .map(|p| p.as_str().to_string())
        .unwrap_or_else(|| "unmatched".to_string());
    let method = method_label(req.method());
    let resp = next.run(req).await;
    metrics.count(route, method, resp.status().as_u16());
    resp
}

fn escape(s: &str) -> String {
    s.replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n")
}

/// The exposition text.
pub fn render(lab: &Lab, http: &Metrics, node: &str) -> String {
    let mut o = String::new();
    let node = escape(node);
    let _ = writeln!(
        o,
        "# HELP pendulab_sessions Sessions by state.\n# TYPE pendulab_sessions gauge"
    );
    for (st, n) in lab.sessions.by_state() {
        let _ = writeln!(
            o,
            "pendulab_sessions{{node=\"{node}\",state=\"{}\"}} {n}",
            st.as_str()
        );
    }
    let t = lab.sessions.totals();
    let (batch_runs, batch_steps) = lab.batch_totals();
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
            batch_runs,
        ),
        (
            "pendulab_batch_steps_total",
            "Batch control periods simulated.",
            batch_steps,
        ),
    ];
    for (name, help, v) in series {
        let _ = writeln!(
            o,
            "# HELP {name} {help}\n# TYPE {name} counter\n{name}{{node=\"{node}\"}} {v}"
        );
    }
    let owed = lab.recorder_backlog();
    let budget = lab.sessions.stream_budget();
    let (per_sub, total) = budget.limits();
    let gauges = [
        (
            "pendulab_recorder_owed_samples",
            "Samples handed to the recorder and not yet committed.",
            owed.samples(),
        ),
        (
            "pendulab_recorder_admit_samples",
            "Owed samples at which new runs are refused (503).",
            owed.admit,
        ),
        (
            "pendulab_recorder_ceiling_samples",
            "Owed samples at which running runs stop (recorder overloaded).",
            owed.max,
        ),
        (
            "pendulab_stream_queued_bytes",
            "Bytes queued for stream subscribers.",
            budget.queued() as u64,
        ),
        (
            "pendulab_stream_subscribers",
            "Stream subscribers (WebSocket, Foxglove and zenoh feeds).",
            budget.subscribers() as u64,
        ),
        (
            "pendulab_stream_share_bytes",
            "Bytes one stream subscriber may queue now.",
            budget.share() as u64,
        ),
        (
            "pendulab_stream_buffer_bytes",
            "Bytes one stream subscriber may queue at most.",
            per_sub as u64,
        ),
        (
            "pendulab_stream_budget_bytes",
            "Bytes all stream subscribers may queue together.",
            total as u64,
        ),
    ];
    for (name, help, v) in gauges {
        let _ = writeln!(
            o,
            "# HELP {name} {help}\n# TYPE {name} gauge\n{name}{{node=\"{node}\"}} {v}"
        );
    }
    let name = "pendulab_stream_dropped_total";
    let _ = writeln!(
        o,
        "# HELP {name} Stream messages dropped for subscribers over their byte share.\n# TYPE {name} counter\n{name}{{node=\"{node}\"}} {}",
        budget.dropped()
    );
    render_external(&mut o, lab, &node);
    let _ = writeln!(
        o,
        "# HELP pendulab_http_requests_total HTTP requests by route and status.\n# TYPE pendulab_http_requests_total counter"
    );
    if let Ok(m) = http.http.lock() {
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
fn render_external(o: &mut String, lab: &Lab, node: &str) {
    let stats = lab.sessions.external_stats();
    if stats.is_empty() {
        return;
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_client_cannot_add_a_method_label() {
        let m = Metrics::default();
        for i in 0..100 {
            let method = Method::from_bytes(format!("X{i}").as_bytes()).expect("a token");
            m.count("/healthz".into(), method_label(&method), 405);
        }
        m.count("/healthz".into(), method_label(&Method::GET), 200);
        let series = m.http.lock().expect("lock").len();
        assert_eq!(series, 2, "100 invented methods are one `other` series");
    }
}
