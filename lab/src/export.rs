//! A run's samples as CSV, JSON or MCAP (JSON-schema'd channels, so Foxglove opens it).

use std::collections::BTreeMap;
use std::io::Cursor;

use pendulab_protocol::columns;
use pendulab_protocol::session::RunInfo;
use pendulab_protocol::Sample;

/// CSV with a header line, full float precision, the columns of
/// [`pendulab_protocol::columns::COLUMNS`].
pub fn csv(samples: &[Sample]) -> String {
    let mut o = String::with_capacity(64 + samples.len() * 200);
    o.push_str(&columns::csv_header());
    o.push('\n');
    for s in samples {
        columns::csv_row(&mut o, s);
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

/// The schema name of the exported channel: the same flat sample Foxglove streams.
const SCHEMA_NAME: &str = "pendulab.State";

/// MCAP: one `/pendulab/sample` channel of flat samples (JSON, with the JSON Schema of
/// [`columns::flat_json_schema`], as the live Foxglove channels), log time = start + t.
pub fn mcap(run: &RunInfo, samples: &[Sample]) -> Result<Vec<u8>, ExportError> {
    let mut w = mcap::Writer::with_options(
        Cursor::new(Vec::new()),
        mcap::WriteOptions::new().compression(None).profile(""),
    )?;
    let schema_text =
        columns::flat_json_schema(SCHEMA_NAME, "One sample of a pendulab run").to_string();
    let schema = w.add_schema(SCHEMA_NAME, "jsonschema", schema_text.as_bytes())?;
    let mut payload = Vec::with_capacity(400);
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
            {
                payload.clear();
                columns::flat_json_into(&mut payload, s);
                &payload
            },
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
