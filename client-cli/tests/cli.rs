//! End-to-end tests of the `pendulab` binary: real processes, real files, real numbers.

// A test binary: a failed unwrap is a failed test, with its message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use serde_json::Value;

/// `pendulab emulate-device` against the lab's device link.
#[path = "cli/device.rs"]
mod device;

/// `pendulab benchmark realaigym`.
#[path = "cli/benchmark.rs"]
mod benchmark;

fn pendulab(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_pendulab"))
        .args(args)
        .output()
        .expect("run pendulab")
}

fn stdout_json(out: &Output) -> Value {
    assert!(
        out.status.success(),
        "stderr: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout.clone()).expect("utf-8");
    assert_eq!(
        text.trim_end().lines().count(),
        1,
        "one JSON object on one line: {text}"
    );
    serde_json::from_str(&text).expect("stdout is JSON")
}

/// A fresh, empty directory for one test.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("pendulab-cli-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch dir");
    d
}

fn entries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .expect("read dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect()
}

fn numbers(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

#[test]
fn analyze_json_is_one_complete_document_with_the_physics_right() {
    let a = stdout_json(&pendulab(&["analyze", "--preset", "table1", "--json"]));
    assert_eq!(numbers(&a["K"]).len(), 4);
    assert_eq!(a["controllability_rank"], 4);
    assert_eq!(a["observability_rank"], 4);
    for key in ["F", "Phi"] {
        let m = a[key].as_array().unwrap();
        assert_eq!(m.len(), 4, "{key}");
        assert!(m.iter().all(|r| numbers(r).len() == 4), "{key}");
    }
    assert_eq!(a["G"].as_array().unwrap().len(), 4);
    assert_eq!(a["Gamma"].as_array().unwrap().len(), 4);
    let l = a["kalman_gain"].as_array().unwrap();
    assert!(l.len() == 4 && l.iter().all(|r| numbers(r).len() == 2));
    // The designed loop is stable: every pole inside the unit circle.
    let poles = a["closed_loop_poles"].as_array().unwrap();
    assert_eq!(poles.len(), 4);
    for p in poles {
        let z = numbers(p);
        assert!(z[0].hypot(z[1]) < 1.0, "{z:?}");
    }
    // Table 1 (m1 = 0.3, m2 = 0.5, l1 = 0.3): u0 = (m1/2 + m2) g l1 cos θ1 at θ1 = π/4.
    let u0 = a["u0"].as_f64().unwrap();
    assert!(
        (u0 - 0.65 * 9.81 * 0.3 * FRAC_PI_4.cos()).abs() < 1e-9,
        "{u0}"
    );
    // The first row of F is [0 1 0 0]: dθ1/dt = ω1.
    assert_eq!(numbers(&a["F"][0]), [0.0, 1.0, 0.0, 0.0]);
}

#[test]
fn analyze_follows_theta1_set_and_controller() {
    // Link 1 straight up needs no holding torque; beyond it the torque changes sign.
    let up = stdout_json(&pendulab(&[
        "analyze",
        "--theta1",
        &FRAC_PI_2.to_string(),
        "--json",
    ]));
    assert!(up["u0"].as_f64().unwrap().abs() < 1e-12);
    let past = stdout_json(&pendulab(&[
        "analyze",
        "--theta1",
        "2.356194490192345",
        "--json",
    ]));
    assert!(past["u0"].as_f64().unwrap() < 0.0);
    let neg = stdout_json(&pendulab(&["analyze", "--theta1", "-0.5", "--json"]));
    assert_eq!(neg["theta1"], -0.5);
    // u0 is linear in g.
    let base = stdout_json(&pendulab(&["analyze", "--json"]))["u0"]
        .as_f64()
        .unwrap();
    let moon = stdout_json(&pendulab(&["analyze", "--set", "g=1.62", "--json"]))["u0"]
        .as_f64()
        .unwrap();
    assert!((moon / base - 1.62 / 9.81).abs() < 1e-12);
    // Pole placement puts the poles where asked: s-plane values with negative real parts.
    let place = stdout_json(&pendulab(&["analyze", "--controller", "place", "--json"]));
    assert_eq!(place["controller"], "pole_placement");
    for p in place["closed_loop_poles_s"].as_array().unwrap() {
        assert!(numbers(p)[0] < 0.0);
    }
    let lqr = stdout_json(&pendulab(&[
        "analyze",
        "--preset",
        "figure6",
        "--controller",
        "lqr",
        "--json",
    ]));
    let lqg = stdout_json(&pendulab(&["analyze", "--preset", "figure6", "--json"]));
    assert_eq!(lqr["K"], lqg["K"], "lqr and lqg share the preset's weights");
}

#[test]
fn analyze_table_is_readable_with_units() {
    let out = pendulab(&["analyze", "--preset", "figure6"]);
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for needle in [
        "u0 (equilibrium torque)",
        "N·m",
        "Φ = e^(F·Ts)",
        "K[θ2]",
        "Re s (1/s)",
        "rank 4 of 4",
        "Kalman gain",
    ] {
        assert!(text.contains(needle), "missing {needle:?} in\n{text}");
    }
}

/// PNG signature, IHDR size, and a final IEND chunk.
fn png_size(bytes: &[u8]) -> (u32, u32) {
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "PNG signature");
    assert_eq!(&bytes[12..16], b"IHDR");
    let be = |b: &[u8]| u32::from_be_bytes([b[0], b[1], b[2], b[3]]);
    assert_eq!(
        &bytes[bytes.len() - 8..bytes.len() - 4],
        b"IEND",
        "complete file"
    );
    (be(&bytes[16..20]), be(&bytes[20..24]))
}

#[test]
fn simulate_figure6_reaches_the_target_and_writes_consistent_csv_and_png() {
    let dir = scratch("figure6");
    let csv = dir.join("run.csv");
    let png = dir.join("run.png");
    let out = pendulab(&[
        "simulate",
        "--preset",
        "figure6",
        "--controller",
        "lqg",
        "--csv",
        csv.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
        "--json",
    ]);
    let s = stdout_json(&out);
    assert_eq!(s["diverged"], false, "{s}");
    let final_state = numbers(&s["final_state"]);
    assert!(
        (final_state[0] - 3.0 * FRAC_PI_4).abs() < PI / 180.0,
        "{final_state:?}"
    );
    assert!(
        (final_state[2] - FRAC_PI_2).abs() < PI / 180.0,
        "{final_state:?}"
    );
    let steps = s["steps"].as_u64().unwrap();
    assert_eq!(steps, 25_000);

    let text = std::fs::read_to_string(&csv).unwrap();
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        header,
        [
            "k",
            "t",
            "theta1",
            "omega1",
            "theta2",
            "omega2",
            "theta1_hat",
            "omega1_hat",
            "theta2_hat",
            "omega2_hat",
            "y1",
            "y2",
            "r_theta1",
            "r_omega1",
            "r_theta2",
            "r_omega2",
            "u"
        ]
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse().expect("number")).collect())
        .collect();
    assert_eq!(rows.len() as u64, steps);
    assert!(rows.iter().all(|r| r.len() == header.len()));
    assert!(rows.iter().enumerate().all(|(i, r)| r[0] == i as f64));
    let max_u = rows.iter().map(|r| r[16].abs()).fold(0.0, f64::max);
    assert_eq!(
        max_u,
        s["max_abs_u"].as_f64().unwrap(),
        "CSV and summary agree exactly"
    );
    // The reference walks from near π/4 to 3π/4 and the EKF tracks the noisy angles.
    assert!((rows.last().unwrap()[12] - 3.0 * FRAC_PI_4).abs() < 1e-12);
    let worst_estimate = rows.iter().map(|r| (r[6] - r[2]).abs()).fold(0.0, f64::max);
    assert!(
        worst_estimate < 0.05,
        "θ1 estimate error {worst_estimate} rad"
    );

    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(png_size(&bytes), (1200, 1100));
    assert!(
        bytes.len() > 20_000,
        "a drawn picture, not a blank one: {} bytes",
        bytes.len()
    );
    let mut names = entries(&dir);
    names.sort();
    assert_eq!(
        names,
        ["run.csv", "run.png"],
        "no temporary files left behind"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn simulate_lqr_and_place_short_runs_and_readable_summary() {
    for controller in ["lqr", "place"] {
        let s = stdout_json(&pendulab(&[
            "simulate",
            "--preset",
            "table1",
            "--controller",
            controller,
            "--duration",
            "3",
            "--json",
        ]));
        assert_eq!(s["diverged"], false, "{controller}: {s}");
        assert_eq!(s["steps"], 3000);
        // Three stages of the stair: θ1 has moved up from π/4.
        assert!(
            numbers(&s["final_state"])[0] > FRAC_PI_4 + 0.05,
            "{controller}: {s}"
        );
    }
    let out = pendulab(&[
        "simulate",
        "--controller",
        "place",
        "--estimator",
        "ekf",
        "--duration",
        "1",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8(out.stdout).unwrap();
    assert!(
        text.contains("pole placement (EKF estimate)") && text.contains("max |u|"),
        "{text}"
    );
}

#[test]
fn the_seed_matters_and_repeats() {
    let run = |seed: &str| {
        stdout_json(&pendulab(&[
            "simulate",
            "--duration",
            "0.5",
            "--seed",
            seed,
            "--json",
        ]))["max_abs_u"]
            .as_f64()
            .unwrap()
    };
    assert_eq!(run("3"), run("3"));
    assert_ne!(run("3"), run("4"));
}

/// Runs with outputs pointed into a scratch dir and checks it failed with `code`, said
/// `needle` on stderr, and wrote nothing.
fn fails_cleanly(name: &str, extra: &[&str], code: i32, needle: &str) {
    let dir = scratch(name);
    let csv = dir.join("out.csv");
    let png = dir.join("out.png");
    let mut args = vec![
        "simulate",
        "--csv",
        csv.to_str().unwrap(),
        "--plot",
        png.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = pendulab(&args);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(code), "{name}: {stderr}");
    assert!(
        stderr.contains(needle),
        "{name}: {needle:?} not in {stderr}"
    );
    assert!(
        out.stdout.is_empty(),
        "{name}: {}",
        String::from_utf8_lossy(&out.stdout)
    );
    assert!(
        entries(&dir).is_empty(),
        "{name}: wrote {:?}",
        entries(&dir)
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn set_takes_the_servers_paths_and_the_short_names_alike() {
    let by_path = pendulab(&[
        "simulate",
        "--set",
        "params.m2=0.4",
        "--set",
        "loop.u_max=1.2",
        "--duration",
        "2",
        "--json",
    ]);
    let by_name = pendulab(&[
        "simulate",
        "--set",
        "m2=0.4",
        "--set",
        "u_max=1.2",
        "--duration",
        "2",
        "--json",
    ]);
    assert!(
        by_path.status.success(),
        "{}",
        String::from_utf8_lossy(&by_path.stderr)
    );
    assert_eq!(by_path.stdout, by_name.stdout);
    let nominal = pendulab(&["simulate", "--duration", "2", "--json"]);
    assert_ne!(
        by_path.stdout, nominal.stdout,
        "the settings changed the run"
    );
    let summary = stdout_json(&by_path);
    assert!(summary["max_abs_u"].as_f64().unwrap() <= 1.2, "{summary}");
}

#[test]
fn bad_input_names_the_field_and_writes_nothing() {
    fails_cleanly(
        "unknown-name",
        &["--set", "mass=1"],
        2,
        "--set mass: the document has no member 'mass'",
    );
    fails_cleanly(
        "negative-mass",
        &["--set", "m1=-1"],
        2,
        "params.m1: must satisfy 0 < value",
    );
    fails_cleanly(
        "not-a-number",
        &["--set", "m1=heavy"],
        2,
        "params.m1: invalid type: string \"heavy\"",
    );
    fails_cleanly("no-equals", &["--set", "m1"], 2, "PATH=VALUE");
    fails_cleanly(
        "nan",
        &["--set", "l1=nan"],
        2,
        "params.l1: invalid type: string \"nan\"",
    );
    fails_cleanly(
        "preset",
        &["--preset", "table9"],
        2,
        "unknown preset 'table9' (known: table1, figure6)",
    );
    fails_cleanly(
        "rho-place",
        &["--controller", "place", "--set", "rho=2"],
        2,
        "rho",
    );
    fails_cleanly(
        "lqr-ekf",
        &["--controller", "lqr", "--estimator", "ekf"],
        2,
        "--controller lqg",
    );
    fails_cleanly("duration", &["--duration", "-1"], 2, "maneuver.duration_s");
    // Every broken rule is listed, not just the first.
    let out = pendulab(&[
        "analyze", "--set", "m1=-1", "--set", "ts=1", "--set", "l2=0",
    ]);
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    for field in ["params.m1:", "params.l2:", "loop.ts:"] {
        assert!(stderr.contains(field), "{field} not in {stderr}");
    }
}

#[test]
fn unwritable_outputs_fail_before_the_run_and_leave_nothing() {
    let dir = scratch("unwritable");
    let png = dir.join("plot.png");
    let out = pendulab(&[
        "simulate",
        "--plot",
        png.to_str().unwrap(),
        "--csv",
        dir.join("missing/run.csv").to_str().unwrap(),
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot write"));
    assert!(entries(&dir).is_empty(), "{:?}", entries(&dir));
    // A plot that is not a PNG is refused as usage.
    let out = pendulab(&["simulate", "--plot", dir.join("plot.jpg").to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    assert!(entries(&dir).is_empty());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_diverged_run_exits_1_with_its_summary_still_printed() {
    // Table 1 with link 2 this light cannot be held by the scheduled LQG.
    let out = pendulab(&["simulate", "--set", "m2=0.05", "--json"]);
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("the run failed: "), "{stderr}");
    let summary: Value = serde_json::from_slice(&out.stdout).expect("the summary, as JSON");
    assert_eq!(summary["diverged"], true, "{summary}");
    let ok = pendulab(&["simulate", "--duration", "1", "--json"]);
    assert_eq!(ok.status.code(), Some(0));
}

#[test]
fn a_reader_that_stops_early_is_no_error() {
    // `true` exits at once; the CLI writes after it has, into a pipe nobody reads.
    let out = Command::new("bash")
        .arg("-c")
        .arg(format!(
            "set -o pipefail; (sleep 0.5; exec '{}' analyze) | true",
            env!("CARGO_BIN_EXE_pendulab")
        ))
        .output()
        .expect("run bash");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("Broken pipe"), "{stderr}");
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_eq!(out.status.code(), Some(0), "{stderr}");
}

#[test]
fn an_unreachable_server_is_named_with_the_cause() {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    // The listener is gone: nothing accepts on that port now.
    let url = format!("http://127.0.0.1:{port}");
    let out = pendulab(&["--server", &url, "--token", "plb_x", "session", "list"]);
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains(&format!("cannot reach the server at {url}"))
            && stderr.to_lowercase().contains("connection refused"),
        "{stderr}"
    );
}

#[test]
fn plant_paths_change_the_truth_and_leave_the_design() {
    let nominal = stdout_json(&pendulab(&["simulate", "--duration", "2", "--json"]));
    // The truth starts as a copy of the design: a plant equal to it changes nothing.
    let m2 = pendulab_protocol::presets::table1().params.m2;
    let twin = stdout_json(&pendulab(&[
        "simulate",
        "--duration",
        "2",
        "--set",
        &format!("plant.m2={m2}"),
        "--json",
    ]));
    assert_eq!(twin, nominal);
    // Lighter than designed for: the design's balance fails, and the run says so.
    let lighter = pendulab(&[
        "simulate",
        "--duration",
        "2",
        "--set",
        "plant.m2=0.3",
        "--json",
    ]);
    assert_eq!(lighter.status.code(), Some(1));
    let summary: Value = serde_json::from_slice(&lighter.stdout).expect("the summary");
    assert_eq!(summary["diverged"], true, "{summary}");
    let bad = pendulab(&["simulate", "--set", "plant.mass=1"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("mass"));
}
