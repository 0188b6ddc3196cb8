//! System identification over REST on the real server: an excitation run recorded on a
//! plant apart from its design model is fitted back to that plant; a run that is still
//! recording is a 409, one that excites nothing a 422 naming the parameters, one the
//! envelope ended at once a 422 saying so, and the CLI fits an exported file offline to
//! the same numbers.

use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::serial;

/// The plant the run integrates: Table 1 with link 2 heavier, its centre of mass moved,
/// rotors and friction; the design (`params`) is plain Table 1. The import tests record
/// their file from the same run.
pub(crate) fn plant() -> Value {
    json!({"m1": 0.33, "m2": 0.56, "l1": 0.3, "l2": 0.3, "d1": 0.012, "d2": 0.008,
           "r1": 0.16, "r2": 0.17, "i_o1": 0.0098, "i_g2": 0.0041,
           "cf1": 0.08, "cf2": 0.05, "ir": 4e-5, "gr": 6.0})
}

/// base parameters of the plant above (docs/identification.md).
pub(crate) fn plant_base() -> [(&'static str, f64); 4] {
    let (m1, m2, l1, r1, r2, io1, ig2, ir, gr) =
        (0.33, 0.56, 0.3, 0.16, 0.17, 0.0098, 0.0041, 4e-5, 6.0f64);
    [
        (
            "M11",
            io1 + m2 * l1 * l1 + ir * (2.0 * gr * gr + 2.0 * gr + 1.0),
        ),
        ("M22", ig2 + m2 * r2 * r2 + ir * gr * gr),
        ("m2r2", m2 * r2),
        ("m1r1_m2l1", m1 * r1 + m2 * l1),
    ]
}

/// A 20 s run of the excitation controller's wide swing on [`plant`], as a configuration.
pub(crate) fn excitation_config() -> Value {
    // The speeds sweep from rest to large and back below upright energy. (The swing-up's
    // pumping at a torque too weak to catch spins both links whole turns at up to 30 rad/s,
    // where the ±25 ms windows' parallel filtering no longer holds and the fit is biased
    // past a physical model.)
    json!({
        "params": {"gr": 6.0},
        "plant": plant(),
        "controller": {"kind": "excitation", "signal": "swing", "amplitude_nm": 2.0,
                       "level": 0.9, "f_hi_hz": 6.0, "use_true_state": true},
        "sensor": {"noise_std_rad": [4.4e-4, 4.4e-4], "seed": 3},
        "maneuver": {"duration_s": 20.0}})
}

fn excitation_run(srv: &Server) -> String {
    let (st, sim) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({ "config": excitation_config() }),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{sim}");
    assert_eq!(sim["summary"]["steps"], 20_000, "{sim}");
    sim["run_id"].as_str().unwrap().to_string()
}

#[test]
fn a_recorded_run_is_identified_back_to_its_plant() {
    let _s = serial();
    let dir = TempDir::new("identify").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let run = excitation_run(&srv);
    let (st, job) = json_of(
        srv.post(
            &format!("/api/v1/runs/{run}/identify?wait=true"),
            &json!({}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{job}");
    assert_eq!(job["state"], "done", "{job}");
    let result = &job["result"];
    for (name, truth) in plant_base() {
        let b = result["base"]
            .as_array()
            .unwrap()
            .iter()
            .find(|b| b["name"] == name)
            .unwrap();
        let v = b["value"].as_f64().unwrap();
        eprintln!(
            "{name}: {v} vs {truth} ({:+.3} %), se {}",
            100.0 * (v - truth) / truth,
            b["std_err"]
        );
        assert_eq!(b["identified"], true, "{b}");
        assert!((v - truth).abs() < 0.02 * truth, "{name}: {v} vs {truth}");
    }
    // The block applies to a session's design model as it is.
    let params = result["params"].clone();
    let (st, s) = json_of(srv.post("/api/v1/sessions", &json!({})).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{s}");
    let sid = s["id"].as_str().unwrap();
    let put = srv
        .send(
            "PUT",
            &format!("/api/v1/sessions/{sid}/params"),
            "application/json",
            &params.to_string(),
        )
        .unwrap();
    assert!(put.status().is_success(), "{:?}", put.text());
    assert!(result["series"].as_array().unwrap().len() > 100);
    assert!(result["condition_number"].as_f64().unwrap() >= 1.0);

    // The job form: 202 with a Location, then readable.
    let resp = srv
        .post(
            &format!("/api/v1/runs/{run}/identify"),
            &json!({"half_window_s": 0.03}),
        )
        .unwrap();
    assert_eq!(resp.status(), StatusCode::ACCEPTED);
    let loc = resp.headers()["location"].to_str().unwrap().to_string();
    let done = wait_for(std::time::Duration::from_secs(20), || {
        let (_, j) = json_of(srv.get(&loc)?)?;
        Ok((j["state"] != "running").then_some(j))
    })
    .unwrap();
    assert_eq!(done["state"], "done", "{done}");
    assert_eq!(done["options"]["half_window_s"], 0.03);

    // Offline, the CLI fits the exported file to the same numbers.
    let csv = dir.path().join("run.csv");
    let export = srv.get(&format!("/api/v1/runs/{run}/samples")).unwrap();
    std::fs::write(&csv, export.text().unwrap()).unwrap();
    let png = dir.path().join("fit.png");
    let out = srv
        .cli()
        .unwrap()
        .args([
            "identify",
            csv.to_str().unwrap(),
            "--set",
            "gr=6",
            "--json",
            "--plot",
        ])
        .arg(&png)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let offline: Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(offline["base"], result["base"]);
    assert!(std::fs::metadata(&png).unwrap().len() > 10_000);
}

#[test]
fn unexcited_short_and_recording_runs_are_refused() {
    let _s = serial();
    let dir = TempDir::new("identify-bad").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    // Hanging under a torque far below the joints' friction: nothing moves. (An open loop
    // cannot hang: the envelope's θ2 limit about upright ends it at its first step.)
    let (st, sim) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({"config": {"controller": {"kind": "excitation", "amplitude_nm": 0.001},
                               "maneuver": {"duration_s": 3.0}}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{sim}");
    let rest = sim["run_id"].as_str().unwrap();
    let (st, p) = json_of(
        srv.post(
            &format!("/api/v1/runs/{rest}/identify?wait=true"),
            &json!({}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
    let fields: Vec<&str> = p["errors"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["field"].as_str().unwrap())
        .collect();
    assert!(fields.contains(&"identify.M11"), "{p}");
    // A run the envelope ended at once says so.
    let hanging = -std::f64::consts::FRAC_PI_2;
    let (_, sim) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({"config": {"controller": {"kind": "open_loop", "u": 0.0},
                               "maneuver": {"initial": [hanging, 0.0, hanging, 0.0],
                                            "duration_s": 3.0}}}),
        )
        .unwrap(),
    )
    .unwrap();
    let fell = sim["run_id"].as_str().unwrap();
    let (st, p) = json_of(
        srv.post(&format!("/api/v1/runs/{fell}/identify"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
    let why = p["errors"][0]["message"].as_str().unwrap();
    assert!(why.contains("theta2 left the safety envelope"), "{p}");
    // A bad excitation names its field.
    let (st, p) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({"config": {"controller": {"kind": "excitation", "f_lo_hz": 2.0, "f_hi_hz": 1.0}}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
    assert_eq!(p["errors"][0]["field"], "config.controller.f_hi_hz", "{p}");

    // Too short: refused before a job starts, naming the run.
    let (_, sim) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({"config": {"maneuver": {"duration_s": 0.5}}}),
        )
        .unwrap(),
    )
    .unwrap();
    let short = sim["run_id"].as_str().unwrap();
    let (st, p) = json_of(
        srv.post(&format!("/api/v1/runs/{short}/identify"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
    assert_eq!(p["errors"][0]["field"], "run", "{p}");
    // Options out of range name their field.
    let (st, p) = json_of(
        srv.post(
            &format!("/api/v1/runs/{short}/identify"),
            &json!({"half_window_s": 9}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
    assert_eq!(p["errors"][0]["field"], "half_window_s", "{p}");

    // Still recording: a real-time session's run.
    let (_, s) = json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"maneuver": {"duration_s": 30.0}}),
        )
        .unwrap(),
    )
    .unwrap();
    let sid = s["id"].as_str().unwrap().to_string();
    let (st, started) = json_of(
        srv.post(&format!("/api/v1/sessions/{sid}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert!(st.is_success(), "{started}");
    let run = wait_for(std::time::Duration::from_secs(10), || {
        let (_, v) = json_of(srv.get(&format!("/api/v1/runs?session={sid}"))?)?;
        Ok(v["runs"][0]["id"].as_str().map(String::from))
    })
    .unwrap();
    let (st, p) = json_of(
        srv.post(&format!("/api/v1/runs/{run}/identify"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CONFLICT, "{p}");
    let _ = srv.post(&format!("/api/v1/sessions/{sid}/stop"), &json!({}));
}
