//! The state machine, validation, real-time timing.

use std::time::{Duration, Instant};

use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::{serial, short};

fn create(srv: &Server, body: Value) -> String {
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

fn action(srv: &Server, id: &str, what: &str) -> (StatusCode, Value) {
    json_of(
        srv.post(&format!("/api/v1/sessions/{id}/{what}"), &json!({}))
            .unwrap(),
    )
    .unwrap()
}

#[test]
fn real_time_session_keeps_time_for_two_seconds() {
    let _s = serial();
    let dir = TempDir::new("rt").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create(&srv, json!({"maneuver": short(60.0)}));
    let (st, v) = action(&srv, &id, "start");
    let started = Instant::now();
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "running");
    std::thread::sleep(Duration::from_secs(2));
    let (st, stats) = json_of(srv.get(&format!("/api/v1/sessions/{id}/stats")).unwrap()).unwrap();
    let client_s = started.elapsed().as_secs_f64();
    assert_eq!(st, StatusCode::OK);
    let steps = stats["steps"].as_f64().unwrap();
    let wall_s = stats["wall_s"].as_f64().unwrap();
    let expected = wall_s / 0.001;
    assert!(
        (steps - expected).abs() <= 0.01 * expected,
        "steps {steps} vs wall {wall_s} s: {stats}"
    );
    assert!(
        (wall_s - client_s).abs() <= 0.01 * client_s + 0.05,
        "server wall {wall_s} s vs client {client_s} s"
    );
    assert!((1.9..2.3).contains(&wall_s), "{stats}");
    let p50 = stats["period_us"]["p50"].as_f64().unwrap();
    assert!(
        (950.0..1050.0).contains(&p50),
        "period p50 {p50} µs: {stats}"
    );
    let p99 = stats["period_us"]["p99"].as_f64().unwrap();
    let max = stats["period_us"]["max"].as_f64().unwrap();
    assert!(p50 <= p99 && p99 <= max, "{stats}");
    // Plausible, not perfect: a debug build on two shared cores sees preemptions (6.7 %
    // measured while two other builds loaded the machine); a broken pacer misses ~100 %.
    assert!(
        stats["deadline_misses"].as_f64().unwrap() <= 0.25 * steps,
        "{stats}"
    );
    assert_eq!(stats["target_period_us"], 1000.0);

    let (st, frame) = json_of(srv.get(&format!("/api/v1/sessions/{id}/state")).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK);
    assert_eq!(frame["state"], "running");
    assert!(frame["k"].as_f64().unwrap() >= steps - 1.0);
    assert_eq!(frame["x"].as_array().unwrap().len(), 4);

    // Pause holds the step count; resume continues.
    let (st, v) = action(&srv, &id, "pause");
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "paused");
    std::thread::sleep(Duration::from_millis(50));
    let k1 = json_of(srv.get(&format!("/api/v1/sessions/{id}/stats")).unwrap())
        .unwrap()
        .1["steps"]
        .clone();
    std::thread::sleep(Duration::from_millis(200));
    let k2 = json_of(srv.get(&format!("/api/v1/sessions/{id}/stats")).unwrap())
        .unwrap()
        .1["steps"]
        .clone();
    assert_eq!(k1, k2, "no steps while paused");
    assert_eq!(action(&srv, &id, "pause").0, StatusCode::CONFLICT);
    let (st, v) = action(&srv, &id, "resume");
    assert_eq!(st, StatusCode::OK, "{v}");
    std::thread::sleep(Duration::from_millis(100));
    let k3 = json_of(srv.get(&format!("/api/v1/sessions/{id}/stats")).unwrap())
        .unwrap()
        .1["steps"]
        .as_u64()
        .unwrap();
    assert!(k3 > k2.as_u64().unwrap() + 50, "steps resume");

    // A new final reference for the same controller is allowed while running.
    let mut m = json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap())
        .unwrap()
        .1["config"]["maneuver"]
        .clone();
    m["final"][0] = json!(2.0);
    let (st, v) = json_of(
        srv.put_raw(&format!("/api/v1/sessions/{id}/maneuver"), &m.to_string())
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["config"]["maneuver"]["final"][0], 2.0);
    // Anything else is not.
    m["duration_s"] = json!(10.0);
    let (st, v) = json_of(
        srv.put_raw(&format!("/api/v1/sessions/{id}/maneuver"), &m.to_string())
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CONFLICT, "{v}");
    assert_eq!(v["state"], "running");

    let (st, v) = action(&srv, &id, "stop");
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "stopped");
    let run_id = v["run_id"].as_str().unwrap().to_string();
    let run = wait_for(Duration::from_secs(10), || {
        let (_, r) = json_of(srv.get(&format!("/api/v1/runs/{run_id}"))?)?;
        Ok((r["state"] == "stopped").then_some(r))
    })
    .unwrap();
    let final_steps = json_of(srv.get(&format!("/api/v1/sessions/{id}/stats")).unwrap())
        .unwrap()
        .1["steps"]
        .clone();
    assert_eq!(run["samples"], final_steps, "every step recorded");
    assert_eq!(run["kind"], "real_time");
    assert_eq!(run["summary"]["steps"], final_steps);

    let (st, v) = action(&srv, &id, "reset");
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["state"], "idle");
}

#[test]
fn a_session_runs_to_finished_and_a_fault_zeroes_torque() {
    let _s = serial();
    let dir = TempDir::new("finish").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create(
        &srv,
        json!({"maneuver": short(0.3), "real_time_factor": 2.0}),
    );
    assert_eq!(action(&srv, &id, "start").0, StatusCode::OK);
    let info = wait_for(Duration::from_secs(10), || {
        let (_, v) = json_of(srv.get(&format!("/api/v1/sessions/{id}"))?)?;
        Ok((v["state"] != "running").then_some(v))
    })
    .unwrap();
    assert_eq!(info["state"], "finished", "{info}");
    let stats = json_of(srv.get(&format!("/api/v1/sessions/{id}/stats")).unwrap())
        .unwrap()
        .1;
    assert_eq!(stats["steps"], 300);
    assert_eq!(stats["target_period_us"], 500.0);

    // Open loop with no torque: the pendulum falls out of the envelope.
    let id = create(
        &srv,
        json!({"controller": {"kind": "open_loop", "u": 0.0}, "maneuver": short(5.0), "real_time_factor": 4.0,
               "loop": {"theta2_limit_rad": 0.2}}),
    );
    assert_eq!(action(&srv, &id, "start").0, StatusCode::OK);
    let info = wait_for(Duration::from_secs(10), || {
        let (_, v) = json_of(srv.get(&format!("/api/v1/sessions/{id}"))?)?;
        Ok((v["state"] != "running").then_some(v))
    })
    .unwrap();
    assert_eq!(info["state"], "faulted", "{info}");
    assert!(
        info["reason"].as_str().unwrap().contains("envelope"),
        "{info}"
    );
    let frame = json_of(srv.get(&format!("/api/v1/sessions/{id}/state")).unwrap())
        .unwrap()
        .1;
    assert_eq!(frame["u"], 0.0, "torque zero at the fault: {frame}");
    let run_id = info["run_id"].as_str().unwrap();
    let run = wait_for(Duration::from_secs(10), || {
        let (_, r) = json_of(srv.get(&format!("/api/v1/runs/{run_id}"))?)?;
        Ok((r["state"] == "faulted").then_some(r))
    })
    .unwrap();
    assert_eq!(run["summary"]["diverged"], true);
}

#[test]
fn bad_input_is_422_naming_the_field_and_changes_nothing() {
    let _s = serial();
    let dir = TempDir::new("validate").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create(&srv, json!({}));
    let before = json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap())
        .unwrap()
        .1;
    let cases: &[(&str, &str, &str)] = &[
        (
            "params",
            r#"{"m1":NaN,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01}"#,
            "",
        ),
        (
            "params",
            r#"{"m1":1e999,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01}"#,
            "",
        ),
        (
            "params",
            r#"{"m1":-0.3,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01}"#,
            "params.m1",
        ),
        (
            "params",
            r#"{"m1":0.3,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01,"mass":1}"#,
            "params.mass",
        ),
        (
            "params",
            r#"{"m1":"heavy","m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01}"#,
            "params.m1",
        ),
        ("loop", r#"{"ts":0}"#, "loop.ts"),
        ("loop", r#"{"ts":0.001,"substeps":0}"#, "loop.substeps"),
        ("controller", r#"{"kind":"lqr","rho":-1}"#, "controller.rho"),
        ("controller", r#"{"kind":"pid"}"#, "controller.kind"),
        ("maneuver", r#"{"final":[1,0,1,0]}"#, "maneuver.final[2]"),
        (
            "sensor",
            r#"{"noise_std_rad":[-1,0]}"#,
            "sensor.noise_std_rad[0]",
        ),
    ];
    for (part, body, field) in cases {
        let resp = srv
            .put_raw(&format!("/api/v1/sessions/{id}/{part}"), body)
            .unwrap();
        let ct = resp.headers()["content-type"].to_str().unwrap().to_string();
        let (st, p) = json_of(resp).unwrap();
        if field.is_empty() {
            // NaN and 1e999 are not JSON: a syntax error, 400, still a problem document.
            assert_eq!(st, StatusCode::BAD_REQUEST, "{part} {body}: {p}");
        } else {
            assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{part} {body}: {p}");
            assert_eq!(p["errors"][0]["field"], *field, "{part} {body}: {p}");
            assert!(!p["errors"][0]["message"].as_str().unwrap().is_empty());
        }
        assert_eq!(ct, "application/problem+json");
        for key in ["type", "title", "status", "detail"] {
            assert!(p.get(key).is_some(), "{key} missing: {p}");
        }
        assert_eq!(p["status"], st.as_u16());
    }
    let (st, p) = json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"params": {"m1": 0.3}, "real_time_factor": 0}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
    let (st, p) = json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"plant": "lego", "real_time_factor": 0}),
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
    assert_eq!(fields, ["plant"]);
    let (st, p) = json_of(
        srv.post("/api/v1/sessions", &json!({"real_time_factor": 0}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
    assert_eq!(p["errors"][0]["field"], "real_time_factor");

    // Over the size limit: 413.
    let big = format!("{{\"pad\":\"{}\"}}", "x".repeat(300 * 1024));
    let (st, p) = json_of(srv.post_raw("/api/v1/sessions", big.into_bytes()).unwrap()).unwrap();
    assert_eq!(st, StatusCode::PAYLOAD_TOO_LARGE, "{p}");

    let after = json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap())
        .unwrap()
        .1;
    assert_eq!(before, after, "nothing changed");
    let (_, list) = json_of(srv.get("/api/v1/sessions").unwrap()).unwrap();
    assert_eq!(
        list["sessions"].as_array().unwrap().len(),
        1,
        "no half-created sessions"
    );
}

#[test]
fn invalid_transitions_are_409_and_unknown_ids_404() {
    let _s = serial();
    let dir = TempDir::new("fsm").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let id = create(&srv, json!({"maneuver": short(30.0)}));
    for what in ["stop", "pause", "resume"] {
        let (st, p) = action(&srv, &id, what);
        assert_eq!(st, StatusCode::CONFLICT, "{what}: {p}");
        assert_eq!(p["state"], "idle", "{p}");
    }
    assert_eq!(action(&srv, &id, "start").0, StatusCode::OK);
    let (st, p) = action(&srv, &id, "start");
    assert_eq!(st, StatusCode::CONFLICT);
    assert_eq!(p["state"], "running");
    assert_eq!(action(&srv, &id, "reset").0, StatusCode::CONFLICT);
    assert_eq!(action(&srv, &id, "resume").0, StatusCode::CONFLICT);
    let (st, p) = json_of(
        srv.put_raw(
            &format!("/api/v1/sessions/{id}/params"),
            r#"{"m1":0.4,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01}"#,
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CONFLICT, "{p}");
    assert_eq!(p["state"], "running");
    let (st, p) = json_of(
        srv.put_raw(
            &format!("/api/v1/sessions/{id}/controller"),
            r#"{"kind":"lqr"}"#,
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CONFLICT, "{p}");
    assert_eq!(action(&srv, &id, "stop").0, StatusCode::OK);
    let (st, p) = action(&srv, &id, "stop");
    assert_eq!(st, StatusCode::CONFLICT);
    assert_eq!(p["state"], "stopped");
    assert_eq!(
        action(&srv, &id, "start").0,
        StatusCode::CONFLICT,
        "reset first"
    );
    assert_eq!(action(&srv, &id, "reset").0, StatusCode::OK);
    assert_eq!(action(&srv, &id, "start").0, StatusCode::OK);
    assert_eq!(
        srv.delete(&format!("/api/v1/sessions/{id}"))
            .unwrap()
            .status(),
        StatusCode::NO_CONTENT
    );

    let ghost = "00000000-0000-0000-0000-000000000000";
    for (m, p) in [
        ("GET", format!("/api/v1/sessions/{ghost}")),
        ("GET", format!("/api/v1/sessions/{id}")),
        ("DELETE", format!("/api/v1/sessions/{ghost}")),
        ("POST", format!("/api/v1/sessions/{ghost}/start")),
        ("GET", format!("/api/v1/sessions/{ghost}/state")),
        ("GET", format!("/api/v1/sessions/{ghost}/stats")),
        ("GET", format!("/api/v1/runs/{ghost}")),
        ("GET", format!("/api/v1/runs/{ghost}/samples")),
        ("GET", "/api/v1/nothing-here".to_string()),
    ] {
        let (st, body) = json_of(srv.request(m, &p).unwrap()).unwrap();
        assert_eq!(st, StatusCode::NOT_FOUND, "{m} {p}: {body}");
        assert_eq!(body["status"], 404);
    }
    let (st, p) = json_of(
        srv.put_raw(&format!("/api/v1/sessions/{ghost}/sensor"), "{}")
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::NOT_FOUND, "{p}");
}
