//! The contract: OpenAPI coverage, health, metrics.

use pendulab_test_support::{json, json_of, Server, StatusCode, TempDir};

use crate::serial;

#[test]
fn openapi_documents_every_served_route() {
    let _s = serial();
    let dir = TempDir::new("openapi").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let (st, doc) = json_of(srv.get("/api/v1/openapi.json").unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK);
    assert!(doc["openapi"].as_str().unwrap().starts_with("3."));
    let paths = doc["paths"].as_object().unwrap();
    // Every documented operation is served: a fake id gets a 404 *problem* for the
    // session or run, never the router's "no such route".
    let mut count = 0;
    for (path, item) in paths {
        for (method, op) in item.as_object().unwrap() {
            count += 1;
            assert!(op["responses"].is_object(), "{method} {path}");
            let p = path.replace("{id}", "00000000-0000-0000-0000-000000000000");
            let resp = srv.request(&method.to_uppercase(), &p).unwrap();
            let status = resp.status();
            let body = resp.text().unwrap();
            assert!(
                !body.contains("(no such route)"),
                "{method} {path} documented but not served"
            );
            assert_ne!(status, StatusCode::METHOD_NOT_ALLOWED, "{method} {path}");
        }
    }
    // And the served routes the issue names are all documented.
    for (m, p) in [
        ("post", "/api/v1/sessions"),
        ("get", "/api/v1/sessions"),
        ("get", "/api/v1/sessions/{id}"),
        ("delete", "/api/v1/sessions/{id}"),
        ("put", "/api/v1/sessions/{id}/params"),
        ("put", "/api/v1/sessions/{id}/controller"),
        ("put", "/api/v1/sessions/{id}/maneuver"),
        ("put", "/api/v1/sessions/{id}/sensor"),
        ("put", "/api/v1/sessions/{id}/loop"),
        ("post", "/api/v1/sessions/{id}/start"),
        ("post", "/api/v1/sessions/{id}/stop"),
        ("post", "/api/v1/sessions/{id}/pause"),
        ("post", "/api/v1/sessions/{id}/resume"),
        ("post", "/api/v1/sessions/{id}/reset"),
        ("get", "/api/v1/sessions/{id}/state"),
        ("get", "/api/v1/sessions/{id}/stats"),
        ("get", "/api/v1/sessions/{id}/analysis"),
        ("post", "/api/v1/analysis"),
        ("post", "/api/v1/runs/simulate"),
        ("post", "/api/v1/runs/import"),
        ("get", "/api/v1/runs"),
        ("get", "/api/v1/runs/{id}"),
        ("get", "/api/v1/runs/{id}/samples"),
        ("get", "/healthz"),
        ("get", "/metrics"),
        ("get", "/api/v1/openapi.json"),
        ("get", "/api/v1/sessions/{id}/stream"),
        ("get", "/foxglove"),
        ("patch", "/api/v1/sessions/{id}"),
        ("get", "/api/v1/presets"),
        ("get", "/api/v1/presets/{name}"),
        ("post", "/api/v1/devices"),
        ("get", "/api/v1/devices"),
        ("get", "/api/v1/devices/{id}"),
        ("delete", "/api/v1/devices/{id}"),
        ("post", "/api/v1/devices/{id}/connect"),
        ("post", "/api/v1/sessions/{id}/estop"),
        ("post", "/api/v1/tokens"),
        ("get", "/api/v1/tokens"),
        ("delete", "/api/v1/tokens/{id}"),
        ("get", "/api/v1/whoami"),
        ("post", "/api/v1/devices/{id}/lease"),
        ("get", "/api/v1/devices/{id}/lease"),
        ("delete", "/api/v1/devices/{id}/lease"),
        ("post", "/api/v1/studies"),
        ("get", "/api/v1/studies"),
        ("get", "/api/v1/studies/{id}"),
        ("post", "/api/v1/studies/{id}/cancel"),
        ("get", "/api/v1/studies/{id}/results"),
        ("get", "/api/v1/studies/{id}/events"),
    ] {
        assert!(
            doc["paths"][p][m].is_object(),
            "{m} {p} missing from the OpenAPI document"
        );
    }
    assert_eq!(count, 55);
    for name in [
        "RunConfig",
        "PendulumParams",
        "ControllerSpec",
        "Problem",
        "SessionInfo",
        "RunInfo",
        "Sample",
    ] {
        assert!(
            doc["components"]["schemas"][name].is_object(),
            "schema {name}"
        );
    }
    assert!(doc["components"]["schemas"]["PendulumParams"]["properties"]["m1"].is_object());
}

#[test]
fn no_rt_turns_real_time_off() {
    let _s = serial();
    let dir = TempDir::new("no-rt").unwrap();
    let srv = Server::start_with(dir.path(), &["--no-rt"]).unwrap();
    let (st, h) = json_of(srv.get("/healthz").unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK);
    let rt = &h["rt"];
    assert_eq!(rt["policy"], "other", "{rt}");
    assert_eq!(rt["priority"], 0, "{rt}");
    assert_eq!(rt["requested_priority"], 0, "{rt}");
    assert_eq!(rt["mlockall"], false, "{rt}");
    assert!(rt.get("warning").is_none(), "nothing was refused: {rt}");
    // `auto` pins only under FIFO.
    assert_eq!(rt["shard_cpus"], json!([]), "{rt}");
}

/// The CPUs a thread may run on, from its `status` under `/proc`.
fn allowed_cpus(status: &str) -> Vec<usize> {
    let list = status
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap_or("")
        .trim()
        .to_string();
    let mut cpus = Vec::new();
    for part in list.split(',').filter(|p| !p.is_empty()) {
        let (a, b) = part.split_once('-').unwrap_or((part, part));
        cpus.extend(a.parse::<usize>().unwrap()..=b.parse::<usize>().unwrap());
    }
    cpus
}

#[test]
fn the_shard_gets_a_cpu_of_its_own_by_default_and_none_says_unpinned() {
    let _s = serial();
    let mine = allowed_cpus(&std::fs::read_to_string("/proc/self/status").unwrap());
    let dir = TempDir::new("rt-cpus").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let rt = json_of(srv.get("/healthz").unwrap()).unwrap().1["rt"].clone();
    let text = srv.get("/metrics").unwrap().text().unwrap();
    if rt["policy"] == "fifo" && mine.len() >= 2 {
        // Under FIFO on two or more CPUs: the shard on the first, the rest of the server
        // (the async runtime among it) on the others.
        assert_eq!(rt["shard_cpus"], json!([mine[0]]), "{rt}");
        assert!(
            text.lines()
                .any(|l| l.starts_with("pendulab_rt_pinned{") && l.ends_with(" 1")),
            "{text}"
        );
        let pid = srv.pid().unwrap();
        let mut http = 0;
        for task in std::fs::read_dir(format!("/proc/{pid}/task")).unwrap() {
            let task = task.unwrap().path();
            let comm = std::fs::read_to_string(task.join("comm")).unwrap_or_default();
            if comm.trim() == "pendulab-http" {
                let status = std::fs::read_to_string(task.join("status")).unwrap();
                let cpus = allowed_cpus(&status);
                assert!(!cpus.contains(&mine[0]), "{comm}: {cpus:?}");
                http += 1;
            }
        }
        assert!(http > 0, "no pendulab-http thread in /proc/{pid}/task");
    } else {
        assert_eq!(rt["shard_cpus"], json!([]), "{rt}");
    }
    drop(srv);
    let dir = TempDir::new("rt-cpus-none").unwrap();
    let srv = Server::start_with(dir.path(), &["--rt-cpus", "none"]).unwrap();
    let rt = json_of(srv.get("/healthz").unwrap()).unwrap().1["rt"].clone();
    assert_eq!(rt["shard_cpus"], json!([]), "{rt}");
    drop(srv);
    // A CPU the process may not use: refused at start, naming the option.
    let dir = TempDir::new("rt-cpus-bad").unwrap();
    let out = std::process::Command::new(pendulab_test_support::server_binary().unwrap())
        .args([
            "--listen",
            "127.0.0.1:0",
            "--no-zenoh",
            "--rt-cpus",
            "4000",
            "--data-dir",
        ])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("rt_cpus"), "{err}");
}

#[test]
fn health_and_metrics() {
    let _s = serial();
    let dir = TempDir::new("metrics").unwrap();
    let srv = Server::start_with(dir.path(), &["--node", "rig-7"]).unwrap();
    let (st, h) = json_of(srv.get("/healthz").unwrap()).unwrap();
    assert_eq!(st, StatusCode::OK);
    assert_eq!(h["status"], "ok");
    assert_eq!(h["node"], "rig-7");
    // Real time is asked for by default: granted (this CI runs as root), or one warning
    // that says why not.
    let rt = &h["rt"];
    assert_eq!(rt["requested_priority"], 50, "{rt}");
    assert!(
        rt["policy"] == "fifo" || rt["warning"].is_string(),
        "granted or explained: {rt}"
    );
    let _ = srv.post("/api/v1/sessions", &json!({})).unwrap();
    let _ = srv.get("/api/v1/sessions/nope").unwrap();
    let text = srv.get("/metrics").unwrap().text().unwrap();
    assert!(
        text.contains("pendulab_sessions{node=\"rig-7\",state=\"idle\"} 1"),
        "{text}"
    );
    assert!(text.contains("pendulab_rt_deadline_misses_total"), "{text}");
    assert!(text.contains("pendulab_telemetry_drops_total"), "{text}");
    let fifo = if h["rt"]["policy"] == "fifo" { 1 } else { 0 };
    assert!(
        text.contains(&format!("pendulab_rt_fifo{{node=\"rig-7\"}} {fifo}")),
        "{text}"
    );
    assert!(
        text.contains("pendulab_rt_mlockall{node=\"rig-7\"}"),
        "{text}"
    );
    assert!(
        text.contains("route=\"/api/v1/sessions\",method=\"POST\",status=\"201\"} 1"),
        "{text}"
    );
    assert!(
        text.contains("route=\"/api/v1/sessions/{id}\",method=\"GET\",status=\"404\"} 1"),
        "{text}"
    );
}

#[test]
fn sessions_are_listed_a_page_at_a_time() {
    let _s = serial();
    let dir = TempDir::new("api-pages").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let mut ids = Vec::new();
    for _ in 0..3 {
        let (st, v) = json_of(srv.post("/api/v1/sessions", &json!({})).unwrap()).unwrap();
        assert_eq!(st, StatusCode::CREATED, "{v}");
        ids.push(v["id"].as_str().unwrap().to_string());
    }
    let page = |q: &str| json_of(srv.get(&format!("/api/v1/sessions{q}")).unwrap()).unwrap();
    let (st, v) = page("?limit=2");
    assert_eq!(st, StatusCode::OK);
    assert_eq!(v["total"], 3);
    let first: Vec<&str> = v["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["id"].as_str().unwrap())
        .collect();
    let (_, v) = page("?limit=2&offset=2");
    let rest: Vec<&str> = v["sessions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["id"].as_str().unwrap())
        .collect();
    let mut seen: Vec<String> = first.iter().chain(&rest).map(|s| s.to_string()).collect();
    seen.sort();
    ids.sort();
    assert_eq!(seen, ids, "two pages hold every session once");
    assert_eq!(page("?offset=99").1["sessions"], json!([]));
    for bad in ["?limit=0", "?limit=1001", "?offset=-1", "?page=2"] {
        let (st, p) = page(bad);
        assert_eq!(st, StatusCode::BAD_REQUEST, "{bad}: {p}");
        assert_eq!(p["status"], 400);
    }
}
