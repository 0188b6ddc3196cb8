//! The per-step CSV: one header line, then one row per control period.
//!
//! Numbers are written with Rust's shortest round-trip formatting, so a value read back
//! parses to the same `f64` the loop produced (the CSV's max |u| equals the summary's).

use std::io::{self, Write};

use pendulab_protocol::{columns, Sample};

/// Writes the header line (the columns of [`pendulab_protocol::columns::COLUMNS`]).
pub fn write_header(w: &mut impl Write) -> io::Result<()> {
    writeln!(w, "{}", columns::csv_header())
}

/// Writes one sample as a row.
pub fn write_row(w: &mut impl Write, s: &Sample) -> io::Result<()> {
    let mut row = String::with_capacity(256);
    columns::csv_row(&mut row, s);
    w.write_all(row.as_bytes())
}

/// A streaming CSV writer for the loop's sink callback, which cannot return an error: it
/// keeps the first one and stops writing, for the caller to report after the run.
pub struct CsvSink<W: Write> {
    /// The destination (buffered by the caller).
    out: W,
    /// The first write error, if any.
    error: Option<io::Error>,
}

impl<W: Write> CsvSink<W> {
    /// Writes the header; an error here is returned at once.
    pub fn new(mut out: W) -> io::Result<Self> {
        write_header(&mut out)?;
        Ok(Self { out, error: None })
    }

    /// Appends one row (a no-op after an error).
    pub fn push(&mut self, s: &Sample) {
        if self.error.is_none() {
            if let Err(e) = write_row(&mut self.out, s) {
                self.error = Some(e);
            }
        }
    }

    /// Flushes and returns the writer, or the first error.
    pub fn finish(mut self) -> io::Result<W> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        self.out.flush()?;
        Ok(self.out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_match_the_header_and_round_trip() {
        let s = Sample {
            k: 3,
            t: 0.003,
            x: [0.1, -0.2, 1.25, 1e-17],
            x_hat: [0.11, -0.21, 1.57, 0.0],
            y: [0.1001, 1.2501],
            r: [0.8726646259971648, 0.0, std::f64::consts::FRAC_PI_2, 0.0],
            u: -0.123456789012345,
        };
        let mut sink = CsvSink::new(Vec::new()).unwrap();
        sink.push(&s);
        let text = String::from_utf8(sink.finish().unwrap()).unwrap();
        let lines: Vec<_> = text.lines().collect();
        assert_eq!(lines.len(), 2);
        let names: Vec<_> = lines[0].split(',').collect();
        let cells: Vec<f64> = lines[1].split(',').map(|c| c.parse().unwrap()).collect();
        assert_eq!(names.len(), 17);
        assert_eq!(cells.len(), names.len());
        let col = |n: &str| cells[names.iter().position(|x| *x == n).unwrap()];
        assert_eq!(col("k"), 3.0);
        assert_eq!(col("theta2").to_bits(), s.x[2].to_bits());
        assert_eq!(col("omega2"), 1e-17);
        assert_eq!(col("y2"), 1.2501);
        assert_eq!(col("r_theta1").to_bits(), s.r[0].to_bits());
        assert_eq!(col("u").to_bits(), s.u.to_bits());
    }

    struct Broken;
    impl Write for Broken {
        fn write(&mut self, _: &[u8]) -> io::Result<usize> {
            Err(io::Error::other("disk full"))
        }
        fn flush(&mut self) -> io::Result<()> {
            Ok(())
        }
    }

    #[test]
    fn first_error_is_kept() {
        assert!(CsvSink::new(Broken).is_err());
    }
}
