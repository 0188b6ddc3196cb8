//! Identification's acceptance on a rig the host is not told: the device emulator runs a
//! hidden plant (every base parameter off by up to ±20 %, Coulomb friction, rotors behind
//! a gear, angle noise under the encoders' quantization, frames 1 ms late); the real
//! server excites it, identifies it over REST, redesigns the LQG on the result, and runs
//! the Table 1 maneuver on the rig again.
//!
//! Long by nature: the rig runs in real time, a 20 s excitation and two 12 s maneuvers
//! (about 50 s of wall time, bounded by every wait below). It needs the emulator to
//! stream at its 1 kHz: on a machine whose cores are taken by other work the emulator's
//! pacer falls behind, the loop reuses held measurements, and the run is no longer the
//! 1 kHz record the fit assumes; the test checks the rate first and says so. Run it with
//! `cargo test --workspace --test e2e -- --ignored identify_rig`.

use std::time::Duration;

use pendulab_control::identify::regressor::{base_of, CF1, CF2, N};
use pendulab_protocol::PendulumParams;
use pendulab_test_support::emulator::Emulator;
use pendulab_test_support::{json, json_of, wait_for, Server, StatusCode, TempDir, Value};

use crate::serial;

/// What the host designs on: Table 1 with its motors' gear and nominal rotors and dampers.
fn nominal() -> PendulumParams {
    PendulumParams {
        gr: 6.0,
        ir: 5e-5,
        d1: 0.005,
        d2: 0.002,
        ..PendulumParams::default()
    }
}

/// The rig: each of the nominal model's physical parameters off by a factor in
/// [0.8, 1.2] (written out, so the figures of the docs can be checked by hand), Coulomb
/// friction 0.05–0.2 N·m at each joint where the nominal model has none.
fn hidden() -> PendulumParams {
    let p = nominal();
    PendulumParams {
        m1: p.m1 * 1.12,
        m2: p.m2 * 0.87,
        r1: Some(p.com1() * 0.9),
        r2: Some(p.com2() * 0.9),
        i_o1: Some(p.inertia_o1() * 0.83),
        i_g2: Some(p.inertia_g2() * 1.18),
        d1: p.d1 * 1.2,
        d2: p.d2 * 0.85,
        ir: p.ir * 1.1,
        cf1: 0.12,
        cf2: 0.07,
        ..p
    }
}

/// Angle noise before the encoders' 4096-count quantization (rad).
const NOISE_STD_RAD: f64 = 2e-4;

/// `emulate-device` flags that make it the hidden rig, held at `initial` until enabled.
fn rig_flags(plant: &PendulumParams, initial: [f64; 4], seed: u64) -> Vec<String> {
    let mut flags = vec![
        "--noise-std".to_string(),
        NOISE_STD_RAD.to_string(),
        "--delay-ms".into(),
        "1".into(),
        "--seed".into(),
        seed.to_string(),
        "--torque-limit".into(),
        "5".into(),
    ];
    let p = serde_json::to_value(plant).unwrap();
    for (name, value) in p.as_object().unwrap() {
        flags.push("--set".into());
        flags.push(format!("{name}={value}"));
    }
    flags.push("--set".into());
    flags.push(format!("maneuver.initial={}", json!(initial)));
    flags
}

fn emulator(plant: &PendulumParams, initial: [f64; 4], seed: u64) -> Emulator {
    let flags = rig_flags(plant, initial, seed);
    let refs: Vec<&str> = flags.iter().map(String::as_str).collect();
    Emulator::start(&refs).unwrap()
}

fn add_device(srv: &Server, url: &str) -> String {
    // 50 ms: a debug server and a debug emulator share two cores; a stall of either must
    // not pass for a stale rig.
    let (st, v) = json_of(
        srv.post(
            "/api/v1/devices",
            &json!({"url": url, "max_measurement_age_ms": 50}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    let id = v["id"].as_str().unwrap().to_string();
    wait_for(Duration::from_secs(10), || {
        let (_, d) = json_of(srv.get(&format!("/api/v1/devices/{id}"))?)?;
        Ok((d["link"] == "up").then_some(()))
    })
    .unwrap();
    id
}

fn create(srv: &Server, body: Value) -> String {
    let (st, v) = json_of(srv.post("/api/v1/sessions", &body).unwrap()).unwrap();
    assert_eq!(st, StatusCode::CREATED, "{v}");
    v["id"].as_str().unwrap().to_string()
}

/// Starts the session and waits (bounded) for its run to end and be recorded: the run.
fn run_to_end(srv: &Server, id: &str, timeout: Duration) -> Value {
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{id}/start"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{v}");
    let s = wait_for(timeout, || {
        let (_, v) = json_of(srv.get(&format!("/api/v1/sessions/{id}"))?)?;
        let state = v["state"].as_str().unwrap_or("").to_string();
        Ok(matches!(state.as_str(), "finished" | "stopped" | "faulted").then_some(v))
    })
    .unwrap();
    assert_eq!(s["state"], "finished", "{s}");
    let run_id = s["run_id"].as_str().unwrap().to_string();
    wait_for(Duration::from_secs(10), || {
        let (st, v) = json_of(srv.get(&format!("/api/v1/runs/{run_id}"))?)?;
        Ok((st == StatusCode::OK && v["summary"].is_object()).then_some(v))
    })
    .unwrap()
}

/// The shortened Table 1 maneuver: the whole π/4 → 3π/4 stair at 0.3 s a stage, then
/// 6.6 s to settle within 1°.
fn maneuver() -> Value {
    json!({"duration_s": 12.0, "schedule": {"dwell_s": 0.3}})
}

/// (settling time s, peak |u| N·m) of a run's summary.
fn figures(summary: &Value) -> (f64, f64) {
    let settle = summary["settling_time_s"]
        .as_f64()
        .unwrap_or_else(|| panic!("did not settle: {summary}"));
    (settle, summary["max_abs_u"].as_f64().unwrap())
}

#[test]
#[ignore = "real time on an emulated rig for ~50 s; needs cores free for a 1 kHz emulator"]
fn a_hidden_rig_is_identified_and_its_redesigned_lqg_comes_closer_to_its_twin() {
    let _s = serial();
    let dir = TempDir::new("identify-rig").unwrap();
    let srv = Server::start(dir.path()).unwrap();
    let plant = hidden();
    let design = nominal();
    let hanging = [
        -std::f64::consts::FRAC_PI_2,
        0.0,
        -std::f64::consts::FRAC_PI_2,
        0.0,
    ];

    // 1. A 20 s wide swing on the rig, from hanging.
    let emu = emulator(&plant, hanging, 11);
    let dev = add_device(&srv, &emu.url);
    let excite = create(
        &srv,
        json!({"plant": {"kind": "device", "device": dev},
               "params": design,
               "controller": {"kind": "excitation", "signal": "swing", "amplitude_nm": 2.0,
                              "level": 0.7, "f_hi_hz": 6.0, "seed": 1},
               "maneuver": {"duration_s": 20.0}}),
    );
    let run = run_to_end(&srv, &excite, Duration::from_secs(60));
    assert_eq!(run["summary"]["steps"], 20_000, "{run}");
    let (_, d) = json_of(srv.get(&format!("/api/v1/devices/{dev}")).unwrap()).unwrap();
    let rate = d["stats"]["measurement_rate_hz"].as_f64().unwrap_or(0.0);
    assert!(
        rate > 900.0,
        "the emulator streamed at {rate:.0} Hz, not 1 kHz (held measurements {}): the \
         machine is too loaded for a real-time rig run",
        d["stats"]["measurements_held"]
    );
    let run_id = run["id"].as_str().unwrap();

    // 2. Identified over REST, against the truth through the same base-parameter map.
    let (st, job) = json_of(
        srv.post(
            &format!("/api/v1/runs/{run_id}/identify?wait=true"),
            &json!({}),
        )
        .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::OK, "{job}");
    let result = &job["result"];
    let truth = base_of(&plant);
    eprintln!(
        "identify: delay {} s, condition number {}, rms residual {}",
        result["delay_s"], result["condition_number"], result["rms_residual_nm"]
    );
    let base = result["base"].as_array().unwrap();
    assert_eq!(base.len(), N);
    for (j, b) in base.iter().enumerate() {
        let v = b["value"].as_f64().unwrap();
        let err = (v - truth[j]) / truth[j];
        let tol = if j == CF1 || j == CF2 { 0.10 } else { 0.02 };
        // Well excited: a standard error within half the tolerance.
        let well = b["std_err"]
            .as_f64()
            .is_some_and(|se| se < 0.5 * tol * v.abs());
        eprintln!(
            "identify: {:>9} {v:.6e} truth {:.6e} ({:+.2} %), se {}, prior {:.6e}, {}",
            b["name"].as_str().unwrap(),
            truth[j],
            100.0 * err,
            b["std_err"],
            b["prior"].as_f64().unwrap(),
            if well {
                "well excited"
            } else {
                "held or loose"
            }
        );
        // The rigid body and the Coulomb friction must be among the well excited.
        if j <= 3 || j == CF1 || j == CF2 {
            assert!(well, "{b}");
        }
        if well {
            assert!(
                err.abs() < tol,
                "{}: {v} vs {} ({err:+.4})",
                b["name"],
                truth[j]
            );
        }
    }
    drop(emu);

    // 3. The Table 1 LQG maneuver on the rig, designed on the nominal model, then on the
    //    identified one; and on the simulated twin (the hidden plant as truth and design).
    let emu = emulator(
        &plant,
        [
            std::f64::consts::FRAC_PI_4,
            0.0,
            std::f64::consts::FRAC_PI_2,
            0.0,
        ],
        12,
    );
    let dev2 = add_device(&srv, &emu.url);
    let lqg = create(
        &srv,
        json!({"plant": {"kind": "device", "device": dev2}, "params": design,
               "maneuver": maneuver()}),
    );
    let nominal_run = run_to_end(&srv, &lqg, Duration::from_secs(40));
    let resp = srv
        .patch(
            &format!("/api/v1/sessions/{lqg}"),
            &json!({"params": result["params"]}),
        )
        .unwrap();
    assert!(resp.status().is_success(), "{:?}", resp.text());
    let (st, v) = json_of(
        srv.post(&format!("/api/v1/sessions/{lqg}/reset"), &json!({}))
            .unwrap(),
    )
    .unwrap();
    assert!(st.is_success(), "{v}");
    let identified_run = run_to_end(&srv, &lqg, Duration::from_secs(40));
    // The rig's angle noise and its quantization, 2π/4096/√12 rad, together.
    let quantization = std::f64::consts::TAU / 4096.0 / 12f64.sqrt();
    let twin_noise = NOISE_STD_RAD.hypot(quantization);
    let twin = create(
        &srv,
        json!({"params": plant, "plant": plant, "maneuver": maneuver(),
               "sensor": {"noise_std_rad": [twin_noise, twin_noise], "seed": 3}}),
    );
    let (st, twin_run) = json_of(
        srv.post("/api/v1/runs/simulate", &json!({"session": twin}))
            .unwrap(),
    )
    .unwrap();
    assert_eq!(st, StatusCode::CREATED, "{twin_run}");
    let (s_twin, u_twin) = figures(&twin_run["summary"]);
    let (s_nom, u_nom) = figures(&nominal_run["summary"]);
    let (s_id, u_id) = figures(&identified_run["summary"]);
    eprintln!(
        "identify: LQG settle / peak |u|: twin {s_twin:.3} s / {u_twin:.4} N·m, rig on the \
         nominal model {s_nom:.3} s / {u_nom:.4} N·m, rig on the identified model \
         {s_id:.3} s / {u_id:.4} N·m"
    );
    assert!(
        (s_id - s_twin).abs() < (s_nom - s_twin).abs(),
        "settle: identified {s_id}, nominal {s_nom}, twin {s_twin}"
    );
    assert!(
        (u_id - u_twin).abs() < (u_nom - u_twin).abs(),
        "peak |u|: identified {u_id}, nominal {u_nom}, twin {u_twin}"
    );
}
