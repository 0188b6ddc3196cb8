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
use pendulab_protocol::rig::DeviceInfo;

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
    render_rt(&mut o, lab, &node);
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
    render_residual(&mut o, lab, &node);
    render_devices(&mut o, lab, &node);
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

/// What the OS granted the real-time loop at start, as gauges.
fn render_rt(o: &mut String, lab: &Lab, node: &str) {
    let rt = lab.rt_status();
    let fifo = rt.policy == pendulab_protocol::health::RtPolicy::Fifo;
    for (name, help, v) in [
        (
            "pendulab_rt_fifo",
            "1 when every real-time shard runs under SCHED_FIFO.",
            u64::from(fifo),
        ),
        (
            "pendulab_rt_priority",
            "SCHED_FIFO priority of the shards (0: normal scheduling).",
            u64::from(rt.priority),
        ),
        (
            "pendulab_rt_mlockall",
            "1 when the process's memory is locked (mlockall).",
            u64::from(rt.mlockall),
        ),
        (
            "pendulab_rt_shards",
            "Real-time shard threads.",
            rt.shards as u64,
        ),
        (
            "pendulab_rt_pinned",
            "1 when the shards are pinned to their own CPUs.",
            u64::from(!rt.shard_cpus.is_empty()),
        ),
    ] {
        let _ = writeln!(
            o,
            "# HELP {name} {help}\n# TYPE {name} gauge\n{name}{{node=\"{node}\"}} {v}"
        );
    }
}

/// A counter series: name, help, and how to read it.
type Counter = (&'static str, &'static str, fn(&ExternalStats) -> u64);

/// The live residual: per session and state component, its RMS over the last second.
fn render_residual(o: &mut String, lab: &Lab, node: &str) {
    let all = lab.sessions.residuals();
    if all.is_empty() {
        return;
    }
    let name = "pendulab_residual_rms";
    let _ = writeln!(
        o,
        "# HELP {name} RMS over the last 1000 periods of the design model's one-step-ahead prediction error, by state component (rad or rad/s).\n# TYPE {name} gauge"
    );
    for (id, rms) in &all {
        for (component, v) in ["theta1", "omega1", "theta2", "omega2"].iter().zip(rms) {
            let _ = writeln!(
                o,
                "{name}{{node=\"{node}\",session=\"{}\",component=\"{component}\"}} {v}",
                escape(id)
            );
        }
    }
}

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

/// The link states a device series may carry: a closed set.
pub const LINK_STATES: [&str; 5] = ["connecting", "up", "lost", "down", "closed"];

/// A device counter series: name, help, and how to read it.
type DeviceCounter = (&'static str, &'static str, fn(&DeviceInfo) -> u64);

/// Rigs: link state, traffic and error counters, last-seen age. Labels: the node and the
/// device id, which the server generates and `--max-devices` bounds (never a client's
/// text), and for the link a state from [`LINK_STATES`].
fn render_devices(o: &mut String, lab: &Lab, node: &str) {
    let (count, max) = lab.devices.count();
    let _ = writeln!(
        o,
        "# HELP pendulab_devices Registered devices.\n# TYPE pendulab_devices gauge\npendulab_devices{{node=\"{node}\"}} {count}\n# HELP pendulab_devices_max The device cap (--max-devices).\n# TYPE pendulab_devices_max gauge\npendulab_devices_max{{node=\"{node}\"}} {max}"
    );
    let Ok(devices) = lab.devices.list() else {
        return;
    };
    if devices.is_empty() {
        return;
    }
    let name = "pendulab_device_link";
    let _ = writeln!(
        o,
        "# HELP {name} The device link's state: 1 for the current one.\n# TYPE {name} gauge"
    );
    for d in &devices {
        for st in LINK_STATES {
            let v = u8::from(d.link == st);
            let _ = writeln!(
                o,
                "{name}{{node=\"{node}\",device=\"{}\",state=\"{st}\"}} {v}",
                escape(&d.id)
            );
        }
    }
    let counters: [DeviceCounter; 7] = [
        (
            "pendulab_device_measurements_total",
            "Measurements received from the device.",
            |d| d.stats.measurements_rx,
        ),
        (
            "pendulab_device_measurements_missed_total",
            "Measurements missing by their sequence numbers (lost on the way).",
            |d| d.stats.measurements_missed,
        ),
        (
            "pendulab_device_periods_held_total",
            "Control periods that found no new measurement (the previous one held).",
            |d| d.stats.measurements_held,
        ),
        (
            "pendulab_device_commands_total",
            "Torque commands sent to the device.",
            |d| d.stats.commands_tx,
        ),
        (
            "pendulab_device_crc_errors_total",
            "Frames from the device dropped for a bad CRC.",
            |d| d.stats.crc_errors,
        ),
        (
            "pendulab_device_decode_errors_total",
            "Frames from the device dropped for another decoding error.",
            |d| d.stats.decode_errors,
        ),
        (
            "pendulab_device_io_errors_total",
            "Transport errors that did not end the link.",
            |d| d.stats.io_errors,
        ),
    ];
    for (name, help, get) in counters {
        let _ = writeln!(o, "# HELP {name} {help}\n# TYPE {name} counter");
        for d in &devices {
            let _ = writeln!(
                o,
                "{name}{{node=\"{node}\",device=\"{}\"}} {}",
                escape(&d.id),
                get(d)
            );
        }
    }
    let name = "pendulab_device_last_seen_seconds";
    let _ = writeln!(
        o,
        "# HELP {name} Seconds since the device's latest frame (absent before the first).\n# TYPE {name} gauge"
    );
    for d in &devices {
        if let Some(ms) = d.last_seen_ms {
            let _ = writeln!(
                o,
                "{name}{{node=\"{node}\",device=\"{}\"}} {:.6}",
                escape(&d.id),
                ms / 1e3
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
