//! A run's samples as CSV, JSON or MCAP (JSON-schema'd channels, so Foxglove opens it).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::io::Cursor;

use pendulab_protocol::session::RunInfo;
use pendulab_protocol::Sample;

/// The CSV header; one row per sample follows.
pub const CSV_HEADER: &str =
    "k,t,theta1,omega1,theta2,omega2,theta1_hat,omega1_hat,theta2_hat,omega2_hat,y1,y2,r_theta1,r_omega1,r_theta2,r_omega2,u";

/// CSV with a header line, full float precision.
pub fn csv(samples: &[Sample]) -> String {
    let mut o = String::with_capacity(64 + samples.len() * 200);
    o.push_str(CSV_HEADER);
    o.push('\n');
    for s in samples {
        let _ = write!(o, "{},{}", s.k, s.t);
        for v in s.x.iter().chain(&s.x_hat).chain(&s.y).chain(&s.r) {
            let _ = write!(o, ",{v}");
        }
        let _ = writeln!(o, ",{}", s.u);
    }
    o
}

/// Why an MCAP export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    /// The MCAP writer failed.
    #[error("mcap: {0}")]
    Mcap(#[from] mcap::McapError),
    /// A message did not serialize.
    #[error("json: {0}")]
    Json(#[from] serde_json::Error),
}

const SAMPLE_SCHEMA: &str = r#"{
  "title": "pendulab.Sample",
  "type": "object",
  "properties": {
    "k": {"type": "integer", "description": "step index"},
    "t": {"type": "number", "description": "time (s)"},
    "x": {"type": "array", "items": {"type": "number"}, "description": "[theta1, omega1, theta2, omega2]"},
    "x_hat": {"type": "array", "items": {"type": "number"}, "description": "estimate"},
    "y": {"type": "array", "items": {"type": "number"}, "description": "measured [theta1, theta2]"},
    "r": {"type": "array", "items": {"type": "number"}, "description": "reference"},
    "u": {"type": "number", "description": "torque (N m)"}
  }
}"#;

/// MCAP: one `/pendulab/sample` channel (JSON with a JSON schema), log time = t.
pub fn mcap(run: &RunInfo, samples: &[Sample]) -> Result<Vec<u8>, ExportError> {
    let mut w = mcap::Writer::with_options(
        Cursor::new(Vec::new()),
        mcap::WriteOptions::new().compression(None).profile(""),
    )?;
    let schema = w.add_schema("pendulab.Sample", "jsonschema", SAMPLE_SCHEMA.as_bytes())?;
    let mut meta = BTreeMap::new();
    meta.insert("run_id".to_string(), run.id.clone());
    let channel = w.add_channel(schema, "/pendulab/sample", "json", &meta)?;
    let base_ns = (run.started_at_ms.max(0) as u64).saturating_mul(1_000_000);
    for (i, s) in samples.iter().enumerate() {
        let t_ns = base_ns + (s.t * 1e9).max(0.0) as u64;
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: channel,
                sequence: i as u32,
                log_time: t_ns,
                publish_time: t_ns,
            },
            &serde_json::to_vec(s)?,
        )?;
    }
    let mut m = BTreeMap::new();
    m.insert("config".to_string(), serde_json::to_string(&run.config)?);
    w.write_metadata(&mcap::records::Metadata {
        name: "pendulab.run".into(),
        metadata: m,
    })?;
    w.finish()?;
    Ok(w.into_inner().into_inner())
}
