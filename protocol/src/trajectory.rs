//! A trajectory recorded elsewhere, as CSV: pendulab's own export, or RealAIGym's layout,
//! read into pendulab's coordinates for identification and import.
//!
//! - pendulab's export ([`crate::columns`]): the measured angles `y1`, `y2` (absolute,
//!   from the horizontal), the torque `u` at O, and `u2` at A when the run recorded one
//!   (an imported run's export); without it the joint at A is passive.
//! - RealAIGym's (`utils/csv_trajectory.py`): `time, pos1, pos2, vel1, vel2, tau_con1,
//!   tau_con2` and, where present, `pos_meas1/2`, `vel_meas1/2`, `tau_meas1/2` (other
//!   columns are ignored). Their angles are relative, from hanging:
//!   θ1 = q1 − π/2, θ2 = q1 + q2 − π/2 (`realaigym.md` §5). The measured columns win over
//!   the commanded ones; the torque at A is kept (their elbow compensates friction or runs
//!   a policy's output).
//!
//! Any error names its line (1 = the header) and column (1-based, with its name), and
//! nothing is returned but the error.

use std::f64::consts::FRAC_PI_2;

/// Which layout a file had.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Layout {
    /// pendulab's CSV export.
    Pendulab,
    /// RealAIGym's trajectory CSV.
    RealAiGym,
}

impl Layout {
    /// The layout's name on the wire.
    pub fn name(self) -> &'static str {
        match self {
            Layout::Pendulab => "pendulab",
            Layout::RealAiGym => "realaigym",
        }
    }
}

/// A trajectory in pendulab's coordinates.
#[derive(Debug, Clone, PartialEq)]
pub struct Recorded {
    /// The file's layout.
    pub layout: Layout,
    /// Time (s), strictly increasing.
    pub t: Vec<f64>,
    /// Measured θ1 (rad, absolute from the horizontal).
    pub theta1: Vec<f64>,
    /// Measured θ2 (rad).
    pub theta2: Vec<f64>,
    /// Speeds ω1, ω2 when the file has them (rad/s).
    pub omega: Option<(Vec<f64>, Vec<f64>)>,
    /// Torque at O (N·m).
    pub u1: Vec<f64>,
    /// Torque at A (N·m) when recorded.
    pub u2: Option<Vec<f64>>,
}

/// Why a file was refused: where, and what rule.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("line {line}, column {column}{}: {message}", name.as_ref().map(|n| format!(" ({n})")).unwrap_or_default())]
pub struct CsvError {
    /// 1-based line (1 = the header).
    pub line: usize,
    /// 1-based column.
    pub column: usize,
    /// The column's name, when the header has it.
    pub name: Option<String>,
    /// The rule broken.
    pub message: String,
}

/// The fewest data rows a trajectory needs.
pub const MIN_ROWS: usize = 2;

/// Parses `text` (either layout, told apart by the header).
pub fn parse_csv(text: &str) -> Result<Recorded, CsvError> {
    let mut lines = text.lines().enumerate();
    let header: Vec<String> = match lines.next() {
        Some((_, h)) => h.split(',').map(|s| s.trim().to_string()).collect(),
        None => {
            return Err(err(
                1,
                1,
                None,
                "the file is empty: a header line is needed",
            ))
        }
    };
    let find = |n: &str| header.iter().position(|h| h == n);
    let layout = if find("time").is_some() && find("pos1").is_some() {
        Layout::RealAiGym
    } else if find("t").is_some() && find("u").is_some() {
        Layout::Pendulab
    } else {
        return Err(err(
            1,
            1,
            header.first().cloned(),
            "unknown header: pendulab's export (t, …, y1, y2, …, u) or RealAIGym's (time, pos1, pos2, vel1, vel2, tau_con1, tau_con2) expected",
        ));
    };
    let need = |names: &[&str]| -> Result<Vec<usize>, CsvError> {
        names
            .iter()
            .map(|n| {
                find(n).ok_or_else(|| {
                    err(
                        1,
                        header.len() + 1,
                        None,
                        &format!("the header lacks the column {n}"),
                    )
                })
            })
            .collect()
    };
    // Column indices of t, θ1 source, θ2 source, u1, and the optional ones.
    let (t_col, a1, a2, u1c, u2c, w) = match layout {
        Layout::Pendulab => {
            let c = need(&["t", "y1", "y2", "u"])?;
            let w = find("omega1").zip(find("omega2"));
            (c[0], c[1], c[2], c[3], find("u2"), w)
        }
        Layout::RealAiGym => {
            let c = need(&["time", "pos1", "pos2", "tau_con1", "tau_con2"])?;
            let p1 = find("pos_meas1").unwrap_or(c[1]);
            let p2 = find("pos_meas2").unwrap_or(c[2]);
            let t1 = find("tau_meas1").unwrap_or(c[3]);
            let t2 = find("tau_meas2").unwrap_or(c[4]);
            let w = find("vel_meas1")
                .zip(find("vel_meas2"))
                .or(find("vel1").zip(find("vel2")));
            (c[0], p1, p2, t1, Some(t2), w)
        }
    };
    let mut out = Recorded {
        layout,
        t: Vec::new(),
        theta1: Vec::new(),
        theta2: Vec::new(),
        omega: w.map(|_| (Vec::new(), Vec::new())),
        u1: Vec::new(),
        u2: u2c.map(|_| Vec::new()),
    };
    for (i, raw) in lines {
        let line = i + 1;
        if raw.trim().is_empty() {
            continue;
        }
        let fields: Vec<&str> = raw.split(',').collect();
        if fields.len() != header.len() {
            return Err(err(
                line,
                fields.len().min(header.len()) + 1,
                None,
                &format!("{} fields, the header has {}", fields.len(), header.len()),
            ));
        }
        let num = |c: usize| -> Result<f64, CsvError> {
            let s = fields[c].trim();
            match s.parse::<f64>() {
                Ok(v) if v.is_finite() => Ok(v),
                Ok(_) => Err(err(
                    line,
                    c + 1,
                    Some(header[c].clone()),
                    "not a finite number",
                )),
                Err(_) => Err(err(
                    line,
                    c + 1,
                    Some(header[c].clone()),
                    &format!("'{s}' is not a number"),
                )),
            }
        };
        let t = num(t_col)?;
        if let Some(&prev) = out.t.last() {
            if t <= prev {
                return Err(err(
                    line,
                    t_col + 1,
                    Some(header[t_col].clone()),
                    &format!("time must increase: {t} after {prev}"),
                ));
            }
        }
        let (y1, y2) = (num(a1)?, num(a2)?);
        let (th1, th2) = match layout {
            Layout::Pendulab => (y1, y2),
            Layout::RealAiGym => (y1 - FRAC_PI_2, y1 + y2 - FRAC_PI_2),
        };
        out.t.push(t);
        out.theta1.push(th1);
        out.theta2.push(th2);
        out.u1.push(num(u1c)?);
        if let (Some(c), Some(v)) = (u2c, out.u2.as_mut()) {
            v.push(num(c)?);
        }
        if let (Some((c1, c2)), Some((w1, w2))) = (w, out.omega.as_mut()) {
            let (v1, v2) = (num(c1)?, num(c2)?);
            match layout {
                Layout::Pendulab => {
                    w1.push(v1);
                    w2.push(v2);
                }
                Layout::RealAiGym => {
                    w1.push(v1);
                    w2.push(v1 + v2);
                }
            }
        }
    }
    if out.t.len() < MIN_ROWS {
        return Err(err(
            text.lines().count().max(1),
            1,
            None,
            &format!("{} data rows, at least {MIN_ROWS} needed", out.t.len()),
        ));
    }
    Ok(out)
}

fn err(line: usize, column: usize, name: Option<String>, message: &str) -> CsvError {
    CsvError {
        line,
        column,
        name,
        message: message.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn realaigym_angles_become_absolute_and_the_measured_columns_win() {
        let text =
            "time,pos1,pos2,vel1,vel2,tau_con1,tau_con2,pos_meas1,pos_meas2,tau_meas1,tau_meas2\n\
                    0.0,0,0,0,0,0.1,0.2,0.01,0.02,0.11,0.21\n\
                    0.004,0.1,0.2,1,2,0.3,0.4,0.11,0.22,0.31,0.41\n";
        let r = parse_csv(text).unwrap();
        assert_eq!(r.layout, Layout::RealAiGym);
        assert!((r.theta1[0] - (0.01 - FRAC_PI_2)).abs() < 1e-15);
        assert!((r.theta2[1] - (0.11 + 0.22 - FRAC_PI_2)).abs() < 1e-15);
        assert_eq!(r.u1, vec![0.11, 0.31]);
        assert_eq!(r.u2, Some(vec![0.21, 0.41]));
        let (_, w2) = r.omega.unwrap();
        assert_eq!(w2, vec![0.0, 3.0]);
        // Without the measured columns the commanded ones serve.
        let plain =
            "time,pos1,pos2,vel1,vel2,tau_con1,tau_con2\n0,0,0,0,0,0.5,0.1\n0.03,0,0,0,0,0.5,0.2\n";
        let r = parse_csv(plain).unwrap();
        assert_eq!((r.u1[0], r.u2.unwrap()[1]), (0.5, 0.2));
        assert_eq!(r.theta1[0], -FRAC_PI_2);
    }

    #[test]
    fn pendulab_exports_read_the_measured_angles() {
        let text = format!(
            "{}\n0,0,0.1,0.2,0.3,0.4,0,0,0,0,0.5,0.6,0,0,0,0,0.7\n1,0.001,0.1,0.2,0.3,0.4,0,0,0,0,0.5,0.6,0,0,0,0,0.8\n",
            crate::columns::csv_header()
        );
        let r = parse_csv(&text).unwrap();
        assert_eq!(r.layout, Layout::Pendulab);
        assert_eq!((r.theta1[0], r.theta2[0], r.u1[1]), (0.5, 0.6, 0.8));
        assert!(r.u2.is_none());
        // An imported run's export carries the torque at A after the columns.
        let text = format!(
            "{},u2\n0,0,0.1,0.2,0.3,0.4,0,0,0,0,0.5,0.6,0,0,0,0,0.7,-0.1\n1,0.001,0.1,0.2,0.3,0.4,0,0,0,0,0.5,0.6,0,0,0,0,0.8,0.2\n",
            crate::columns::csv_header()
        );
        assert_eq!(parse_csv(&text).unwrap().u2, Some(vec![-0.1, 0.2]));
    }

    #[test]
    fn bad_files_name_the_line_and_column() {
        let head = "time,pos1,pos2,vel1,vel2,tau_con1,tau_con2\n";
        let cases = [
            ("", "line 1, column 1"),
            ("a,b\n1,2\n", "line 1, column 1 (a): unknown header"),
            ("time,pos1\n0,0\n", "the header lacks the column pos2"),
            (
                &*format!("{head}0,0,0,0,0,0,0\n0.01,0,x,0,0,0,0\n"),
                "line 3, column 3 (pos2): 'x' is not a number",
            ),
            (
                &*format!("{head}0,0,0,0,0,0,0\n0.01,0,0,0,0,0\n"),
                "line 3, column 7: 6 fields, the header has 7",
            ),
            (
                &*format!("{head}0,0,0,0,0,0,0\n0,0,0,0,0,0,0\n"),
                "line 3, column 1 (time): time must increase",
            ),
            (
                &*format!("{head}0,0,0,0,0,inf,0\n0.1,0,0,0,0,0,0\n"),
                "line 2, column 6 (tau_con1): not a finite number",
            ),
            (
                &*format!("{head}0,0,0,0,0,0,0\n"),
                "1 data rows, at least 2 needed",
            ),
        ];
        for (text, want) in cases {
            let e = parse_csv(text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}
