//! The API contract: real responses of every operation, success and error paths, each
//! validated against the schema the served OpenAPI document declares for its status and
//! media type. A field the types add, drop, rename or make nullable without the document
//! following fails here.

use std::collections::{BTreeSet, HashMap};
use std::f64::consts::FRAC_PI_2;

use pendulab_test_support::{json, Response, Server, StatusCode, TempDir, Value};

use crate::serial;

const MISSING: &str = "00000000-0000-0000-0000-000000000000";

/// The served document and the (method, path, status) triples checked so far.
struct Contract {
    doc: Value,
    validators: HashMap<String, jsonschema::Validator>,
    covered: BTreeSet<(String, String, u16)>,
}

impl Contract {
    fn new(srv: &Server) -> Contract {
        let resp = srv.get("/api/v1/openapi.json").unwrap();
        let doc: Value = resp.json().unwrap();
        assert_eq!(doc["openapi"], "3.1.0");
        let mut c = Contract {
            doc,
            validators: HashMap::new(),
            covered: BTreeSet::new(),
        };
        // The document itself is an operation's response too.
        let resp = srv.get("/api/v1/openapi.json").unwrap();
        c.check("GET", "/api/v1/openapi.json", resp);
        c
    }

    /// Checks one response against the operation `method template`: its status is
    /// documented, its media type is one the status declares, and a JSON body validates
    /// against that media type's schema. Returns the status and the JSON body (or Null).
    fn check(&mut self, method: &str, template: &str, resp: Response) -> (StatusCode, Value) {
        let status = resp.status();
        let media = resp
            .headers()
            .get("content-type")
            .and_then(|v| v.to_str().ok())
            .map(|v| v.split(';').next().unwrap_or("").trim().to_string());
        let bytes = resp.bytes().unwrap();
        let what = format!("{method} {template} → {status}");
        let op = &self.doc["paths"][template][method.to_ascii_lowercase()];
        assert!(op.is_object(), "{what}: operation not documented");
        let declared = &op["responses"][status.as_u16().to_string()];
        assert!(
            declared.is_object(),
            "{what}: status not documented; body {}",
            String::from_utf8_lossy(&bytes)
        );
        self.covered
            .insert((method.to_string(), template.to_string(), status.as_u16()));
        let Some(content) = declared["content"].as_object() else {
            assert!(bytes.is_empty(), "{what}: a body where none is documented");
            return (status, Value::Null);
        };
        let media = media.unwrap_or_else(|| panic!("{what}: no Content-Type"));
        let Some(entry) = content.get(&media) else {
            panic!(
                "{what}: Content-Type {media} is not among {:?}",
                content.keys()
            );
        };
        if !media.ends_with("json") {
            return (status, Value::Null);
        }
        let body: Value = serde_json::from_slice(&bytes).unwrap_or_else(|e| {
            panic!(
                "{what}: not JSON ({e}): {}",
                String::from_utf8_lossy(&bytes)
            )
        });
        let key = format!("{method} {template} {status} {media}");
        let components = &self.doc["components"];
        let schema = &entry["schema"];
        let validator = self.validators.entry(key).or_insert_with(|| {
            let root = json!({"components": components, "allOf": [schema]});
            jsonschema::draft202012::new(&root).unwrap_or_else(|e| panic!("{what}: schema: {e}"))
        });
        let errors: Vec<String> = validator
            .iter_errors(&body)
            .map(|e| format!("{} at {}", e, e.instance_path()))
            .collect();
        assert!(
            errors.is_empty(),
            "{what}: the body breaks its schema:\n{}\nbody: {body}",
            errors.join("\n")
        );
        (status, body)
    }

    fn get(&mut self, srv: &Server, template: &str, path: &str) -> (StatusCode, Value) {
        let r = srv.get(path).unwrap();
        self.check("GET", template, r)
    }

    fn post(
        &mut self,
        srv: &Server,
        template: &str,
        path: &str,
        body: Value,
    ) -> (StatusCode, Value) {
        let r = srv.post(path, &body).unwrap();
        self.check("POST", template, r)
    }

    fn raw(
        &mut self,
        srv: &Server,
        method: &str,
        template: &str,
        path: &str,
        content_type: &str,
        body: &str,
    ) -> (StatusCode, Value) {
        let r = srv.send(method, path, content_type, body).unwrap();
        self.check(method, template, r)
    }

    /// Every documented operation was exercised, and every one but the WebSocket
    /// upgrades reached its success status.
    fn assert_complete(&self) {
        let paths = self.doc["paths"].as_object().unwrap();
        for (path, item) in paths {
            for (method, op) in item.as_object().unwrap() {
                let m = method.to_uppercase();
                let ok: u16 = op["responses"]
                    .as_object()
                    .unwrap()
                    .keys()
                    .filter_map(|k| k.parse().ok())
                    .find(|s: &u16| *s < 300)
                    .unwrap();
                let seen: Vec<u16> = self
                    .covered
                    .iter()
                    .filter(|(cm, cp, _)| *cm == m && cp == path)
                    .map(|(_, _, s)| *s)
                    .collect();
                assert!(!seen.is_empty(), "{m} {path} was never exercised");
                if ok != 101 {
                    assert!(
                        seen.contains(&ok),
                        "{m} {path} never returned {ok}: {seen:?}"
                    );
                }
            }
        }
    }
}

fn field_of(problem: &Value) -> &str {
    problem["errors"][0]["field"].as_str().unwrap_or("")
}

#[test]
fn every_operation_answers_as_documented() {
    let _s = serial();
    let dir = TempDir::new("contract").unwrap();
    let srv = Server::start_with(
        dir.path(),
        &["--max-sessions", "3", "--max-body-bytes", "4096"],
    )
    .unwrap();
    let mut c = Contract::new(&srv);
    let s = "/api/v1/sessions/{id}";

    // Plain resources.
    assert_eq!(c.get(&srv, "/healthz", "/healthz").0, StatusCode::OK);
    assert_eq!(c.get(&srv, "/metrics", "/metrics").0, StatusCode::OK);
    let (st, list) = c.get(&srv, "/api/v1/presets", "/api/v1/presets");
    assert_eq!(st, StatusCode::OK);
    assert_eq!(list["presets"][1]["name"], "figure6");
    let (st, fig6) = c.get(&srv, "/api/v1/presets/{name}", "/api/v1/presets/figure6");
    assert_eq!(st, StatusCode::OK);
    assert_eq!(fig6["config"]["params"]["l1"], 0.2);
    let (st, p) = c.get(&srv, "/api/v1/presets/{name}", "/api/v1/presets/figure7");
    assert_eq!(
        (st, p["status"].as_u64()),
        (StatusCode::NOT_FOUND, Some(404))
    );

    // Creation: a partial document over a preset; errors name the field.
    let sessions = "/api/v1/sessions";
    let (st, info) = c.post(
        &srv,
        sessions,
        sessions,
        json!({"preset": "figure6", "params": {"m2": 0.1, "i_g2": 0.001}, "maneuver": {"duration_s": 60.0}}),
    );
    assert_eq!(st, StatusCode::CREATED, "{info}");
    assert_eq!(info["config"]["params"]["m2"], 0.1);
    assert_eq!(info["config"]["params"]["l1"], 0.2, "the preset's l1 stays");
    assert_eq!(info["config"]["params"]["i_g2"], 0.001);
    let id = info["id"].as_str().unwrap().to_string();
    let one = format!("/api/v1/sessions/{id}");
    let (st, p) = c.post(&srv, sessions, sessions, json!({"params": {"m1": -1.0}}));
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "params.m1")
    );
    let (st, p) = c.post(&srv, sessions, sessions, json!({"params": {"mass": 1.0}}));
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "params.mass")
    );
    let (st, p) = c.post(&srv, sessions, sessions, json!({"preset": "figure7"}));
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "preset")
    );
    let (st, _) = c.raw(
        &srv,
        "POST",
        sessions,
        sessions,
        "application/json",
        "{\"params\":",
    );
    assert_eq!(st, StatusCode::BAD_REQUEST);
    let big = format!("{{\"plant\":\"{}\"}}", "x".repeat(8192));
    let (st, _) = c.raw(&srv, "POST", sessions, sessions, "application/json", &big);
    assert_eq!(st, StatusCode::PAYLOAD_TOO_LARGE);

    // Reading sessions.
    assert_eq!(c.get(&srv, sessions, sessions).0, StatusCode::OK);
    assert_eq!(c.get(&srv, s, &one).0, StatusCode::OK);
    let missing = format!("/api/v1/sessions/{MISSING}");
    assert_eq!(c.get(&srv, s, &missing).0, StatusCode::NOT_FOUND);
    for (tail, ok) in [("state", 200), ("stats", 200), ("analysis", 200)] {
        let t = format!("{s}/{tail}");
        assert_eq!(
            c.get(&srv, &t, &format!("{one}/{tail}")).0.as_u16(),
            ok,
            "{tail}"
        );
        assert_eq!(
            c.get(&srv, &t, &format!("{missing}/{tail}")).0,
            StatusCode::NOT_FOUND
        );
    }

    // PATCH: one field; invalid changes nothing; the media type is checked.
    let merge = "application/merge-patch+json";
    let (st, info) = c.raw(&srv, "PATCH", s, &one, merge, r#"{"params":{"m2":0.2}}"#);
    assert_eq!(st, StatusCode::OK, "{info}");
    assert_eq!(info["config"]["params"]["m2"], 0.2);
    assert_eq!(info["config"]["params"]["l1"], 0.2);
    let (st, p) = c.raw(&srv, "PATCH", s, &one, merge, r#"{"params":{"m2":-1}}"#);
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "params.m2")
    );
    let (st, p) = c.raw(
        &srv,
        "PATCH",
        s,
        &one,
        "application/json",
        r#"{"params":{"m2":0.3}}"#,
    );
    assert_eq!(
        (st, p["status"].as_u64()),
        (StatusCode::UNSUPPORTED_MEDIA_TYPE, Some(415))
    );
    let (st, _) = c.raw(&srv, "PATCH", s, &one, merge, "{");
    assert_eq!(st, StatusCode::BAD_REQUEST);
    let (st, _) = c.raw(&srv, "PATCH", s, &missing, merge, "{}");
    assert_eq!(st, StatusCode::NOT_FOUND);

    // PUT of each part (full replacement), and their errors.
    let parts = [
        (
            "params",
            json!({"m1":0.3,"m2":0.2,"l1":0.2,"l2":0.3,"d1":0.01,"d2":0.01}),
        ),
        (
            "controller",
            json!({"kind": "lqg", "rho": 10.0, "eta": 1.0}),
        ),
        ("maneuver", json!({"duration_s": 60.0})),
        ("sensor", json!({"seed": 7})),
        ("loop", json!({"u_max": 20.0})),
    ];
    for (part, body) in &parts {
        let t = format!("{s}/{part}");
        let path = format!("{one}/{part}");
        let (st, v) = c.raw(
            &srv,
            "PUT",
            &t,
            &path,
            "application/json",
            &body.to_string(),
        );
        assert_eq!(st, StatusCode::OK, "{part}: {v}");
        let (st, _) = c.raw(&srv, "PUT", &t, &path, "application/json", r#"{"nope":1}"#);
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{part}");
        let (st, _) = c.raw(&srv, "PUT", &t, &path, "application/json", "[");
        assert_eq!(st, StatusCode::BAD_REQUEST, "{part}");
        let (st, _) = c.raw(
            &srv,
            "PUT",
            &t,
            &format!("{missing}/{part}"),
            "application/json",
            &body.to_string(),
        );
        assert_eq!(st, StatusCode::NOT_FOUND, "{part}");
    }

    // The state machine, with its conflicts.
    let act = |c: &mut Contract, what: &str| {
        c.post(
            &srv,
            &format!("{s}/{what}"),
            &format!("{one}/{what}"),
            json!({}),
        )
        .0
    };
    assert_eq!(act(&mut c, "stop"), StatusCode::CONFLICT);
    assert_eq!(act(&mut c, "pause"), StatusCode::CONFLICT);
    assert_eq!(act(&mut c, "resume"), StatusCode::CONFLICT);
    assert_eq!(act(&mut c, "reset"), StatusCode::OK, "idle stays idle");
    assert_eq!(act(&mut c, "start"), StatusCode::OK);
    assert_eq!(act(&mut c, "start"), StatusCode::CONFLICT);
    assert_eq!(act(&mut c, "reset"), StatusCode::CONFLICT);
    let (st, frame) = c.get(&srv, &format!("{s}/state"), &format!("{one}/state"));
    assert_eq!(st, StatusCode::OK);
    assert_eq!(frame["state"], "running");
    let (st, p) = c.raw(&srv, "PATCH", s, &one, merge, r#"{"params":{"m2":0.3}}"#);
    assert_eq!(st, StatusCode::CONFLICT, "{p}");
    let (st, _) = c.raw(
        &srv,
        "PUT",
        &format!("{s}/sensor"),
        &format!("{one}/sensor"),
        "application/json",
        r#"{"seed":8}"#,
    );
    assert_eq!(st, StatusCode::CONFLICT);
    let target = json!({"maneuver": {"final": [2.0, 0.0, FRAC_PI_2, 0.0]}}).to_string();
    let (st, info) = c.raw(&srv, "PATCH", s, &one, merge, &target);
    assert_eq!(st, StatusCode::OK, "{info}");
    assert_eq!(info["config"]["maneuver"]["final"][0], 2.0);
    assert_eq!(act(&mut c, "pause"), StatusCode::OK);
    assert_eq!(act(&mut c, "resume"), StatusCode::OK);
    assert_eq!(
        c.get(&srv, &format!("{s}/stats"), &format!("{one}/stats"))
            .0,
        StatusCode::OK
    );
    assert_eq!(act(&mut c, "stop"), StatusCode::OK);
    assert_eq!(act(&mut c, "reset"), StatusCode::OK);
    for what in ["start", "stop", "pause", "resume", "reset"] {
        let (st, _) = c.post(
            &srv,
            &format!("{s}/{what}"),
            &format!("{missing}/{what}"),
            json!({}),
        );
        assert_eq!(st, StatusCode::NOT_FOUND, "{what}");
    }

    // Analysis, stateless.
    let (st, _) = c.post(
        &srv,
        "/api/v1/analysis",
        "/api/v1/analysis",
        json!({"theta1": 2.0}),
    );
    assert_eq!(st, StatusCode::OK);
    let (st, p) = c.post(
        &srv,
        "/api/v1/analysis",
        "/api/v1/analysis",
        json!({"theta1": 99.0}),
    );
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "theta1")
    );
    let (st, _) = c.raw(
        &srv,
        "POST",
        "/api/v1/analysis",
        "/api/v1/analysis",
        "application/json",
        "x",
    );
    assert_eq!(st, StatusCode::BAD_REQUEST);

    // Batch runs: a preset with a partial config over it; the session's own.
    let sim = "/api/v1/runs/simulate";
    let (st, run) = c.post(
        &srv,
        sim,
        sim,
        json!({"preset": "figure6", "config": {"maneuver": {"duration_s": 0.2}}}),
    );
    assert_eq!(st, StatusCode::CREATED, "{run}");
    let run_id = run["run_id"].as_str().unwrap().to_string();
    let (st, v) = c.raw(
        &srv,
        "PATCH",
        s,
        &one,
        merge,
        r#"{"maneuver":{"duration_s":0.1}}"#,
    );
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(
        c.post(&srv, sim, sim, json!({"session": id})).0,
        StatusCode::CREATED
    );
    assert_eq!(
        c.post(&srv, sim, sim, json!({"session": MISSING})).0,
        StatusCode::NOT_FOUND
    );
    let (st, p) = c.post(&srv, sim, sim, json!({"session": id, "preset": "table1"}));
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "session")
    );
    let (st, p) = c.post(&srv, sim, sim, json!({"config": {"params": {"m1": 0}}}));
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "config.params.m1")
    );
    let (st, _) = c.raw(&srv, "POST", sim, sim, "application/json", "{");
    assert_eq!(st, StatusCode::BAD_REQUEST);

    // Recorded runs and their samples in every format.
    let runs = "/api/v1/runs";
    let (st, page) = c.get(&srv, runs, "/api/v1/runs?limit=10");
    assert_eq!(st, StatusCode::OK);
    assert!(page["total"].as_u64().unwrap() >= 3, "{page}");
    assert_eq!(
        c.get(&srv, runs, "/api/v1/runs?limit=0").0,
        StatusCode::BAD_REQUEST
    );
    let r = "/api/v1/runs/{id}";
    assert_eq!(
        c.get(&srv, r, &format!("/api/v1/runs/{run_id}")).0,
        StatusCode::OK
    );
    assert_eq!(
        c.get(&srv, r, &format!("/api/v1/runs/{MISSING}")).0,
        StatusCode::NOT_FOUND
    );
    let samples = "/api/v1/runs/{id}/samples";
    for format in ["json", "csv", "mcap"] {
        let path = format!("/api/v1/runs/{run_id}/samples?format={format}");
        let (st, body) = c.get(&srv, samples, &path);
        assert_eq!(st, StatusCode::OK, "{format}");
        if format == "json" {
            assert_eq!(body.as_array().unwrap().len(), 200);
        }
    }
    let bad = format!("/api/v1/runs/{run_id}/samples?format=xml");
    assert_eq!(c.get(&srv, samples, &bad).0, StatusCode::BAD_REQUEST);
    let gone = format!("/api/v1/runs/{MISSING}/samples?format=json");
    assert_eq!(c.get(&srv, samples, &gone).0, StatusCode::NOT_FOUND);

    // The WebSocket routes, asked without an upgrade.
    let stream = "/api/v1/sessions/{id}/stream";
    assert_eq!(
        c.get(&srv, stream, &format!("{one}/stream")).0,
        StatusCode::UPGRADE_REQUIRED
    );
    assert_eq!(
        c.get(&srv, stream, &format!("{one}/stream?batch_hz=0")).0,
        StatusCode::BAD_REQUEST
    );
    assert_eq!(
        c.get(&srv, stream, &format!("{missing}/stream")).0,
        StatusCode::NOT_FOUND
    );
    assert_eq!(
        c.get(&srv, "/foxglove", "/foxglove").0,
        StatusCode::UPGRADE_REQUIRED
    );
    assert_eq!(
        c.get(&srv, "/foxglove", "/foxglove?queue=0").0,
        StatusCode::BAD_REQUEST
    );

    // The zenoh network: this node alone, and a remote stream asked without an upgrade.
    let (st, sites) = c.get(&srv, "/api/v1/sites", "/api/v1/sites");
    assert_eq!(st, StatusCode::OK, "{sites}");
    let remote = "/api/v1/sites/{node}/sessions/{id}/stream";
    assert_eq!(
        c.get(&srv, remote, "/api/v1/sites/elsewhere/sessions/s1/stream")
            .0,
        StatusCode::UPGRADE_REQUIRED
    );
    assert_eq!(
        c.get(
            &srv,
            remote,
            "/api/v1/sites/elsewhere/sessions/s1/stream?queue=0"
        )
        .0,
        StatusCode::BAD_REQUEST
    );

    // Identification: a job from a recorded run, read and cancelled; a run too short.
    let ident = "/api/v1/runs/{id}/identify";
    let (st, long) = c.post(
        &srv,
        sim,
        sim,
        json!({"preset": "table1", "config": {"maneuver": {"duration_s": 2.0}}}),
    );
    assert_eq!(st, StatusCode::CREATED, "{long}");
    let long = long["run_id"].as_str().unwrap().to_string();
    let (st, job) = c.post(
        &srv,
        ident,
        &format!("/api/v1/runs/{long}/identify"),
        json!({}),
    );
    assert_eq!(st, StatusCode::ACCEPTED, "{job}");
    let job = job["id"].as_str().unwrap().to_string();
    let (st, v) = c.get(
        &srv,
        "/api/v1/identify/{id}",
        &format!("/api/v1/identify/{job}"),
    );
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, v) = c.post(
        &srv,
        "/api/v1/identify/{id}/cancel",
        &format!("/api/v1/identify/{job}/cancel"),
        json!({}),
    );
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(
        c.get(&srv, "/api/v1/identify/{id}", "/api/v1/identify/nope")
            .0,
        StatusCode::NOT_FOUND
    );
    let (st, v) = c.post(
        &srv,
        ident,
        &format!("/api/v1/runs/{run_id}/identify"),
        json!({}),
    );
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");

    // Imports: a file recorded elsewhere becomes a run; a malformed one names its line.
    let imp = "/api/v1/runs/import";
    let (st, v) = c.raw(
        &srv,
        "POST",
        imp,
        imp,
        "text/csv",
        "time,pos1,pos2,vel1,vel2,tau_con1,tau_con2\n0,0,0,0,0,0.1,0\n0.004,0.01,0,0,0,0.1,0.02\n",
    );
    assert_eq!(st, StatusCode::CREATED, "{v}");
    assert_eq!(v["kind"], "imported");
    let (st, v) = c.raw(&srv, "POST", imp, imp, "text/csv", "time,pos1\n0,x\n");
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{v}");
    assert_eq!(field_of(&v), "csv");
    let (st, _) = c.raw(&srv, "POST", imp, imp, "application/json", "{}");
    assert_eq!(st, StatusCode::UNSUPPORTED_MEDIA_TYPE);

    // Rigs: an emulated device registered, listed, connected, deleted; and the REST e-stop
    // of a running session.
    let emu = pendulab_test_support::emulator::Emulator::start(&[]).unwrap();
    let devices = "/api/v1/devices";
    let device = "/api/v1/devices/{id}";
    let (st, d) = c.post(&srv, devices, devices, json!({"url": emu.url}));
    assert_eq!(st, StatusCode::CREATED, "{d}");
    let dev = format!("{devices}/{}", d["id"].as_str().unwrap());
    let (st, _) = c.post(&srv, devices, devices, json!({"url": "tcp://nowhere"}));
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(c.get(&srv, devices, devices).0, StatusCode::OK);
    assert_eq!(
        c.get(&srv, device, "/api/v1/devices/no-such-device").0,
        StatusCode::NOT_FOUND
    );
    pendulab_test_support::wait_for(std::time::Duration::from_secs(10), || {
        Ok((c.get(&srv, device, &dev).1["link"] == "up").then_some(()))
    })
    .unwrap();
    let connect = "/api/v1/devices/{id}/connect";
    let (st, v) = c.post(&srv, connect, &format!("{dev}/connect"), json!({}));
    assert_eq!(st, StatusCode::OK, "{v}");
    let (st, run) = c.post(
        &srv,
        sessions,
        sessions,
        json!({"maneuver": {"duration_s": 60.0}}),
    );
    assert_eq!(st, StatusCode::CREATED, "{run}");
    let run = format!("{sessions}/{}", run["id"].as_str().unwrap());
    // devices: a lease (an empty body asks for 15 minutes), its booking, its release.
    let lease = "/api/v1/devices/{id}/lease";
    let r = srv.post_raw(&format!("{dev}/lease"), Vec::new()).unwrap();
    let (st, l) = c.check("POST", lease, r);
    assert_eq!(
        (st, l["position"].as_u64()),
        (StatusCode::OK, Some(0)),
        "{l}"
    );
    let (st, _) = c.post(
        &srv,
        lease,
        &format!("{dev}/lease"),
        json!({"minutes": 999}),
    );
    assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY);
    assert_eq!(
        c.get(&srv, lease, &format!("{dev}/lease")).0,
        StatusCode::OK
    );
    let r = srv.delete(&format!("{dev}/lease")).unwrap();
    assert_eq!(c.check("DELETE", lease, r).0, StatusCode::OK);
    let r = srv.delete(&format!("{dev}/lease")).unwrap();
    assert_eq!(c.check("DELETE", lease, r).0, StatusCode::NOT_FOUND);
    let estop = "/api/v1/sessions/{id}/estop";
    assert_eq!(
        c.post(&srv, estop, &format!("{run}/estop"), json!({})).0,
        StatusCode::CONFLICT,
        "nothing to stop while idle"
    );
    assert_eq!(
        c.post(
            &srv,
            "/api/v1/sessions/{id}/start",
            &format!("{run}/start"),
            json!({})
        )
        .0,
        StatusCode::OK
    );
    let (st, v) = c.post(&srv, estop, &format!("{run}/estop"), json!({}));
    assert_eq!(
        (st, v["reason"].as_str()),
        (StatusCode::OK, Some("e-stop")),
        "{v}"
    );
    let r = srv.delete(&run).unwrap();
    assert_eq!(c.check("DELETE", s, r).0, StatusCode::NO_CONTENT);
    let r = srv.delete(&dev).unwrap();
    assert_eq!(c.check("DELETE", device, r).0, StatusCode::NO_CONTENT);
    let r = srv.delete(&dev).unwrap();
    assert_eq!(c.check("DELETE", device, r).0, StatusCode::NOT_FOUND);

    // The session limit, then deletion.
    assert_eq!(
        c.post(&srv, sessions, sessions, json!({})).0,
        StatusCode::CREATED
    );
    assert_eq!(
        c.post(&srv, sessions, sessions, json!({})).0,
        StatusCode::CREATED
    );
    let (st, p) = c.post(&srv, sessions, sessions, json!({}));
    assert_eq!(
        (st, p["status"].as_u64()),
        (StatusCode::TOO_MANY_REQUESTS, Some(429))
    );
    let del = |c: &mut Contract, path: &str| {
        let r = srv.delete(path).unwrap();
        c.check("DELETE", s, r).0
    };
    assert_eq!(del(&mut c, &one), StatusCode::NO_CONTENT);
    assert_eq!(del(&mut c, &one), StatusCode::NOT_FOUND);

    // studies: create (202), get until done, list, results in both formats, the events
    // route without an upgrade, cancel of an ended study (no change); errors name the field.
    let studies = "/api/v1/studies";
    let study = "/api/v1/studies/{id}";
    let (st, made) = c.post(
        &srv,
        studies,
        studies,
        json!({"base": {"maneuver": {"duration_s": 0.5}},
               "axes": [{"param": "m2", "values": [0.3, 0.5]}]}),
    );
    assert_eq!(st, StatusCode::ACCEPTED, "{made}");
    let sid = format!("{studies}/{}", made["id"].as_str().unwrap());
    let (st, p) = c.post(&srv, studies, studies, json!({"seeds_per_point": 0}));
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "seeds_per_point")
    );
    let (st, _) = c.raw(&srv, "POST", studies, studies, "application/json", "x");
    assert_eq!(st, StatusCode::BAD_REQUEST);
    pendulab_test_support::wait_for(std::time::Duration::from_secs(60), || {
        Ok((c.get(&srv, study, &sid).1["progress"]["state"] == "done").then_some(()))
    })
    .unwrap();
    assert_eq!(
        c.get(&srv, study, &format!("{studies}/{MISSING}")).0,
        StatusCode::NOT_FOUND
    );
    let (st, page) = c.get(&srv, studies, "/api/v1/studies?limit=5");
    assert_eq!((st, page["total"].as_u64()), (StatusCode::OK, Some(1)));
    assert_eq!(
        c.get(&srv, studies, "/api/v1/studies?limit=0").0,
        StatusCode::BAD_REQUEST
    );
    let results = "/api/v1/studies/{id}/results";
    for format in ["csv", "json"] {
        let (st, body) = c.get(&srv, results, &format!("{sid}/results?format={format}"));
        assert_eq!(st, StatusCode::OK, "{format}");
        if format == "json" {
            assert_eq!(body.as_array().map(Vec::len), Some(2));
        }
    }
    assert_eq!(
        c.get(&srv, results, &format!("{sid}/results?format=xml")).0,
        StatusCode::BAD_REQUEST
    );
    assert_eq!(
        c.get(&srv, results, &format!("{studies}/{MISSING}/results"))
            .0,
        StatusCode::NOT_FOUND
    );
    let events = "/api/v1/studies/{id}/events";
    assert_eq!(
        c.get(&srv, events, &format!("{sid}/events")).0,
        StatusCode::UPGRADE_REQUIRED
    );
    assert_eq!(
        c.get(&srv, events, &format!("{studies}/{MISSING}/events"))
            .0,
        StatusCode::NOT_FOUND
    );
    let cancel = "/api/v1/studies/{id}/cancel";
    let (st, v) = c.post(&srv, cancel, &format!("{sid}/cancel"), json!({}));
    assert_eq!(
        (st, v["progress"]["state"].as_str()),
        (StatusCode::OK, Some("done"))
    );
    assert_eq!(
        c.post(
            &srv,
            cancel,
            &format!("{studies}/{MISSING}/cancel"),
            json!({})
        )
        .0,
        StatusCode::NOT_FOUND
    );

    // access: tokens and whoami, and the refusals every protected operation documents.
    let tokens = "/api/v1/tokens";
    let token = "/api/v1/tokens/{id}";
    let (st, made) = c.post(
        &srv,
        tokens,
        tokens,
        json!({"name": "obs", "role": "observer", "expires_in_s": 3600}),
    );
    assert_eq!(st, StatusCode::CREATED, "{made}");
    let (st, p) = c.post(
        &srv,
        tokens,
        tokens,
        json!({"name": "", "role": "observer"}),
    );
    assert_eq!(
        (st, field_of(&p)),
        (StatusCode::UNPROCESSABLE_ENTITY, "name")
    );
    assert_eq!(c.get(&srv, tokens, tokens).0, StatusCode::OK);
    let (st, me) = c.get(&srv, "/api/v1/whoami", "/api/v1/whoami");
    assert_eq!((st, me["role"].as_str()), (StatusCode::OK, Some("admin")));
    let observer = srv.as_token(made["token"].as_str());
    let r = observer.post(sessions, &json!({})).unwrap();
    assert_eq!(c.check("POST", sessions, r).0, StatusCode::FORBIDDEN);
    let r = srv.as_token(None).get(sessions).unwrap();
    assert_eq!(c.check("GET", sessions, r).0, StatusCode::UNAUTHORIZED);
    let gone = format!("{tokens}/{}", made["id"].as_str().unwrap());
    let r = srv.delete(&gone).unwrap();
    assert_eq!(c.check("DELETE", token, r).0, StatusCode::NO_CONTENT);
    let r = srv.delete(&gone).unwrap();
    assert_eq!(c.check("DELETE", token, r).0, StatusCode::NOT_FOUND);

    c.assert_complete();
}

#[test]
fn patch_changes_one_field_and_nothing_on_error() {
    let _s = serial();
    let dir = TempDir::new("patch").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let (st, info) = pendulab_test_support::json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"maneuver": {"duration_s": 60.0}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{info}");
    let one = format!("/api/v1/sessions/{}", info["id"].as_str().unwrap());
    let patch =
        |body: Value| pendulab_test_support::json_of(srv.patch(&one, &body).unwrap()).unwrap();
    let before = info["config"].clone();

    // One field changes; everything else stays, including the pacing.
    let (st, v) = patch(json!({"params": {"m2": 0.1}, "real_time_factor": 2.0}));
    assert_eq!(st, StatusCode::OK, "{v}");
    let mut expected = before.clone();
    expected["params"]["m2"] = json!(0.1);
    assert_eq!(v["config"], expected);
    assert_eq!(v["real_time_factor"], 2.0);

    // A controller of another kind replaces the controller; null removes a member.
    let (st, v) = patch(json!({"controller": {"kind": "lqr", "rho": 10.0}}));
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(
        v["config"]["controller"],
        json!({"kind": "lqr", "rho": 10.0, "eta": 10.0})
    );
    let (st, v) = patch(json!({"loop": {"u_max": 5.0}}));
    assert_eq!(
        (st, &v["config"]["loop"]["u_max"]),
        (StatusCode::OK, &json!(5.0))
    );
    let (st, v) = patch(json!({"loop": {"u_max": null}}));
    assert_eq!(st, StatusCode::OK);
    assert!(v["config"]["loop"].get("u_max").is_none(), "{v}");

    // Invalid, validated whole: 422 naming the field, and nothing changed.
    let now = pendulab_test_support::json_of(srv.get(&one).unwrap())
        .unwrap()
        .1;
    for (body, field) in [
        (
            json!({"params": {"m2": -1.0}, "sensor": {"seed": 3}}),
            "params.m2",
        ),
        (json!({"params": {"mass": 1.0}}), "params.mass"),
        (
            json!({"loop": {"ts": 0.0005}, "controller": {"kind": "external"}}),
            "controller.deadline_us",
        ),
        (json!({"real_time_factor": 0}), "real_time_factor"),
        (json!({"plant": "device"}), "plant"),
    ] {
        let (st, p) = patch(body.clone());
        assert_eq!(st, StatusCode::UNPROCESSABLE_ENTITY, "{body}: {p}");
        assert_eq!(field_of(&p), field, "{body}: {p}");
        assert_eq!(
            pendulab_test_support::json_of(srv.get(&one).unwrap())
                .unwrap()
                .1,
            now,
            "{body}"
        );
    }

    // While running: only the final θ1 may change.
    let (st, _) =
        pendulab_test_support::json_of(srv.post(&format!("{one}/start"), &json!({})).unwrap())
            .unwrap();
    assert_eq!(st, StatusCode::OK);
    for body in [
        json!({"params": {"m2": 0.2}}),
        json!({"real_time_factor": 1.0}),
        json!({"maneuver": {"duration_s": 30.0}}),
    ] {
        let (st, p) = patch(body.clone());
        assert_eq!(st, StatusCode::CONFLICT, "{body}: {p}");
        assert_eq!(p["state"], "running");
    }
    let (st, v) = patch(json!({"maneuver": {"final": [2.0, 0.0, FRAC_PI_2, 0.0]}}));
    assert_eq!(st, StatusCode::OK, "{v}");
    assert_eq!(v["config"]["maneuver"]["final"][0], 2.0);
    assert_eq!(v["state"], "running");
    let (st, _) =
        pendulab_test_support::json_of(srv.post(&format!("{one}/stop"), &json!({})).unwrap())
            .unwrap();
    assert_eq!(st, StatusCode::OK);
}

#[test]
fn every_operation_with_a_body_documents_the_415_a_missing_content_type_gets() {
    let _s = serial();
    let dir = TempDir::new("contract-415").unwrap();
    let srv = Server::start(&dir.path().join("data")).unwrap();
    let doc: Value = srv.get("/api/v1/openapi.json").unwrap().json().unwrap();
    let mut with_body = 0;
    for (path, item) in doc["paths"].as_object().unwrap() {
        for (method, op) in item.as_object().unwrap() {
            if op.get("requestBody").is_some() {
                with_body += 1;
                assert!(
                    op["responses"].get("415").is_some(),
                    "{method} {path} takes a body but does not list 415"
                );
            }
        }
    }
    assert!(with_body > 10, "only {with_body} operations with a body");
    // As a client that forgot the header would send them.
    for path in [
        "/api/v1/sessions",
        "/api/v1/runs/simulate",
        "/api/v1/devices",
    ] {
        let resp = srv.request("POST", path).unwrap();
        assert_eq!(
            resp.status(),
            StatusCode::UNSUPPORTED_MEDIA_TYPE,
            "POST {path}"
        );
        let problem: Value = resp.json().unwrap();
        assert_eq!(problem["status"], 415, "{problem}");
        assert!(
            problem["detail"].as_str().unwrap().contains("Content-Type"),
            "{problem}"
        );
    }
}
