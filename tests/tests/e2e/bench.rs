//! The benchmark harness runs end to end and writes a sane report: a smoke test of its
//! plumbing (server start, REST, `/proc`, the JSON), never of its timing figures.

use std::process::Command;

use pendulab_tests::{bench_binary, server_binary, TempDir, Value};

use crate::serial;

fn figure<'a>(report: &'a Value, scenario: &str, metric: &str) -> &'a Value {
    report["figures"]
        .as_array()
        .and_then(|f| {
            f.iter()
                .find(|f| f["scenario"] == scenario && f["metric"] == metric)
        })
        .unwrap_or_else(|| panic!("no {scenario} {metric} in {report:#}"))
}

#[test]
fn bench_sessions_and_core_write_a_report() {
    let _s = serial();
    let dir = TempDir::new("bench").unwrap();
    let out = dir.path().join("sessions.json");
    let st = Command::new(bench_binary().unwrap())
        .args(["--runs", "1", "--seconds", "1", "--server-bin"])
        .arg(server_binary().unwrap())
        .arg("--out")
        .arg(&out)
        .args(["sessions", "2"])
        .status()
        .unwrap();
    assert!(st.success(), "pendulab-bench sessions 2: {st}");
    let report: Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let m = &report["machine"];
    assert!(m["cores"].as_u64().unwrap() >= 1, "{m}");
    assert!(!m["kernel"].as_str().unwrap().is_empty(), "{m}");
    assert!(m["fifo_granted"].is_boolean(), "{m}");
    assert!(m["server_rt"]["policy"].is_string(), "{m}");
    let steps = figure(&report, "sessions N=2", "steps_per_s")["median"]
        .as_f64()
        .unwrap();
    // Two 1 kHz sessions: about 2000 steps/s unless the loop is badly broken.
    assert!((1000.0..3000.0).contains(&steps), "{steps}");
    let miss = figure(&report, "sessions N=2", "miss_pct")["median"]
        .as_f64()
        .unwrap();
    assert!((0.0..=100.0).contains(&miss), "{miss}");
    assert!(figure(&report, "sessions N=2", "excess_pp")["ok"].is_boolean());
    // The host's steal beside the misses: a count of ms, never negative.
    for metric in ["host_steal_ms", "baseline_host_steal_ms"] {
        let steal = figure(&report, "sessions N=2", metric)["median"]
            .as_f64()
            .unwrap();
        assert!(steal >= 0.0 && steal.is_finite(), "{metric} {steal}");
    }
    assert!(
        figure(&report, "sessions N=2", "period_p50_us")["median"]
            .as_f64()
            .unwrap()
            > 0.0
    );

    let out = dir.path().join("core.json");
    let st = Command::new(bench_binary().unwrap())
        .args(["--runs", "1", "--out"])
        .arg(&out)
        .args(["core", "--per", "0.05"])
        .status()
        .unwrap();
    assert!(st.success(), "pendulab-bench core: {st}");
    let report: Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    // core runs no empty loop: whether it got FIFO is not known, not false.
    assert!(report["machine"]["fifo_granted"].is_null(), "{report:#}");
    for metric in ["lqg_ratio", "dare_ratio", "linearize_zoh_ratio"] {
        let r = figure(&report, "core", metric)["median"].as_f64().unwrap();
        assert!(r.is_finite() && r > 0.0, "{metric} {r}");
    }
}
