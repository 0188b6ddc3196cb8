//! Runs recorded elsewhere, imported on the real server over REST and with the CLI:
//! pendulab's own export and RealAIGym's layout (relative angles, irregular rows, the
//! elbow's torque) come in, export back as they went in, and identify like any run; a
//! malformed file is refused naming its line and column, and nothing of it is stored.

use std::f64::consts::FRAC_PI_2;

use pendulab_test_support::{json, json_of, Server, StatusCode, TempDir, Value};

use crate::identify::{excitation_config, plant_base};
use crate::serial;

/// M22 and m2r2 of the excitation run's plant (docs/identification.md).
fn plant_m22_m2r2() -> (f64, f64) {
    let base = plant_base();
    let of = |name: &str| {
        base.iter()
            .find(|(n, _)| *n == name)
            .map(|(_, v)| *v)
            .unwrap()
    };
    (of("M22"), of("m2r2"))
}

/// A 20 s excitation swing: the speeds sweep from rest to large and back below upright
/// energy. Its CSV export is the "file recorded elsewhere".
fn excitation_csv(srv: &Server) -> String {
    let (st, sim) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({ "config": excitation_config() }),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{sim}");
    let run = sim["run_id"].as_str().unwrap();
    let resp = srv.get(&format!("/api/v1/runs/{run}/samples")).unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    resp.text().unwrap()
}

/// A CSV's rows by column name.
struct Table {
    names: Vec<String>,
    rows: Vec<Vec<f64>>,
}

impl Table {
    fn parse(text: &str) -> Table {
        let mut lines = text.lines();
        let names = lines
            .next()
            .unwrap()
            .split(',')
            .map(str::to_string)
            .collect();
        let rows = lines
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.split(',').map(|c| c.parse().unwrap()).collect())
            .collect();
        Table { names, rows }
    }

    fn col(&self, name: &str) -> Vec<f64> {
        let i = self
            .names
            .iter()
            .position(|n| n == name)
            .unwrap_or_else(|| panic!("no column {name} in {:?}", self.names));
        self.rows.iter().map(|r| r[i]).collect()
    }
}

/// `src` (a pendulab export) in RealAIGym's layout: relative angles from hanging, the
/// rows `keep` picks, and the elbow's torque `tau2(t)`.
fn realaigym(src: &Table, keep: impl Fn(usize) -> bool, tau2: impl Fn(f64) -> f64) -> String {
    let (t, y1, y2, w1, w2, u) = (
        src.col("t"),
        src.col("y1"),
        src.col("y2"),
        src.col("omega1"),
        src.col("omega2"),
        src.col("u"),
    );
    let mut out = String::from("time,pos1,pos2,vel1,vel2,tau_con1,tau_con2\n");
    for i in (0..t.len()).filter(|&i| keep(i)) {
        out.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            t[i],
            y1[i] + FRAC_PI_2,
            y2[i] - y1[i],
            w1[i],
            w2[i] - w1[i],
            u[i],
            tau2(t[i])
        ));
    }
    out
}

fn import(srv: &Server, query: &str, text: &str) -> (StatusCode, Value) {
    json_of(
        srv.send(
            "POST",
            &format!("/api/v1/runs/import{query}"),
            "text/csv",
            text,
        )
        .unwrap(),
    )
    .unwrap()
}

fn export(srv: &Server, run: &str) -> Table {
    let resp = srv.get(&format!("/api/v1/runs/{run}/samples")).unwrap();
    assert_eq!(resp.status(), StatusCode::OK);
    Table::parse(&resp.text().unwrap())
}

fn identify(srv: &Server, run: &str) -> Value {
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
    job["result"].clone()
}

fn base(result: &Value, name: &str) -> f64 {
    result["base"]
        .as_array()
        .unwrap()
        .iter()
        .find(|b| b["name"] == name)
        .unwrap_or_else(|| panic!("no {name} in {result}"))["value"]
        .as_f64()
        .unwrap()
}

#[test]
fn both_layouts_import_export_back_and_identify() {
    let _s = serial();
    let dir = TempDir::new("imports").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let csv = excitation_csv(&srv);
    let src = Table::parse(&csv);
    // The design model the fit starts from: Table 1 with the rig's gear.
    let (st, s) = json_of(
        srv.post("/api/v1/sessions", &json!({"params": {"gr": 6.0}}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{s}");
    let sid = s["id"].as_str().unwrap().to_string();

    // pendulab's own export: every row and every column it reads comes back bit for bit.
    let (st, run) = import(&srv, &format!("?session={sid}"), &csv);
    assert_eq!(st, StatusCode::CREATED, "{run}");
    assert_eq!(
        (&run["kind"], &run["state"], &run["plant"]),
        (
            &json!("imported"),
            &json!("finished"),
            &json!("imported:pendulab")
        )
    );
    assert_eq!(run["session_id"], sid.as_str());
    assert_eq!(run["samples"], src.rows.len() as u64);
    assert_eq!(run["config"]["params"]["gr"], 6.0);
    let own = run["id"].as_str().unwrap().to_string();
    let back = export(&srv, &own);
    for c in ["t", "y1", "y2", "omega1", "omega2", "u"] {
        let (a, b) = (src.col(c), back.col(c));
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()) && a.len() == b.len(),
            "column {c}"
        );
    }
    assert!(
        !back.names.iter().any(|n| n == "u2"),
        "no torque at A recorded"
    );

    // RealAIGym's layout, rows 2–30 ms apart, the elbow driven: angles become absolute,
    // the irregular times and the torque at A are kept and export as `u2`.
    let steps = [2usize, 7, 30, 13, 4];
    let mut picks = vec![0usize];
    while let Some(&last) = picks.last() {
        let next = last + steps[picks.len() % steps.len()];
        if next >= src.rows.len() {
            break;
        }
        picks.push(next);
    }
    let tau2 = |t: f64| 0.3 * (7.0 * t).sin();
    let sparse = realaigym(&src, |i| picks.binary_search(&i).is_ok(), tau2);
    let (st, run) = import(&srv, "", &sparse);
    assert_eq!(st, StatusCode::CREATED, "{run}");
    assert_eq!(run["plant"], "imported:realaigym");
    assert_eq!(run["samples"], picks.len() as u64);
    assert!(run["session_id"].is_null());
    let back = export(&srv, run["id"].as_str().unwrap());
    let (t, y1, y2, u2) = (
        back.col("t"),
        back.col("y1"),
        back.col("y2"),
        back.col("u2"),
    );
    let (st0, sy1, sy2) = (src.col("t"), src.col("y1"), src.col("y2"));
    assert_eq!(t.len(), picks.len());
    for (j, &i) in picks.iter().enumerate() {
        assert_eq!(t[j].to_bits(), st0[i].to_bits(), "row {j}: its own time");
        assert!((y1[j] - sy1[i]).abs() < 1e-12, "row {j}: θ1");
        assert!((y2[j] - sy2[i]).abs() < 1e-12, "row {j}: θ2");
        assert_eq!(u2[j], tau2(st0[i]), "row {j}: the torque at A");
    }
    // The export reads back as the run it is, torque at A and all.
    let (st, again) = import(&srv, "", &{
        let resp = srv
            .get(&format!(
                "/api/v1/runs/{}/samples",
                run["id"].as_str().unwrap()
            ))
            .unwrap();
        resp.text().unwrap()
    });
    assert_eq!(st, StatusCode::CREATED, "{again}");
    assert_eq!(
        export(&srv, again["id"].as_str().unwrap()).col("u2"),
        u2,
        "an exported import imports again whole"
    );

    // Identification of the imported run recovers link 2 as the batch run's own would.
    let fit = identify(&srv, &own);
    let (m22, m2r2) = plant_m22_m2r2();
    for (name, truth) in [("M22", m22), ("m2r2", m2r2)] {
        let v = base(&fit, name);
        assert!((v - truth).abs() < 0.02 * truth, "{name}: {v} vs {truth}");
    }
    // The same rows in RealAIGym's layout, elbow idle: the same fit. With a torque at A
    // recorded, the fit uses it: link 2's parameters move.
    let idle = realaigym(&src, |_| true, |_| 0.0);
    let (_, idle_run) = import(&srv, &format!("?session={sid}"), &idle);
    let idle_fit = identify(&srv, idle_run["id"].as_str().unwrap());
    let driven = realaigym(&src, |_| true, |t| 0.05 * (3.0 * t).sin());
    let (_, driven_run) = import(&srv, &format!("?session={sid}"), &driven);
    let driven_fit = identify(&srv, driven_run["id"].as_str().unwrap());
    let (a, b, c) = (
        base(&fit, "M22"),
        base(&idle_fit, "M22"),
        base(&driven_fit, "M22"),
    );
    assert!((a - b).abs() < 1e-6 * a, "idle elbow: {a} vs {b}");
    assert!(
        (a - c).abs() > 1e-3 * a,
        "a driven elbow moves M22: {a} vs {c}"
    );
}

#[test]
fn a_bad_file_is_refused_naming_line_and_column_and_nothing_is_stored() {
    let _s = serial();
    let dir = TempDir::new("imports-bad").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let runs = |srv: &Server| {
        let (st, v) = json_of(srv.get("/api/v1/runs").unwrap()).unwrap();
        assert_eq!(st, StatusCode::OK);
        v
    };
    let (st, sim) = json_of(
        srv.post(
            "/api/v1/runs/simulate",
            &json!({"config": {"maneuver": {"duration_s": 0.2}}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{sim}");
    let before = runs(&srv);
    assert_eq!(before["total"], 1);

    // Thousands of good rows, then one bad cell: the whole file is refused.
    let mut text = String::from("time,pos1,pos2,vel1,vel2,tau_con1,tau_con2\n");
    for k in 0..5000 {
        text.push_str(&format!("{},0.1,0.2,0,0,0.05,0\n", k as f64 * 0.004));
    }
    text.push_str("20.0,0.1,abc,0,0,0.05,0\n");
    let (st, p) = import(&srv, "", &text);
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
    assert_eq!(p["errors"][0]["field"], "csv", "{p}");
    let msg = p["errors"][0]["message"].as_str().unwrap();
    assert!(
        msg.contains("line 5002, column 3 (pos2)") && msg.contains("'abc' is not a number"),
        "{msg}"
    );
    for (bad, want) in [
        ("a,b\n1,2\n", "line 1, column 1"),
        (
            "time,pos1,pos2,vel1,vel2,tau_con1,tau_con2\n0,0,0,0,0,0,0\n0,0,0,0,0,0,0\n",
            "line 3, column 1 (time): time must increase",
        ),
    ] {
        let (st, p) = import(&srv, "", bad);
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{p}");
        let msg = p["errors"][0]["message"].as_str().unwrap();
        assert!(msg.contains(want), "{msg}");
    }
    // Not CSV, or filed under a session that does not exist.
    let resp = srv
        .send("POST", "/api/v1/runs/import", "text/plain", "time\n")
        .unwrap();
    assert_eq!(resp.status(), StatusCode::UNSUPPORTED_MEDIA_TYPE);
    let (st, _) = import(
        &srv,
        "?session=00000000-0000-0000-0000-000000000000",
        "time,pos1,pos2,tau_con1,tau_con2\n0,0,0,0,0\n0.01,0,0,0,0\n",
    );
    assert_eq!(st, StatusCode::NOT_FOUND);

    // The CLI refuses it the same way, with a non-zero exit, before sending anything.
    let file = dir.path().join("bad.csv");
    std::fs::write(&file, &text).unwrap();
    let out = srv
        .cli()
        .unwrap()
        .args(["runs", "import"])
        .arg(&file)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("line 5002, column 3 (pos2)"), "{stderr}");
    assert!(out.stdout.is_empty());

    let after = runs(&srv);
    assert_eq!(after, before, "the run list is unchanged");

    // And a good file through the CLI is a run in the list.
    let good = dir.path().join("good.csv");
    std::fs::write(
        &good,
        &text[..text.len() - "20.0,0.1,abc,0,0,0.05,0\n".len()],
    )
    .unwrap();
    let out = srv
        .cli()
        .unwrap()
        .args(["runs", "import"])
        .arg(&good)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let id = String::from_utf8(out.stdout).unwrap().trim().to_string();
    let after = runs(&srv);
    assert_eq!(after["total"], 2);
    assert_eq!(after["runs"][0]["id"], id.as_str());
    assert_eq!(after["runs"][0]["samples"], 5000);
}
