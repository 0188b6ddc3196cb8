//! `pendulab benchmark realaigym`: the table, the CSV in RealAIGym's layout, and the exit
//! codes of bad input (which write nothing).

use super::{entries, pendulab, scratch, stdout_json};

#[test]
fn sim_v1_prints_a_successful_score_and_writes_their_csv() {
    let dir = scratch("bench-sim-v1");
    let csv = dir.join("out");
    let out = pendulab(&[
        "benchmark",
        "realaigym",
        "--board",
        "sim-v1",
        "--json",
        "--csv",
        csv.to_str().unwrap(),
    ]);
    let v = stdout_json(&out);
    assert_eq!(v["board"], "sim-v1");
    assert_eq!(v["controller"]["kind"], "trajectory_swing_up");
    assert_eq!(v["table"]["metrics"]["success"], true);
    let score = v["table"]["score"].as_f64().unwrap();
    assert!(score > 0.85 && score < 1.0, "{score}");
    assert_eq!(entries(&csv), ["trajectory.csv"]);
    let text = std::fs::read_to_string(csv.join("trajectory.csv")).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("time,pos_meas1,pos_meas2,vel_meas1,vel_meas2,tau_con1,tau_con2")
    );
    // 5000 rows, k = 0…4999, hanging at rest first.
    assert_eq!(lines.clone().count(), 5000);
    let first: Vec<f64> = lines
        .next()
        .unwrap()
        .split(',')
        .map(|x| x.parse().unwrap())
        .collect();
    assert_eq!(&first[..5], &[0.0; 5]);
}

#[test]
fn bad_boards_controllers_and_settings_exit_2_and_write_nothing() {
    let dir = scratch("bench-bad");
    let csv = dir.join("out");
    let csv = csv.to_str().unwrap();
    for (args, says) in [
        (vec!["--board", "sim-v3"], "unknown board `sim-v3`"),
        (
            vec!["--board", "sim-v1", "--controller", "pid"],
            "unknown controller 'pid'",
        ),
        (
            vec!["--board", "sim-v2", "--set", "controller.horizon_s=0.1"],
            "controller.horizon_s: must satisfy 0.5 <= value <= 20",
        ),
        (
            vec!["--board", "robust-v1", "--set", "controller.tracking_r=-1"],
            "controller.tracking_r",
        ),
        (vec!["--board", "sim-v1", "--set", "ts=0.001"], "loop.ts"),
        (
            vec!["--board", "sim-v1", "--set", "plant.m2=0.7"],
            "the board fixes",
        ),
    ] {
        let mut all = vec!["benchmark", "realaigym", "--csv", csv];
        all.extend(args.iter().copied());
        let out = pendulab(&all);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        assert!(stderr.contains(says), "{args:?}: {stderr}");
        assert!(!std::path::Path::new(csv).exists(), "{args:?} wrote files");
    }
}
