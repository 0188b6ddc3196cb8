//! zenoh's own access control in front of the lab, with the shipped files: a router opened
//! here from `docker/zenoh-router.json5` (user/password from `docker/zenoh-users.txt`, then
//! an ACL by user name), a rig joining it with `docker/zenoh-rig-a.json5`, and clients with
//! `docker/zenoh-operator.json5` (the lab's: its e-stop stops the run) and
//! `docker/zenoh-viewer.json5` (authenticated, but the ACL drops its puts: the run keeps
//! running). Loopback, free ports, scouting off, every wait bounded.

use std::process::Stdio;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use ::zenoh::Wait as _;
use pendulab_protocol::keys;
use pendulab_test_support::zenoh_peer::{self, docker_file, endpoint, free_port};
use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::serial;

const WAIT: Duration = Duration::from_secs(20);
/// How long a refused handshake may take to be refused.
const OPEN: Duration = Duration::from_secs(10);

/// The shipped router configuration on `listen`, reading the shipped users file.
fn router(listen: &str) -> ::zenoh::Session {
    let path = docker_file("zenoh-router.json5");
    let mut c = ::zenoh::Config::from_file(&path).unwrap();
    let users = docker_file("zenoh-users.txt");
    for (k, v) in [
        ("listen/endpoints", json!([listen])),
        (
            "transport/auth/usrpwd/dictionary_file",
            json!(users.to_str().unwrap()),
        ),
    ] {
        c.insert_json5(k, &v.to_string()).unwrap();
    }
    zenoh_peer::open_within(c, OPEN).unwrap()
}

fn client(file: &str, connect: &str) -> ::zenoh::Session {
    zenoh_peer::client_with(Some(&docker_file(file)), connect, OPEN).unwrap()
}

/// A value of a shipped zenoh file, as JSON.
fn file_value(file: &str, key: &str) -> Value {
    let c = ::zenoh::Config::from_file(docker_file(file)).unwrap();
    serde_json::from_str(&c.get_json(key).unwrap()).unwrap()
}

fn session_state(srv: &Server, id: &str) -> Value {
    json_of(srv.get(&format!("/api/v1/sessions/{id}")).unwrap())
        .unwrap()
        .1
}

/// Waits for the liveliness token `key` as `z` sees it (history on).
fn wait_token(z: &::zenoh::Session, key: &str) {
    let live = z
        .liveliness()
        .declare_subscriber(key)
        .history(true)
        .wait()
        .unwrap();
    assert!(live.recv_timeout(WAIT).unwrap().is_some(), "no token {key}");
}

/// Runs a `pendulab` command to its end (killed after `timeout`): success, stdout and
/// stderr.
fn run_cli(mut cmd: std::process::Command, timeout: Duration) -> (bool, String, String) {
    let mut child = cmd
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let read_all = |mut r: Box<dyn std::io::Read + Send>| {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let mut s = String::new();
            let _ = r.read_to_string(&mut s);
            let _ = tx.send(s);
        });
        rx
    };
    let out = read_all(Box::new(child.stdout.take().unwrap()));
    let err = read_all(Box::new(child.stderr.take().unwrap()));
    let deadline = Instant::now() + timeout;
    let status = loop {
        if let Some(st) = child.try_wait().unwrap() {
            break st;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("the CLI did not finish within {timeout:?}");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let text =
        |rx: mpsc::Receiver<String>| rx.recv_timeout(Duration::from_secs(5)).unwrap_or_default();
    (status.success(), text(out), text(err))
}

/// The viewer's e-stop (exact key and a wildcard over it) is dropped, the operator's
/// reference and e-stop pass: asserted on the run and on what `tapped` (a lab client's
/// subscriber on the session's `cmd/**`) got from the router.
fn viewer_refused_operator_obeyed(
    srv: &Server,
    node: &str,
    id: &str,
    viewer: &::zenoh::Session,
    operator: &::zenoh::Session,
    tapped: &::zenoh::pubsub::Subscriber<
        ::zenoh::handlers::FifoChannelHandler<::zenoh::sample::Sample>,
    >,
) {
    // The viewer's e-stop, on the exact key and on a wildcard that covers it.
    let estop = keys::cmd(node, id, keys::Cmd::Estop);
    viewer
        .put(&estop, r#"{"reason":"viewer-estop"}"#)
        .wait()
        .unwrap();
    viewer
        .put("**", r#"{"reason":"viewer-wildcard"}"#)
        .wait()
        .unwrap();
    // Then the operator's reference: once the session shows it, a put sent before it
    // from the same router would have arrived too.
    operator
        .put(
            keys::cmd(node, id, keys::Cmd::Reference),
            r#"{"theta1":0.8}"#,
        )
        .wait()
        .unwrap();
    wait_for(WAIT, || {
        let s = session_state(srv, id);
        Ok((s["config"]["maneuver"]["final"][0] == 0.8).then_some(()))
    })
    .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let s = session_state(srv, id);
    assert_eq!(
        s["state"], "running",
        "the viewer's e-stop got through: {s}"
    );

    operator
        .put(&estop, r#"{"reason":"operator-estop"}"#)
        .wait()
        .unwrap();
    let s = wait_for(WAIT, || {
        let s = session_state(srv, id);
        Ok((s["state"] != "running").then_some(s))
    })
    .unwrap();
    assert_eq!(s["state"], "stopped", "{s}");
    assert_eq!(s["reason"], "e-stop", "{s}");

    // What the router forwarded: the operator's two puts, none of the viewer's.
    let mut seen = Vec::new();
    let deadline = Instant::now() + WAIT;
    while !seen.iter().any(|p: &String| p.contains("operator-estop")) {
        match tapped.recv_deadline(deadline).unwrap() {
            Some(sample) => seen.push(sample.payload().try_to_string().unwrap().into_owned()),
            None => panic!("the tap saw {seen:?}, not the operator's e-stop"),
        }
    }
    while let Ok(Some(sample)) = tapped.recv_timeout(Duration::from_millis(300)) {
        seen.push(sample.payload().try_to_string().unwrap().into_owned());
    }
    assert_eq!(seen.len(), 2, "{seen:?}");
    assert!(seen.iter().all(|p| !p.contains("viewer")), "{seen:?}");
}

#[test]
fn the_routers_acl_lets_the_labs_estop_through_and_drops_a_viewers() {
    let _s = serial();
    let router_ep = endpoint(free_port().unwrap());
    let router = router(&router_ep);

    // Lock 1, user/password: without a user, or with a wrong password, the router
    // refuses the connection itself.
    let anonymous = zenoh_peer::client_with(None, &router_ep, OPEN);
    assert!(
        anonymous.is_err(),
        "a client without a user joined the router"
    );
    let dir = TempDir::new("zenoh-acl").unwrap();
    let wrong = dir.path().join("wrong-password.json5");
    std::fs::write(
        &wrong,
        r#"{ transport: { auth: { usrpwd: { user: "operator", password: "not-it" } } } }"#,
    )
    .unwrap();
    assert!(
        zenoh_peer::client_with(Some(&wrong), &router_ep, OPEN).is_err(),
        "a client with a wrong password joined the router"
    );

    // The rig: the shipped rig-a file (its user and password) on top of the flags, the
    // log at debug, where zenoh prints its whole configuration unless the server caps it.
    let rig_ep = endpoint(free_port().unwrap());
    let log = dir.path().join("server.log");
    let rig_config = docker_file("zenoh-rig-a.json5");
    let srv = Server::start_logged_at(
        dir.path(),
        &[
            "--node",
            "rig-a",
            "--zenoh-config",
            rig_config.to_str().unwrap(),
            "--zenoh-connect",
            &router_ep,
            "--zenoh-listen",
            &rig_ep,
        ],
        &log,
        "debug",
    )
    .unwrap();
    let (st, v) = json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"maneuver": {"duration_s": 120.0}, "commands": {"zenoh": true}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();

    let operator = client("zenoh-operator.json5", &router_ep);
    let viewer = client("zenoh-viewer.json5", &router_ep);
    // A second lab client taps the session's commands as the router forwards them: what
    // the router dropped reaches nobody, and what it passed shows up here.
    let tap = client("zenoh-operator.json5", &router_ep);
    let tapped = tap
        .declare_subscriber(format!("pendulab/rig-a/sessions/{id}/cmd/**"))
        .wait()
        .unwrap();
    // The viewer is in and reads through the router: the session's token and state.
    wait_token(&viewer, &keys::session("rig-a", &id));
    wait_token(&operator, &keys::session("rig-a", &id));
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let state =
        zenoh_peer::query(&viewer, &keys::state("rig-a", &id), Duration::from_secs(5)).unwrap();
    assert_eq!(state.len(), 1, "the viewer's query got {state:?}");

    // Nobody goes around the router: the rig, having a user, asks every node that
    // connects to it for one, and knows none (a client without a user reaches a rig
    // that has none, as in the other zenoh tests).
    assert!(
        zenoh_peer::client_with(None, &rig_ep, OPEN).is_err(),
        "a client without a user connected to the rig directly, past the router's ACL"
    );

    // The CLI joins with a shipped client file: the viewer watches the lab's telemetry.
    let viewer_file = docker_file("zenoh-viewer.json5");
    let mut watch = srv.cli().unwrap();
    watch
        .args(["watch", &id, "--server", &srv.base, "--transport", "zenoh"])
        .args(["--zenoh-config", viewer_file.to_str().unwrap()])
        .args([
            "--zenoh-connect",
            &router_ep,
            "--count",
            "3",
            "--batch-hz",
            "50",
        ]);
    let (ok, out, err) = run_cli(watch, Duration::from_secs(30));
    assert!(ok, "{out}{err}");
    let frames = out.lines().filter(|l| l.starts_with("seq ")).count();
    assert_eq!(frames, 3, "{out}");
    // Without the file the CLI has no user, and the router turns it away.
    let mut watch = srv.cli().unwrap();
    watch
        .args(["watch", &id, "--server", &srv.base, "--transport", "zenoh"])
        .args(["--zenoh-connect", &router_ep, "--count", "3"]);
    let (ok, out, err) = run_cli(watch, Duration::from_secs(30));
    assert!(
        !ok,
        "a CLI without a user watched through the router: {out}"
    );
    assert!(err.contains("zenoh: connecting to"), "{err}");

    viewer_refused_operator_obeyed(&srv, "rig-a", &id, &viewer, &operator, &tapped);

    drop(tapped);
    for z in [tap, viewer, operator] {
        z.close().wait().unwrap();
    }
    assert!(srv.terminate().unwrap());
    router.close().wait().unwrap();

    // The rig's log: the lab's e-stop is there, nothing of the viewer's (not even a
    // refused wildcard), and never the rig's password, even at debug.
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("operator-estop"), "{text}");
    assert!(!text.contains("viewer-"), "{text}");
    assert!(!text.contains("wildcard key"), "{text}");
    let password = file_value("zenoh-rig-a.json5", "transport/auth/usrpwd/password");
    let password = password.as_str().unwrap();
    assert!(!password.is_empty());
    assert!(
        !text.contains(password),
        "the rig's zenoh password is in its log"
    );
}

#[test]
fn a_lone_server_with_the_router_file_as_its_config_enforces_the_same_acl() {
    let _s = serial();
    // A lab of one machine without zenohd: the server is the router, from the shipped
    // file (only the users file's path differs: the shipped one is the container's).
    let dir = TempDir::new("zenoh-acl-solo").unwrap();
    let shipped = std::fs::read_to_string(docker_file("zenoh-router.json5")).unwrap();
    let in_container = "/etc/zenoh/zenoh-users.txt";
    assert!(shipped.contains(in_container));
    let users = docker_file("zenoh-users.txt");
    let conf = dir.path().join("zenoh-router.json5");
    std::fs::write(
        &conf,
        shipped.replace(in_container, users.to_str().unwrap()),
    )
    .unwrap();
    let zep = endpoint(free_port().unwrap());
    let srv = Server::start_with(
        dir.path(),
        &[
            "--node",
            "solo",
            "--zenoh-config",
            conf.to_str().unwrap(),
            "--zenoh-listen",
            &zep,
        ],
    )
    .unwrap();
    assert!(
        zenoh_peer::client_with(None, &zep, OPEN).is_err(),
        "a client without a user joined the server's router"
    );
    let (st, v) = json_of(
        srv.post(
            "/api/v1/sessions",
            &json!({"maneuver": {"duration_s": 120.0}, "commands": {"zenoh": true}}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    let operator = client("zenoh-operator.json5", &zep);
    let viewer = client("zenoh-viewer.json5", &zep);
    let tap = client("zenoh-operator.json5", &zep);
    let tapped = tap
        .declare_subscriber(format!("pendulab/solo/sessions/{id}/cmd/**"))
        .wait()
        .unwrap();
    wait_token(&viewer, &keys::session("solo", &id));
    wait_token(&operator, &keys::session("solo", &id));
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    viewer_refused_operator_obeyed(&srv, "solo", &id, &viewer, &operator, &tapped);
    drop(tapped);
    for z in [tap, viewer, operator] {
        z.close().wait().unwrap();
    }
    assert!(srv.terminate().unwrap());
}
