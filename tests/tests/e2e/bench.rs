//! The benchmark harness runs end to end and writes a sane report: a smoke test of its
//! plumbing (server start, REST, `/proc`, the JSON), never of its timing figures.

use std::process::Command;

use pendulab_test_support::{bench_binary, server_binary, TempDir, Value};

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

/// Runs `pendulab-bench <args> --out <out>` against the real server and reads its report.
fn run_bench(args: &[&str], out: &std::path::Path) -> Value {
    let st = Command::new(bench_binary().unwrap())
        .args(args)
        .arg("--server-bin")
        .arg(server_binary().unwrap())
        .arg("--out")
        .arg(out)
        .status()
        .unwrap();
    assert!(st.success(), "pendulab-bench {args:?}: {st}");
    serde_json::from_slice(&std::fs::read(out).unwrap()).unwrap()
}

#[test]
fn bench_sessions_and_core_write_a_report() {
    let _s = serial();
    let dir = TempDir::new("bench").unwrap();
    let out = dir.path().join("sessions.json");
    let report = run_bench(&["--runs", "1", "--seconds", "1", "sessions", "2"], &out);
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
    let report = run_bench(&["--runs", "1", "core", "--per", "0.05"], &out);
    // core runs no empty loop: whether it got FIFO is not known, not false.
    assert!(report["machine"]["fifo_granted"].is_null(), "{report:#}");
    for metric in ["lqg_ratio", "dare_ratio", "linearize_zoh_ratio"] {
        let r = figure(&report, "core", metric)["median"].as_f64().unwrap();
        assert!(r.is_finite() && r > 0.0, "{metric} {r}");
    }
}

/// `fanout` with a few clients in their own processes, placed off the shard's CPU: every
/// client reads every sample through the lean reader, and the CPU figures are there.
#[test]
fn bench_fanout_clients_get_every_sample_and_the_cpu_is_counted() {
    let _s = serial();
    let dir = TempDir::new("bench-fanout").unwrap();
    let out = dir.path().join("fanout.json");
    // The default placement: clients off the CPUs the server pinned its shard to.
    let args = ["--runs", "1", "--seconds", "2", "fanout", "3"];
    let report = run_bench(&args, &out);
    let s = "fanout N=3";
    for metric in ["ws_clients_complete", "zenoh_clients_complete"] {
        let n = figure(&report, s, metric)["median"].as_f64().unwrap();
        assert_eq!(n, 3.0, "{metric}: {report:#}");
    }
    let all_cores = 100.0 * report["machine"]["cores"].as_f64().unwrap() * 1.05;
    for metric in [
        "loaded_server_cpu_pct",
        "loaded_ws_clients_cpu_pct",
        "loaded_zenoh_clients_cpu_pct",
        "loaded_guest_busy_pct",
    ] {
        let v = figure(&report, s, metric)["median"].as_f64().unwrap();
        assert!(v >= 0.0 && v <= all_cores, "{metric} {v}");
    }
    // The shard alone runs ~15 % of a core: 2 s of it cannot read as nothing.
    let detail = &report["detail"][s][0];
    let cpus = |k: &str| -> Vec<u64> {
        detail[k]
            .as_array()
            .unwrap_or_else(|| panic!("{k}: {detail:#}"))
            .iter()
            .map(|c| c.as_u64().unwrap())
            .collect()
    };
    let (shard, clients) = (cpus("shard_cpus"), cpus("client_cpus"));
    assert!(clients.iter().all(|c| !shard.contains(c)), "{detail:#}");
    assert_eq!(shard.is_empty(), clients.is_empty(), "{detail:#}");
    assert!(
        detail["loaded_cpu_by_thread_pct"]["pendulab-rt"]
            .as_f64()
            .unwrap()
            > 0.0,
        "{detail:#}"
    );
}
