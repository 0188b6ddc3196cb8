//! RealAIGym's trajectory CSV (DP `utils/csv_trajectory.py`), the shape the leaderboard
//! files take and `leaderboard_scores` reads:
//!
//! ```text
//! time,pos_meas1,pos_meas2,vel_meas1,vel_meas2,tau_con1,tau_con2
//! ```
//!
//! The scorer reads the `X_meas` group (`pos_meas*`, `vel_meas*`) and `U_con`
//! (`tau_con*`), not `pos1…`/`tau1…`, so those are the names written and required; the
//! stored pendubot entries carry exactly this header. The reader takes columns by name in
//! any order and ignores the others (hardware files carry more). Numbers are written with
//! Rust's shortest round-trip form in exponent notation (their files use `%.18e`), so a
//! write and a read give back the same doubles bit for bit, at a bounded width for any
//! magnitude.
//!
//! Files are read as stored. The v1 entries' rows pair x_{k+1} with u_k (realaigym.md §1)
//! and their published metrics are computed on them that way, so nothing is realigned.

use std::io::{BufRead, Write};

use super::trajectory::{RelState, Row, Trajectory};
use super::BenchmarkError;

/// The columns, in the order written.
pub const COLUMNS: [&str; 7] = [
    "time",
    "pos_meas1",
    "pos_meas2",
    "vel_meas1",
    "vel_meas2",
    "tau_con1",
    "tau_con2",
];

/// One row as a CSV line (no newline).
struct Line<'a>(&'a Row);

impl std::fmt::Display for Line<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let r = self.0;
        write!(
            f,
            "{:e},{:e},{:e},{:e},{:e},{:e},{:e}",
            r.t_s,
            r.x.q_rad[0],
            r.x.q_rad[1],
            r.x.qd_rad_s[0],
            r.x.qd_rad_s[1],
            r.u_nm[0],
            r.u_nm[1],
        )
    }
}

/// Writes `traj` as a header and one line per row.
pub fn write(traj: &Trajectory, mut out: impl Write) -> std::io::Result<()> {
    writeln!(out, "{}", COLUMNS.join(","))?;
    for r in traj.rows() {
        writeln!(out, "{}", Line(r))?;
    }
    Ok(())
}

/// The CSV text of `traj`, as [`write()`] writes it.
pub fn to_string(traj: &Trajectory) -> String {
    let mut text = COLUMNS.join(",");
    text.push('\n');
    for r in traj.rows() {
        text.push_str(&Line(r).to_string());
        text.push('\n');
    }
    text
}

/// Reads a trajectory: the header names the columns, blank lines are skipped, and the
/// rows must make a valid [`Trajectory`].
pub fn read(input: impl BufRead) -> Result<Trajectory, BenchmarkError> {
    let mut lines = input.lines().enumerate();
    let header = loop {
        match lines.next() {
            Some((_, line)) => {
                let line = line?;
                if !line.trim().is_empty() {
                    break line;
                }
            }
            None => return Err(BenchmarkError::TooFewRows(0)),
        }
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let mut index = [0usize; 7];
    for (slot, column) in index.iter_mut().zip(COLUMNS) {
        *slot = names
            .iter()
            .position(|n| *n == column)
            .ok_or(BenchmarkError::MissingColumn(column))?;
    }

    let mut rows = Vec::new();
    for (i, line) in lines {
        let line = line?;
        if line.trim().is_empty() {
            continue;
        }
        let number = i + 1;
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != names.len() {
            return Err(BenchmarkError::Csv {
                line: number,
                reason: format!("{} fields, the header has {}", fields.len(), names.len()),
            });
        }
        let mut v = [0.0; 7];
        for (value, (&at, column)) in v.iter_mut().zip(index.iter().zip(COLUMNS)) {
            *value = fields[at].parse().map_err(|_| BenchmarkError::Csv {
                line: number,
                reason: format!("{column} `{}` is not a number", fields[at]),
            })?;
        }
        rows.push(Row {
            t_s: v[0],
            x: RelState::from_array([v[1], v[2], v[3], v[4]]),
            u_nm: [v[5], v[6]],
        });
    }
    Trajectory::new(rows)
}

/// Reads a trajectory from CSV text.
pub fn from_str(text: &str) -> Result<Trajectory, BenchmarkError> {
    read(text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::noise::Rng;

    fn bits(traj: &Trajectory) -> Vec<[u64; 7]> {
        traj.rows()
            .iter()
            .map(|r| {
                [
                    r.t_s,
                    r.x.q_rad[0],
                    r.x.q_rad[1],
                    r.x.qd_rad_s[0],
                    r.x.qd_rad_s[1],
                    r.u_nm[0],
                    r.u_nm[1],
                ]
                .map(f64::to_bits)
            })
            .collect()
    }

    #[test]
    fn a_round_trip_gives_back_every_bit() {
        // Awkward doubles: 0.1 + 0.2, −0.0, a subnormal, huge and tiny, the largest finite.
        let awkward = [
            0.1 + 0.2,
            -0.0,
            5e-324,
            1e300,
            -1.2345678901234567e-200,
            f64::MAX,
        ];
        let mut rng = Rng::new(17);
        let rows: Vec<Row> = (0..200)
            .map(|k| {
                let pick = |rng: &mut Rng, j: usize| {
                    if k < awkward.len() {
                        awkward[(k + j) % awkward.len()]
                    } else {
                        rng.uniform(-10.0, 10.0) * 10f64.powi((rng.unit() * 40.0) as i32 - 20)
                    }
                };
                Row {
                    t_s: 0.002 * k as f64 + 0.002,
                    x: RelState::from_array([
                        pick(&mut rng, 0),
                        pick(&mut rng, 1),
                        pick(&mut rng, 2),
                        pick(&mut rng, 3),
                    ]),
                    u_nm: [pick(&mut rng, 4), 0.0],
                }
            })
            .collect();
        let traj = Trajectory::new(rows).expect("valid");
        let text = to_string(&traj);
        assert!(
            text.starts_with("time,pos_meas1,pos_meas2,vel_meas1,vel_meas2,tau_con1,tau_con2\n")
        );
        let back = from_str(&text).expect("readable");
        assert_eq!(bits(&back), bits(&traj));
        let mut written = Vec::new();
        write(&traj, &mut written).expect("into memory");
        assert_eq!(written, text.as_bytes());
    }

    #[test]
    fn their_files_read_by_column_name() {
        // The first rows of LB `data/pendubot/simulation_v2/history_sac/sim_swingup.csv`
        // (`%.18e`), and the same columns shuffled with extras, as hardware files have.
        let stored = "time,pos_meas1,pos_meas2,vel_meas1,vel_meas2,tau_con1,tau_con2\n\
            0.000000000000000000e+00,0.000000000000000000e+00,0.000000000000000000e+00,0.000000000000000000e+00,0.000000000000000000e+00,-1.032428026199340820e+00,0.000000000000000000e+00\n\
            2.000000000000000042e-03,-5.612118704765061610e-05,9.141391277409521311e-05,-5.611972508933180115e-02,9.141116844953704745e-02,-1.005715012550354004e+00,0.000000000000000000e+00\n";
        let traj = from_str(stored).expect("readable");
        assert_eq!(traj.rows().len(), 2);
        // The doubles Python reads from the same text (their shortest `repr`).
        let r = traj.rows()[1];
        assert_eq!(r.t_s, 0.002);
        assert_eq!(r.x.q_rad, [-5.6121187047650616e-5, 9.141391277409521e-5]);
        assert_eq!(r.x.qd_rad_s[1], 0.09141116844953705);
        assert_eq!(r.u_nm, [-1.005715012550354, 0.0]);

        let shuffled = "tau_con2, time,pos1,vel_meas2,pos_meas2,vel_meas1,pos_meas1,tau_con1\r\n\
            0,0,9,4,2,3,1,5\r\n\
            \r\n\
            0,1,9,40,20,30,10,50\r\n";
        let traj = from_str(shuffled).expect("readable");
        assert_eq!(traj.rows()[1].x.to_array(), [10.0, 20.0, 30.0, 40.0]);
        assert_eq!(traj.rows()[1].u_nm, [50.0, 0.0]);
    }

    #[test]
    fn bad_files_say_what_is_wrong() {
        // The state under `pos1…` is not what the scorer reads.
        let plain = "time,pos1,pos2,vel1,vel2,tau_con1,tau_con2\n0,0,0,0,0,0,0\n1,0,0,0,0,0,0\n";
        assert!(matches!(
            from_str(plain),
            Err(BenchmarkError::MissingColumn("pos_meas1"))
        ));
        let header = COLUMNS.join(",");
        let short = format!("{header}\n0,0,0,0,0,0,0\n1,0,0\n");
        let err = from_str(&short).expect_err("short line");
        assert!(matches!(err, BenchmarkError::Csv { line: 3, .. }), "{err}");
        let word = format!("{header}\n0,0,0,0,0,0,0\n1,0,zero,0,0,0,0\n");
        let err = from_str(&word).expect_err("not a number");
        assert!(err.to_string().contains("pos_meas2 `zero`"), "{err}");
        let nan = format!("{header}\n0,0,0,0,0,0,0\n1,NaN,0,0,0,0,0\n");
        assert!(matches!(
            from_str(&nan),
            Err(BenchmarkError::NotFinite { row: 1, .. })
        ));
        assert!(matches!(from_str(""), Err(BenchmarkError::TooFewRows(0))));
        assert!(matches!(
            from_str(&format!("{header}\n")),
            Err(BenchmarkError::TooFewRows(0))
        ));
    }
}
