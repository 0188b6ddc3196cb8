//! Transport-neutral decoding of JSON documents: one function that the HTTP and zenoh
//! adapters both call, so a misspelt field is named the same way on every transport.
//!
//! Creation and simulate requests are partial documents: [`decode`] merges them (RFC 7396,
//! [`pendulab_protocol::merge_patch`]) over their preset before decoding, and
//! [`decode_patch`] merges a `PATCH` body over a session's configuration. Either way the
//! merged document is decoded whole, so unknown fields and wrong types are named as usual.

use pendulab_protocol::merge_patch::merge_patch;
use pendulab_protocol::session::{CreateSession, SimulateRequest};
use pendulab_protocol::{presets, RunConfig};
use serde::de::DeserializeOwned;
use serde::Serialize;
use serde_json::Value;

use crate::error::LabError;

/// The dotted prefix under which a document's fields are named (`params` for a
/// `PUT .../params` body), so that errors name the field as it sits in a whole session.
pub trait BodyPrefix {
    /// The prefix, empty for top-level documents.
    const PREFIX: &'static str;

    /// Whether bodies are merged over [`BodyPrefix::base`] (partial documents).
    const MERGED: bool = false;

    /// The document a body is merged over (RFC 7396) before it is decoded, for documents
    /// whose parts may be partial; `None` (the default): the body is the whole document.
    fn base(_body: &Value) -> Result<Option<Value>, LabError> {
        Ok(None)
    }
}

/// Parses a JSON document (merged over its [`BodyPrefix::base`], if any), naming the
/// field of a structural error.
pub fn decode<T: DeserializeOwned + BodyPrefix>(bytes: &[u8]) -> Result<T, LabError> {
    // Only a merged document needs the detour through a Value.
    let is_object = bytes
        .iter()
        .find(|b| !b.is_ascii_whitespace())
        .is_some_and(|b| *b == b'{');
    if T::MERGED && is_object {
        let body = parse_value(bytes)?;
        if let Some(mut base) = T::base(&body)? {
            merge_parts(&mut base, &body);
            return decode_value(base);
        }
    }
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    match serde_path_to_error::deserialize::<_, T>(de) {
        Ok(v) => Ok(v),
        // Only a refused document pays for the second look (`86.0` for an integer).
        Err(e) => {
            let first = named::<T>(e);
            let Ok(mut doc) = serde_json::from_slice::<Value>(bytes) else {
                return Err(first);
            };
            if !integral_floats_as_integers(&mut doc) {
                return Err(first);
            }
            serde_path_to_error::deserialize::<_, T>(doc).map_err(|_| first)
        }
    }
}

/// JSON has one number type, and JSON Schema calls `86.0` an integer: rewrites every
/// integral float that an `f64` holds exactly (|x| < 2⁵³) as an integer, so an integer
/// field accepts it (a float field accepts an integer anyway). Whether anything changed.
fn integral_floats_as_integers(v: &mut Value) -> bool {
    const EXACT: f64 = 9_007_199_254_740_992.0; // 2^53
    match v {
        Value::Number(n) if n.is_f64() => {
            let Some(x) = n.as_f64() else { return false };
            if x.fract() != 0.0 || x.abs() >= EXACT {
                return false;
            }
            // Exact by the bound just checked.
            *v = Value::from(x as i64);
            true
        }
        Value::Array(items) => items
            .iter_mut()
            .fold(false, |changed, x| integral_floats_as_integers(x) | changed),
        Value::Object(members) => members
            .values_mut()
            .fold(false, |changed, x| integral_floats_as_integers(x) | changed),
        _ => false,
    }
}

/// Merges a `PATCH` body (RFC 7396) over `current` and decodes the result whole: the
/// changed document, or an error naming the field. `current` is not touched.
pub fn decode_patch<T: Serialize + DeserializeOwned + BodyPrefix>(
    current: &T,
    patch: &[u8],
) -> Result<T, LabError> {
    let patch = parse_value(patch)?;
    let mut doc = serde_json::to_value(current)
        .map_err(|e| LabError::Internal(format!("serializing the current document: {e}")))?;
    merge_parts(&mut doc, &patch);
    decode_value(doc)
}

/// A JSON document as a value (a syntax error is a [`LabError::BadBody`] with `syntax`).
fn parse_value(bytes: &[u8]) -> Result<Value, LabError> {
    serde_json::from_slice(bytes).map_err(|e| LabError::BadBody {
        syntax: true,
        detail: strip_position(&e.to_string()),
        field: None,
    })
}

/// Decodes a merged document, naming the field of a structural error.
fn decode_value<T: DeserializeOwned + BodyPrefix>(doc: Value) -> Result<T, LabError> {
    let mut second = doc.clone();
    serde_path_to_error::deserialize::<_, T>(doc).or_else(|e| {
        let first = named::<T>(e);
        if integral_floats_as_integers(&mut second) {
            serde_path_to_error::deserialize::<_, T>(second).map_err(|_| first)
        } else {
            Err(first)
        }
    })
}

fn named<T: BodyPrefix>(err: serde_path_to_error::Error<serde_json::Error>) -> LabError {
    let path = err.path().to_string();
    let inner = err.into_inner();
    let syntax = !matches!(inner.classify(), serde_json::error::Category::Data);
    let message = strip_position(&inner.to_string());
    let field = (!syntax).then(|| field_of(T::PREFIX, &path, &message));
    LabError::BadBody {
        syntax,
        detail: message,
        field,
    }
}

/// RFC 7396 merge, with one rule for tagged parts: a `controller` (at the top or under
/// `config`) whose patch names another `kind` replaces the base's controller instead of
/// merging into it (an LQR has no EKF fields to keep).
fn merge_parts(base: &mut Value, patch: &Value) {
    for scope in [None, Some("config")] {
        let (b, p) = match scope {
            None => (Some(&mut *base), Some(patch)),
            Some(s) => (base.get_mut(s), patch.get(s)),
        };
        let (Some(b), Some(p)) = (b, p) else { continue };
        let new_kind = p.get("controller").and_then(|c| c.get("kind"));
        let Some(Value::String(kind)) = new_kind else {
            continue;
        };
        if let Some(c) = b.get_mut("controller") {
            if c.get("kind").and_then(Value::as_str) != Some(kind.as_str()) {
                *c = Value::Object(serde_json::Map::new());
            }
        }
    }
    merge_patch(base, patch);
}

/// The configuration of a named preset (default Table 1), or an error naming `preset`.
pub fn preset_config(name: Option<&str>) -> Result<RunConfig, LabError> {
    let Some(name) = name else {
        return Ok(presets::table1());
    };
    presets::by_name(name).ok_or_else(|| {
        LabError::invalid(
            "preset",
            format!("must be one of: {}", presets::NAMES.join(", ")),
        )
    })
}

/// The preset a request body names; one that is not a string is left to the decoder.
fn preset_of(body: &Value) -> Result<RunConfig, LabError> {
    preset_config(body.get("preset").and_then(Value::as_str))
}

fn to_value<T: Serialize>(doc: &T) -> Result<Value, LabError> {
    serde_json::to_value(doc).map_err(|e| LabError::Internal(format!("serializing a preset: {e}")))
}

impl BodyPrefix for CreateSession {
    const PREFIX: &'static str = "";
    const MERGED: bool = true;

    fn base(body: &Value) -> Result<Option<Value>, LabError> {
        let cfg = preset_of(body)?;
        to_value(&CreateSession {
            params: Some(cfg.params),
            controller: Some(cfg.controller),
            maneuver: Some(cfg.maneuver),
            sensor: Some(cfg.sensor),
            loop_: Some(cfg.loop_),
            actuator: Some(cfg.actuator),
            disturbance: Some(cfg.disturbance),
            ..CreateSession::default()
        })
        .map(Some)
    }
}

/// A study's body is whole: its `base` (when given) is a whole run configuration, each of
/// whose parts takes its defaults; `preset` names the alternative.
impl BodyPrefix for pendulab_protocol::study::StudyRequest {
    const PREFIX: &'static str = "";
}

impl BodyPrefix for pendulab_protocol::identify::IdentifyOptions {
    const PREFIX: &'static str = "";
}

impl BodyPrefix for SimulateRequest {
    const PREFIX: &'static str = "";
    const MERGED: bool = true;

    fn base(body: &Value) -> Result<Option<Value>, LabError> {
        // A session's run takes the session's configuration: nothing to merge over.
        if body.get("session").is_some_and(|s| !s.is_null()) {
            return Ok(None);
        }
        let cfg = preset_of(body)?;
        to_value(&SimulateRequest {
            config: Some(cfg),
            ..SimulateRequest::default()
        })
        .map(Some)
    }
}

/// serde_json appends " at line L column C"; the field path says more.
fn strip_position(msg: &str) -> String {
    match msg.rfind(" at line ") {
        Some(i) => msg[..i].to_string(),
        None => msg.to_string(),
    }
}

/// The dotted field of an error: the prefix, the path serde reached, and for an unknown
/// field its own name (serde reports it before entering it).
fn field_of(prefix: &str, path: &str, message: &str) -> String {
    let mut parts: Vec<String> = Vec::new();
    if !prefix.is_empty() {
        parts.push(prefix.to_string());
    }
    if !path.is_empty() && path != "." {
        parts.push(path.to_string());
    }
    if let Some(rest) = message.strip_prefix("unknown field `") {
        if let Some(name) = rest.split('`').next() {
            // serde_path_to_error already names the key in some versions; never twice.
            if !path.ends_with(name) {
                parts.push(name.to_string());
            }
        }
    }
    if parts.is_empty() {
        "body".to_string()
    } else {
        parts.join(".").replace(".[", "[")
    }
}

/// Declares the prefix of document types.
#[macro_export]
macro_rules! body_prefix {
    ($($t:ty => $p:literal),* $(,)?) => {
        $(impl $crate::body::BodyPrefix for $t { const PREFIX: &'static str = $p; })*
    };
}

body_prefix! {
    pendulab_protocol::PendulumParams => "params",
    pendulab_protocol::ControllerSpec => "controller",
    pendulab_protocol::Maneuver => "maneuver",
    pendulab_protocol::SensorSpec => "sensor",
    pendulab_protocol::LoopSpec => "loop",
    pendulab_protocol::RunConfig => "",
    pendulab_protocol::session::SessionConfig => "",
    pendulab_protocol::session::AnalysisRequest => "",
    pendulab_protocol::external::TorqueCmd => "",
    pendulab_protocol::access::CreateToken => "",
    pendulab_protocol::rig::LeaseRequest => "",
}

#[cfg(test)]
mod tests {
    use super::*;
    use pendulab_protocol::session::{CreateSession, SimulateRequest};
    use pendulab_protocol::{PendulumParams, RunConfig};

    fn field(e: LabError) -> (bool, Option<String>) {
        match e {
            LabError::BadBody { syntax, field, .. } => (syntax, field),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn unknown_fields_are_named() {
        let err = decode::<PendulumParams>(
            br#"{"m1":0.3,"m2":0.5,"l1":0.3,"l2":0.3,"d1":0.01,"d2":0.01,"mass":1}"#,
        )
        .expect_err("refused");
        assert_eq!(field(err), (false, Some("params.mass".into())));
        let err = decode::<RunConfig>(br#"{"params":{"m1":"x"}}"#).expect_err("refused");
        assert_eq!(field(err), (false, Some("params.m1".into())));
        let err = decode::<RunConfig>(br#"{"params":"#).expect_err("refused");
        assert_eq!(field(err), (true, None));
    }

    #[test]
    fn creation_merges_a_partial_part_over_the_preset() {
        let c: CreateSession = decode(br#"{"params":{"m2":0.1}}"#).expect("merged");
        let p = c.params.expect("params");
        assert_eq!((p.m1, p.m2, p.l1), (0.3, 0.1, 0.3));
        assert_eq!(c.controller, Some(RunConfig::default().controller));
        let c: CreateSession =
            decode(br#"{"preset":"figure6","maneuver":{"duration_s":2}}"#).expect("merged");
        let fig6 = presets::figure6();
        assert_eq!(c.params, Some(fig6.params));
        assert_eq!(c.controller, Some(fig6.controller));
        assert_eq!(c.maneuver.expect("maneuver").duration_s, 2.0);
        // A controller of another kind replaces the preset's (no EKF fields left behind).
        let c: CreateSession = decode(br#"{"controller":{"kind":"lqr","rho":10}}"#).expect("lqr");
        assert_eq!(
            c.controller,
            Some(pendulab_protocol::ControllerSpec::Lqr(
                pendulab_protocol::LqrSpec {
                    rho: 10.0,
                    ..Default::default()
                }
            ))
        );
        // null removes a member: back to the part's own default.
        let c: CreateSession = decode(br#"{"params":{"i_o1":null}}"#).expect("null");
        assert_eq!(c.params.expect("params").i_o1, None);
    }

    #[test]
    fn merged_documents_still_name_bad_fields() {
        let err = decode::<CreateSession>(br#"{"params":{"mass":1}}"#).expect_err("refused");
        assert_eq!(field(err), (false, Some("params.mass".into())));
        let err = decode::<CreateSession>(br#"{"params":{"m1":null}}"#).expect_err("refused");
        assert_eq!(field(err), (false, Some("params".into())));
        let err = decode::<CreateSession>(br#"{"preset":"figure7"}"#).expect_err("refused");
        match err {
            LabError::Invalid(v) => assert_eq!(v.errors[0].field, "preset"),
            other => panic!("{other:?}"),
        }
        let err =
            decode::<SimulateRequest>(br#"{"config":{"loop":{"ts":"x"}}}"#).expect_err("refused");
        assert_eq!(field(err), (false, Some("config.loop.ts".into())));
        let err = decode::<CreateSession>(br#"{"params":"#).expect_err("refused");
        assert_eq!(field(err), (true, None));
    }

    #[test]
    fn integral_floats_fill_integer_fields() {
        let s: pendulab_protocol::SensorSpec = decode(br#"{"seed":42.0}"#).expect("seed");
        assert_eq!(s.seed, 42);
        let c: CreateSession = decode(br#"{"loop":{"substeps":2.0}}"#).expect("substeps");
        assert_eq!(c.loop_.expect("loop").substeps, 2);
        let err =
            decode::<pendulab_protocol::SensorSpec>(br#"{"seed":42.5}"#).expect_err("refused");
        assert_eq!(field(err), (false, Some("sensor.seed".into())));
    }

    #[test]
    fn a_patch_changes_one_field_and_keeps_the_rest() {
        use pendulab_protocol::session::SessionConfig;
        let current = SessionConfig::new(presets::figure6(), 2.0, Default::default());
        let next: SessionConfig =
            decode_patch(&current, br#"{"params":{"m2":0.1}}"#).expect("patched");
        assert_eq!(next.params.m2, 0.1);
        assert_eq!(next.params.l1, 0.2);
        assert_eq!(next.controller, current.controller);
        assert_eq!(next.real_time_factor, 2.0);
        let err = decode_patch(&current, br#"{"sensor":{"seed":-1}}"#).expect_err("refused");
        assert_eq!(field(err), (false, Some("sensor.seed".into())));
        let err = decode_patch(&current, br#"{"plant":"device"}"#).expect_err("refused");
        assert_eq!(field(err), (false, Some("plant".into())));
    }
}
