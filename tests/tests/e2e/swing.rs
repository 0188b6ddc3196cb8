//! The swing-up controller through the server: a real-time session from hanging that ends
//! balanced, and the same configuration as a batch run with the same summary.

use std::time::Duration;

use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::serial;

/// Angle band of "balanced": 1° on both angles, wrapped (`swing_up::BALANCED_ANGLE_RAD`).
const BAND_RAD: f64 = std::f64::consts::PI / 180.0;

/// |a − π/2| wrapped to [0, π].
fn off_upright(a: f64) -> f64 {
    let e = (a - std::f64::consts::FRAC_PI_2 + std::f64::consts::PI)
        .rem_euclid(std::f64::consts::TAU)
        - std::f64::consts::PI;
    e.abs()
}

/// Table 1 with the swing-up at its default 1.5 N·m: on the EKF estimate from the default
/// σ = π/1620 encoders it catches at 3.415 s and is balanced from 4.615 s (control tests, the same run).
fn config() -> Value {
    json!({
        "controller": {"kind": "swing_up", "u_max_nm": 1.5},
        "maneuver": {"duration_s": 8.0},
    })
}

#[test]
fn a_swing_up_session_from_hanging_finishes_upright_like_its_batch_run() {
    let _s = serial();
    let dir = TempDir::new("swing").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let mut body = config();
    body["real_time_factor"] = json!(4.0);
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    assert_eq!(v["config"]["controller"]["kind"], "swing_up");
    assert_eq!(v["config"]["controller"]["start"], "hanging");
    let id = v["id"].as_str().unwrap().to_string();
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    // 8 s of loop time at 4× is 2 s of wall time.
    let info = wait_for(Duration::from_secs(20), || {
        let (_, v) = json_of(srv.get(&format!("/api/v1/sessions/{id}"))?)?;
        Ok((v["state"] != "running").then_some(v))
    })
    .unwrap();
    assert_eq!(info["state"], "finished", "not faulted: {info}");
    let frame = json_of(srv.get(&format!("/api/v1/sessions/{id}/state")).unwrap())
        .unwrap()
        .1;
    let x = frame["x"].as_array().unwrap();
    let (th1, th2) = (x[0].as_f64().unwrap(), x[2].as_f64().unwrap());
    assert!(
        off_upright(th1) < BAND_RAD && off_upright(th2) < BAND_RAD,
        "ends upright: {frame}"
    );
    let run_id = info["run_id"].as_str().unwrap();
    let run = wait_for(Duration::from_secs(10), || {
        let (_, r) = json_of(srv.get(&format!("/api/v1/runs/{run_id}"))?)?;
        Ok((r["state"] == "finished" && !r["summary"].is_null()).then_some(r))
    })
    .unwrap();
    let rt = &run["summary"];
    assert_eq!(rt["steps"], 8000, "{rt}");
    assert_eq!(rt["diverged"], false, "{rt}");
    let settled = rt["settling_time_s"].as_f64().expect("balanced");
    assert!(settled > 1.0 && settled < 7.0, "{rt}");
    assert!(rt["max_abs_u"].as_f64().unwrap() <= 1.5, "{rt}");

    // The same configuration as a batch run: balanced, and the same run number for number.
    let (st, sim) = json_of(
        srv.post("/api/v1/runs/simulate", &json!({"config": config()}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{sim}");
    let batch = &sim["summary"];
    assert_eq!(batch["diverged"], false, "{batch}");
    assert!(
        batch["settling_time_s"].as_f64().is_some(),
        "balanced: {batch}"
    );
    assert_eq!(batch, rt, "the real-time run is the batch run");
}

#[test]
fn swing_up_specs_are_checked_and_a_weak_motor_is_not_a_fault() {
    let _s = serial();
    let dir = TempDir::new("swing-bad").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let (st, v) = json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"controller": {"kind": "swing_up", "catch_level": 100, "release_level": 50}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert!(
        v.to_string().contains("controller.release_level"),
        "names the field: {v}"
    );
    // 0.1 N·m cannot lift Table 1 (the minimum is ~0.6 N·m): it pumps to the end of the
    // run, does not balance, and the pumping's swings are no envelope fault.
    let (st, sim) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({"config": {"controller": {"kind": "swing_up", "u_max_nm": 0.1},
                               "maneuver": {"duration_s": 3.0}}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{sim}");
    let s = &sim["summary"];
    assert_eq!(s["diverged"], false, "{s}");
    assert_eq!(s["steps"], 3000, "{s}");
    assert!(s["settling_time_s"].is_null(), "{s}");
}
