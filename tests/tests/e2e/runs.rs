//! create → configure → batch run → read the run → export, and the exports' contents.

use pendulab_test_support::{json, json_of, Server, StatusCode, TempDir};

use crate::{serial, short};

#[test]
fn create_configure_batch_run_and_export_csv_matching_the_summary() {
    let _s = serial();
    let dir = TempDir::new("batch").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let (st, session) = json_of(
        srv.post("/api/v1/sessions", &json!({"maneuver": short(2.0)}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{session}");
    let id = session["id"].as_str().unwrap().to_string();
    assert_eq!(session["state"], "idle");

    // Configure: the paper's Figure 6 rig, LQR.
    let params = r#"{"m1":0.3,"m2":0.2,"l1":0.2,"l2":0.3,"d1":0.01,"d2":0.01}"#;
    let (st, v) = json_of(
        srv.put_raw(&format!("/api/v1/sessions/{id}/params"), params)
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["config"]["params"]["m2"], 0.2);
    let (st, v) = json_of(
        srv.put_raw(
            &format!("/api/v1/sessions/{id}/controller"),
            r#"{"kind":"lqr","rho":10,"eta":1}"#,
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = json_of(
        srv.put_raw(
            &format!("/api/v1/sessions/{id}/loop"),
            r#"{"ts":0.002,"u_max":5}"#,
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");

    let (st, sim) = json_of(
        srv.post("/api/v1/runs/simulate", &json!({"session": id}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{sim}");
    let run_id = sim["run_id"].as_str().unwrap().to_string();
    let summary = &sim["summary"];
    assert_eq!(summary["steps"], 1000, "2 s at Ts = 2 ms");
    assert_eq!(summary["diverged"], false);

    let (st, run) = json_of(srv.get(&format!("/api/v1/runs/{run_id}")).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK);
    assert_eq!(run["state"], "finished");
    assert_eq!(run["kind"], "batch");
    assert_eq!(run["session_id"], id.as_str());
    assert_eq!(run["samples"], 1000);
    assert_eq!(&run["summary"], summary);
    assert_eq!(run["config"]["loop"]["ts"], 0.002);

    let (st, list) = json_of(
        srv.get(&format!("/api/v1/runs?session={id}&limit=10"))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK);
    assert_eq!(list["total"], 1);
    assert_eq!(list["runs"][0]["id"], run_id.as_str());

    let resp = srv
        .get(&format!("/api/v1/runs/{run_id}/samples?format=csv"))
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    assert!(resp.headers()["content-type"]
        .to_str()
        .unwrap()
        .starts_with("text/csv"));
    let csv = resp.text().unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse::<f64>().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 1000);
    let (ku, kt2, kt1) = (col("u"), col("theta2"), col("theta1"));
    for (i, r) in rows.iter().enumerate() {
        assert_eq!(r[col("k")], i as f64);
        assert!((r[col("t")] - i as f64 * 0.002).abs() < 1e-9);
    }
    let max_u = rows.iter().map(|r| r[ku].abs()).fold(0.0, f64::max);
    let rms_u = (rows.iter().map(|r| r[ku] * r[ku]).sum::<f64>() / rows.len() as f64).sqrt();
    let max_dev = rows
        .iter()
        .map(|r| (r[kt2] - std::f64::consts::FRAC_PI_2).abs())
        .fold(0.0, f64::max);
    assert!(
        (max_u - summary["max_abs_u"].as_f64().unwrap()).abs() < 1e-12,
        "{max_u} vs {summary}"
    );
    assert!(
        (rms_u - summary["rms_u"].as_f64().unwrap()).abs() < 1e-9,
        "{rms_u} vs {summary}"
    );
    assert!((max_dev - summary["max_theta2_dev"].as_f64().unwrap()).abs() < 1e-12);
    let last = rows.last().unwrap();
    assert!((last[kt1] - summary["final_state"][0].as_f64().unwrap()).abs() < 1e-12);

    let (st, samples) = json_of(
        srv.get(&format!("/api/v1/runs/{run_id}/samples?format=json"))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK);
    assert_eq!(samples.as_array().unwrap().len(), 1000);
    assert_eq!(samples[999]["u"].as_f64().unwrap(), last[ku]);

    let resp = srv
        .get(&format!("/api/v1/runs/{run_id}/samples?format=mcap"))
        .unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    let bytes = resp.bytes().unwrap();
    assert_eq!(&bytes[..8], b"\x89MCAP0\r\n", "MCAP magic");
    assert_eq!(
        &bytes[bytes.len() - 8..],
        b"\x89MCAP0\r\n",
        "MCAP footer magic"
    );

    let resp = srv
        .get(&format!("/api/v1/runs/{run_id}/samples?format=xml"))
        .unwrap();
    assert_eq!(resp.status(), StatusCode::BAD_REQUEST);
    assert!(srv.terminate().unwrap(), "clean exit on SIGTERM");
}

#[test]
fn stateless_batch_and_analysis() {
    let _s = serial();
    let dir = TempDir::new("stateless").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let (st, sim) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({"config": {"maneuver": short(0.5), "controller": {"kind": "lqr"}}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{sim}");
    assert_eq!(sim["summary"]["steps"], 500);

    let (st, a) = json_of(
        srv.post("/api/v1/analysis", &json!({"theta1": 1.0}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{a}");
    assert_eq!(a["theta1"], 1.0);
    assert_eq!(a["controllability_rank"], 4);
    assert_eq!(a["K"].as_array().unwrap().len(), 4);

    let (_, session) = json_of(srv.post("/api/v1/sessions", &json!({})).unwrap()).unwrap();
    let id = session["id"].as_str().unwrap();
    let (st, a) = json_of(srv.get(&format!("/api/v1/sessions/{id}/analysis")).unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK, "{a}");
    assert!((a["theta1"].as_f64().unwrap() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);

    let (st, p) = json_of(
        srv.post("/api/v1/analysis", &json!({"theta1": f64::MAX}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(p["errors"][0]["field"], "theta1");
}
