//! Transport-neutral decoding of JSON documents: one function that the HTTP and zenoh
//! adapters both call, so a misspelt field is named the same way on every transport.

use serde::de::DeserializeOwned;

use crate::error::LabError;

/// The dotted prefix under which a document's fields are named (`params` for a
/// `PUT .../params` body), so that errors name the field as it sits in a whole session.
pub trait BodyPrefix {
    /// The prefix, empty for top-level documents.
    const PREFIX: &'static str;
}

/// Parses a JSON document, naming the field of a structural error.
pub fn decode<T: DeserializeOwned + BodyPrefix>(bytes: &[u8]) -> Result<T, LabError> {
    let de = &mut serde_json::Deserializer::from_slice(bytes);
    match serde_path_to_error::deserialize::<_, T>(de) {
        Ok(v) => Ok(v),
        Err(err) => {
            let path = err.path().to_string();
            let inner = err.into_inner();
            let syntax = !matches!(inner.classify(), serde_json::error::Category::Data);
            let message = strip_position(&inner.to_string());
            let field = (!syntax).then(|| field_of(T::PREFIX, &path, &message));
            Err(LabError::BadBody {
                syntax,
                detail: message,
                field,
            })
        }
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
    pendulab_protocol::session::CreateSession => "",
    pendulab_protocol::session::SimulateRequest => "",
    pendulab_protocol::session::AnalysisRequest => "",
    pendulab_protocol::external::TorqueCmd => "",
}

#[cfg(test)]
mod tests {
    use super::*;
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
}
