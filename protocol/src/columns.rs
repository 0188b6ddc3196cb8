//! The one table of a sample's columns: name, unit, meaning and how to read it from a
//! [`Sample`]. The CSV (CLI and server alike), the flat payload and JSON Schema of
//! Foxglove channels and MCAP exports all come from [`COLUMNS`]; a column added here
//! appears in every one of them.

use std::fmt::Write as _;

use crate::Sample;

/// One column of a sample.
#[derive(Debug, Clone, Copy)]
pub struct Column {
    /// The name, as in CSV headers and flat JSON payloads.
    pub name: &'static str,
    /// The unit (`""` for a count).
    pub unit: &'static str,
    /// What it is.
    pub description: &'static str,
    /// Whether the value is a whole number (the step index).
    pub integer: bool,
    /// Reads the value from a sample.
    pub get: fn(&Sample) -> f64,
}

const fn col(
    name: &'static str,
    unit: &'static str,
    description: &'static str,
    get: fn(&Sample) -> f64,
) -> Column {
    Column {
        name,
        unit,
        description,
        integer: false,
        get,
    }
}

/// Every column, in CSV order: step, time, true state, estimate, measured angles,
/// reference, torque. Angles are absolute from the horizontal.
pub const COLUMNS: [Column; 17] = [
    Column {
        name: "k",
        unit: "",
        description: "step index",
        integer: true,
        get: |s| s.k as f64,
    },
    col("t", "s", "simulated time k·Ts", |s| s.t),
    col("theta1", "rad", "arm angle θ1", |s| s.x[0]),
    col("omega1", "rad/s", "arm rate ω1", |s| s.x[1]),
    col("theta2", "rad", "pendulum angle θ2", |s| s.x[2]),
    col("omega2", "rad/s", "pendulum rate ω2", |s| s.x[3]),
    col("theta1_hat", "rad", "estimate of θ1", |s| s.x_hat[0]),
    col("omega1_hat", "rad/s", "estimate of ω1", |s| s.x_hat[1]),
    col("theta2_hat", "rad", "estimate of θ2", |s| s.x_hat[2]),
    col("omega2_hat", "rad/s", "estimate of ω2", |s| s.x_hat[3]),
    col("y1", "rad", "measured θ1", |s| s.y[0]),
    col("y2", "rad", "measured θ2", |s| s.y[1]),
    col("r_theta1", "rad", "reference θ1", |s| s.r[0]),
    col("r_omega1", "rad/s", "reference ω1", |s| s.r[1]),
    col("r_theta2", "rad", "reference θ2", |s| s.r[2]),
    col("r_omega2", "rad/s", "reference ω2", |s| s.r[3]),
    col("u", "N·m", "torque u after saturation", |s| s.u),
];

/// The CSV header line (no newline).
pub fn csv_header() -> String {
    COLUMNS.map(|c| c.name).join(",")
}

/// Appends one sample as a CSV row with its newline. Numbers use Rust's shortest
/// round-trip formatting, so a value read back parses to the same `f64` the loop produced.
pub fn csv_row(out: &mut String, s: &Sample) {
    for (i, c) in COLUMNS.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let v = (c.get)(s);
        // Writing into a String cannot fail.
        let _ = if c.integer {
            write!(out, "{}", s.k)
        } else {
            write!(out, "{v}")
        };
    }
    out.push('\n');
}

/// Appends a sample as a flat JSON object of every column (`{"k":3,"t":0.003,…}`;
/// non-finite numbers become `null`), without building a document first.
pub fn flat_json_into(out: &mut Vec<u8>, s: &Sample) {
    out.push(b'{');
    for (i, c) in COLUMNS.iter().enumerate() {
        if i > 0 {
            out.push(b',');
        }
        out.push(b'"');
        out.extend_from_slice(c.name.as_bytes());
        out.extend_from_slice(b"\":");
        // Numbers into a Vec cannot fail to serialize; serde_json writes NaN/inf as null.
        let _ = if c.integer {
            serde_json::to_writer(&mut *out, &s.k)
        } else {
            serde_json::to_writer(&mut *out, &(c.get)(s))
        };
    }
    out.push(b'}');
}

/// A sample as a flat JSON document (see [`flat_json_into`]).
pub fn flat_json(s: &Sample) -> serde_json::Value {
    let mut b = Vec::with_capacity(400);
    flat_json_into(&mut b, s);
    serde_json::from_slice(&b).unwrap_or(serde_json::Value::Null)
}

/// The JSON Schema (2020-12) of [`flat_json`] payloads, titled `title`.
pub fn flat_json_schema(title: &str, description: &str) -> serde_json::Value {
    let props: serde_json::Map<String, serde_json::Value> = COLUMNS
        .iter()
        .map(|c| {
            let ty = if c.integer {
                serde_json::json!("integer")
            } else {
                // Non-finite numbers travel as null.
                serde_json::json!(["number", "null"])
            };
            let description = if c.unit.is_empty() {
                c.description.to_string()
            } else {
                format!("{} ({})", c.description, c.unit)
            };
            (
                c.name.to_string(),
                serde_json::json!({"type": ty, "description": description}),
            )
        })
        .collect();
    let required: Vec<&str> = COLUMNS.iter().map(|c| c.name).collect();
    serde_json::json!({
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "description": description,
        "type": "object",
        "properties": props,
        "required": required,
        "additionalProperties": false,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> Sample {
        Sample {
            k: 3,
            t: 0.003,
            x: [0.1, -0.2, 1.25, 1e-17],
            x_hat: [0.11, -0.21, 1.57, 0.0],
            y: [0.1001, 1.2501],
            r: [0.8726646259971648, 0.0, std::f64::consts::FRAC_PI_2, 0.0],
            u: -0.123456789012345,
        }
    }

    #[test]
    fn every_column_reads_its_own_field_and_round_trips_in_csv() {
        let s = sample();
        let mut text = csv_header();
        text.push('\n');
        csv_row(&mut text, &s);
        let lines: Vec<_> = text.lines().collect();
        let names: Vec<_> = lines[0].split(',').collect();
        let cells: Vec<f64> = lines[1]
            .split(',')
            .map(|c| c.parse().expect("a number"))
            .collect();
        assert_eq!(names.len(), COLUMNS.len());
        assert_eq!(cells.len(), names.len());
        let flat: Vec<f64> = [s.k as f64, s.t]
            .into_iter()
            .chain(s.x)
            .chain(s.x_hat)
            .chain(s.y)
            .chain(s.r)
            .chain([s.u])
            .collect();
        for (i, (cell, want)) in cells.iter().zip(&flat).enumerate() {
            assert_eq!(cell.to_bits(), want.to_bits(), "column {}", names[i]);
        }
        let mut unique = names.clone();
        unique.sort_unstable();
        unique.dedup();
        assert_eq!(unique.len(), names.len(), "names are unique");
    }

    #[test]
    fn the_flat_payload_matches_its_schema() {
        let mut s = sample();
        s.u = f64::NAN;
        let v = flat_json(&s);
        let schema = flat_json_schema("pendulab.State", "one sample");
        let props = schema["properties"].as_object().expect("properties");
        let obj = v.as_object().expect("object");
        assert_eq!(props.len(), obj.len());
        for (name, value) in obj {
            let ty = &props[name]["type"];
            match value {
                serde_json::Value::Null => assert!(ty.to_string().contains("null"), "{name}"),
                serde_json::Value::Number(n) if n.is_u64() && name == "k" => {
                    assert_eq!(ty, "integer")
                }
                serde_json::Value::Number(_) => assert!(ty.to_string().contains("number")),
                other => panic!("{name}: {other}"),
            }
        }
        assert_eq!(v["u"], serde_json::Value::Null, "non-finite → null");
        assert_eq!(v["r_theta1"], 0.8726646259971648);
    }
}
