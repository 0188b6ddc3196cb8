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

/// The formats a run's samples export to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// CSV with a header line ([`csv`]).
    Csv,
    /// A JSON array of samples, as `serde_json` writes a `Vec<Sample>`.
    Json,
    /// MCAP ([`mcap`]), written without seeking so it can stream.
    Mcap,
}

/// A byte buffer the MCAP writer appends to and the exporter drains after each page.
#[derive(Clone, Default)]
struct Shared(std::rc::Rc<std::cell::RefCell<Vec<u8>>>);

impl std::io::Write for Shared {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.0.borrow_mut().extend_from_slice(buf);
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

/// Encodes a run's samples page by page, so an export of any length holds one page and
/// one chunk in memory, never the run. [`Encoder::begin`], then [`Encoder::page`] for each
/// page in step order, then [`Encoder::end`]; each returns the bytes to send next.
pub struct Encoder {
    format: Format,
    /// Samples encoded so far (the MCAP sequence, the JSON separator).
    n: u64,
    mcap: Option<(mcap::Writer<mcap::write::NoSeek<Shared>>, u16, Shared)>,
    base_ns: u64,
    run: RunInfo,
    /// The torque at A by step, for a run that recorded one: a CSV export carries it as a
    /// last column `u2`, so an imported run exports as it came in.
    torque2: Option<Vec<f64>>,
}

impl Encoder {
    /// An encoder of `run`'s samples as `format`.
    pub fn new(run: &RunInfo, format: Format) -> Encoder {
        Encoder {
            format,
            n: 0,
            mcap: None,
            base_ns: (run.started_at_ms.max(0) as u64).saturating_mul(1_000_000),
            run: run.clone(),
            torque2: None,
        }
    }

    /// The same encoder, with the run's torque at A by step (see [`Encoder::torque2`]).
    pub fn with_torque2(mut self, torque2: Option<Vec<f64>>) -> Encoder {
        self.torque2 = torque2;
        self
    }

    /// The bytes before the first sample.
    pub fn begin(&mut self) -> Result<Vec<u8>, ExportError> {
        match self.format {
            Format::Csv => {
                let extra = if self.torque2.is_some() { ",u2" } else { "" };
                Ok(format!("{}{extra}\n", columns::csv_header()).into_bytes())
            }
            Format::Json => Ok(b"[".to_vec()),
            Format::Mcap => {
                let out = Shared::default();
                let mut w = mcap::WriteOptions::new()
                    .compression(None)
                    .profile("")
                    .disable_seeking(true)
                    .create(mcap::write::NoSeek::new(out.clone()))?;
                let schema_text =
                    columns::flat_json_schema(SCHEMA_NAME, "One sample of a pendulab run")
                        .to_string();
                let schema = w.add_schema(SCHEMA_NAME, "jsonschema", schema_text.as_bytes())?;
                let mut meta = BTreeMap::new();
                meta.insert("run_id".to_string(), self.run.id.clone());
                let channel = w.add_channel(schema, "/pendulab/sample", "json", &meta)?;
                let bytes = std::mem::take(&mut *out.0.borrow_mut());
                self.mcap = Some((w, channel, out));
                Ok(bytes)
            }
        }
    }

    /// The bytes of one page of samples.
    pub fn page(&mut self, samples: &[Sample]) -> Result<Vec<u8>, ExportError> {
        match self.format {
            Format::Csv => {
                let mut o = String::with_capacity(samples.len() * 220);
                for s in samples {
                    columns::csv_row(&mut o, s);
                    if let Some(u2) = &self.torque2 {
                        o.pop();
                        let v = usize::try_from(s.k)
                            .ok()
                            .and_then(|k| u2.get(k))
                            .copied()
                            .unwrap_or(f64::NAN);
                        o.push_str(&format!(",{v}\n"));
                    }
                }
                Ok(o.into_bytes())
            }
            Format::Json => {
                let mut o = Vec::with_capacity(samples.len() * 300);
                for s in samples {
                    if self.n > 0 {
                        o.push(b',');
                    }
                    serde_json::to_writer(&mut o, s)?;
                    self.n += 1;
                }
                Ok(o)
            }
            Format::Mcap => {
                let base_ns = self.base_ns;
                let Some((w, channel, out)) = self.mcap.as_mut() else {
                    return Ok(Vec::new());
                };
                let mut payload = Vec::with_capacity(400);
                for s in samples {
                    let t_ns = base_ns + (s.t * 1e9).max(0.0) as u64;
                    payload.clear();
                    columns::flat_json_into(&mut payload, s);
                    w.write_to_known_channel(
                        &mcap::records::MessageHeader {
                            channel_id: *channel,
                            sequence: self.n as u32,
                            log_time: t_ns,
                            publish_time: t_ns,
                        },
                        &payload,
                    )?;
                    self.n += 1;
                }
                Ok(std::mem::take(&mut *out.0.borrow_mut()))
            }
        }
    }

    /// The bytes after the last sample.
    pub fn end(&mut self) -> Result<Vec<u8>, ExportError> {
        match self.format {
            Format::Csv => Ok(Vec::new()),
            Format::Json => Ok(b"]".to_vec()),
            Format::Mcap => {
                let Some((mut w, _, out)) = self.mcap.take() else {
                    return Ok(Vec::new());
                };
                let mut m = BTreeMap::new();
                m.insert(
                    "config".to_string(),
                    serde_json::to_string(&self.run.config)?,
                );
                w.write_metadata(&mcap::records::Metadata {
                    name: "pendulab.run".into(),
                    metadata: m,
                })?;
                w.finish()?;
                drop(w);
                let bytes = std::mem::take(&mut *out.0.borrow_mut());
                Ok(bytes)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn run_and_samples(n: u64) -> (RunInfo, Vec<Sample>) {
        let cfg = pendulab_protocol::presets::table1();
        let run: RunInfo = serde_json::from_value(serde_json::json!({
            "v": 1, "id": "r1", "kind": "batch", "plant": "simulated", "state": "finished",
            "started_at_ms": 1_000, "samples": n, "config": cfg,
        }))
        .expect("a run document");
        let samples = (0..n)
            .map(|k| Sample {
                k,
                t: k as f64 * 1e-3,
                x: [0.1 * k as f64, 0.0, 1.5, 0.0],
                x_hat: [0.0; 4],
                y: [0.0; 2],
                r: [0.0; 4],
                u: (k as f64).sin(),
            })
            .collect();
        (run, samples)
    }

    fn streamed(run: &RunInfo, samples: &[Sample], format: Format, page: usize) -> Vec<u8> {
        let mut e = Encoder::new(run, format);
        let mut out = e.begin().unwrap();
        for p in samples.chunks(page) {
            out.extend(e.page(p).unwrap());
        }
        out.extend(e.end().unwrap());
        out
    }

    #[test]
    fn streamed_csv_and_json_equal_the_whole_documents() {
        let (run, samples) = run_and_samples(2_345);
        for page in [1, 7, 1000, 5000] {
            assert_eq!(
                streamed(&run, &samples, Format::Csv, page),
                csv(&samples).into_bytes()
            );
            assert_eq!(
                streamed(&run, &samples, Format::Json, page),
                serde_json::to_vec(&samples).unwrap()
            );
        }
        assert_eq!(streamed(&run, &[], Format::Json, 10), b"[]");
    }

    #[test]
    fn streamed_mcap_reads_back_every_sample_in_order() {
        let (run, samples) = run_and_samples(3_001);
        let bytes = streamed(&run, &samples, Format::Mcap, 500);
        assert!(bytes.starts_with(mcap::MAGIC) && bytes.ends_with(mcap::MAGIC));
        let msgs: Vec<_> = mcap::MessageStream::new(&bytes)
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(msgs.len(), samples.len());
        for (i, m) in msgs.iter().enumerate() {
            assert_eq!(m.sequence, i as u32);
            assert_eq!(m.log_time, 1_000_000_000 + (samples[i].t * 1e9) as u64);
        }
    }
}
