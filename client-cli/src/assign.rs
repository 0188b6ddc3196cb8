//! `--set PATH=VALUE`, one vocabulary for every command, offline or against a server: a
//! dotted path into the configuration document and a JSON value, checked against the wire
//! types' JSON Schema before anything is simulated or sent.
//!
//! The schema is the one the server's OpenAPI document is assembled from (`schemars` on the
//! protocol crate's types), so the paths the CLI accepts are the members the server knows:
//! `params.m2`, `controller.kind`, `controller.rho`, `maneuver.schedule.rule`, `loop.u_max`,
//! `real_time_factor`. A value is JSON when it parses as JSON (`0.2`, `null`, `[1,2]`,
//! `{"kind":"lqr"}`), else a string (`lqr`). The assignments, in order, make one partial
//! document that the server merges (RFC 7396) over the preset or the session: `null`
//! removes a member (back to its default). Types and ranges are checked where the document
//! is resolved: offline by the same validation the server runs, online by the server (a
//! 422 naming the field).
//!
//! The short names of the paper's symbols are aliases of their paths, the same everywhere
//! ([`ALIASES`]): `m2=0.4` is `params.m2=0.4`, `u_max=1.2` is `loop.u_max=1.2`.

use pendulab_protocol::session::{CreateSession, SessionConfig};
use pendulab_protocol::RunConfig;
use schemars::JsonSchema;
use serde_json::{Map, Value};

use crate::CliError;

/// One `PATH=VALUE`.
#[derive(Debug, Clone, PartialEq)]
pub struct Assignment {
    /// The path's members, outermost first (`["params", "m2"]`).
    pub path: Vec<String>,
    /// The value to put there.
    pub value: Value,
    /// The short name it was written as (`m2`), if any.
    pub alias: Option<&'static str>,
}

impl Assignment {
    /// The path as written, `params.m2`.
    pub fn dotted(&self) -> String {
        self.path.join(".")
    }
}

/// The short names and the paths they stand for. `noise_std` sets both angles' σ. A path
/// into `plant` (the simulated truth) starts from a copy of `params` offline, so one
/// `plant.m2=…` changes one thing.
pub const ALIASES: &[(&str, &str)] = &[
    ("m1", "params.m1"),
    ("m2", "params.m2"),
    ("l1", "params.l1"),
    ("l2", "params.l2"),
    ("d1", "params.d1"),
    ("d2", "params.d2"),
    ("g", "params.g"),
    ("i_o1", "params.i_o1"),
    ("i_g2", "params.i_g2"),
    ("r1", "params.r1"),
    ("r2", "params.r2"),
    ("cf1", "params.cf1"),
    ("cf2", "params.cf2"),
    ("cf_k", "params.cf_k"),
    ("ir", "params.ir"),
    ("gr", "params.gr"),
    ("rho", "controller.rho"),
    ("eta", "controller.eta"),
    ("ts", "loop.ts"),
    ("u_max", "loop.u_max"),
    ("theta2_limit", "loop.theta2_limit_rad"),
    ("theta1_min", "loop.theta1_min_rad"),
    ("theta1_max", "loop.theta1_max_rad"),
    ("omega1_limit", "loop.omega1_limit_rad_s"),
    ("omega2_limit", "loop.omega2_limit_rad_s"),
    ("duration", "maneuver.duration_s"),
    ("seed", "sensor.seed"),
    ("noise_std", "sensor.noise_std_rad"),
    ("velocity_noise_std", "sensor.velocity_noise_std_rad_s"),
    ("delay_steps", "sensor.delay_steps"),
    ("torque_noise_std", "actuator.noise_std_nm"),
    ("torque_response", "actuator.response"),
];

/// Parses `PATH=VALUE` (clap's value parser): non-empty dotted members, or a short name of
/// [`ALIASES`], then the value.
pub fn parse(s: &str) -> Result<Assignment, String> {
    let Some((path, value)) = s.split_once('=') else {
        return Err(format!(
            "expected PATH=VALUE (e.g. params.m2=0.2), got '{s}'"
        ));
    };
    let path = path.trim();
    if path.is_empty() {
        return Err(format!("missing the path before '=' in '{s}'"));
    }
    let members: Vec<String> = path.split('.').map(|m| m.trim().to_string()).collect();
    if members.iter().any(String::is_empty) {
        return Err(format!(
            "'{path}' has an empty member (a dotted path is a.b.c)"
        ));
    }
    let mut value =
        serde_json::from_str(value.trim()).unwrap_or_else(|_| Value::String(value.to_string()));
    if let [name] = members.as_slice() {
        if let Some((short, dotted)) = ALIASES.iter().find(|(a, _)| a == name) {
            if *short == "noise_std" && value.is_number() {
                value = Value::Array(vec![value.clone(), value]);
            }
            return Ok(Assignment {
                path: dotted.split('.').map(str::to_string).collect(),
                value,
                alias: Some(short),
            });
        }
    }
    Ok(Assignment {
        path: members,
        value,
        alias: None,
    })
}

/// Which document the assignments build.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Document {
    /// `POST /api/v1/sessions` (a `CreateSession`: the configuration parts, `plant`,
    /// `real_time_factor`).
    CreateSession,
    /// `PATCH /api/v1/sessions/{id}` (a partial `SessionConfig`).
    SessionPatch,
    /// `config` of `POST /api/v1/runs/simulate` (a partial `RunConfig`: no wall clock).
    BatchConfig,
}

impl Document {
    fn schema(self) -> Value {
        fn of<T: JsonSchema>() -> Value {
            schemars::schema_for!(T).to_value()
        }
        match self {
            Document::CreateSession => of::<CreateSession>(),
            Document::SessionPatch => of::<SessionConfig>(),
            Document::BatchConfig => of::<RunConfig>(),
        }
    }
}

/// The partial document the assignments make, after checking each path against `doc`'s
/// schema. An unknown member is a usage error naming it and the members that exist.
pub fn build(doc: Document, assignments: &[Assignment]) -> Result<Map<String, Value>, CliError> {
    let schema = doc.schema();
    let mut problems = Vec::new();
    for a in assignments {
        if let Err(why) = check(&schema, &a.path) {
            let hint = match (doc, a.path[0].as_str()) {
                (Document::BatchConfig, "real_time_factor" | "plant") => {
                    " (a batch run has no wall clock or rig: add --real-time)"
                }
                _ if a.path.len() == 1 => " (or a short name: m1, m2, rho, u_max, … see --help)",
                _ => "",
            };
            problems.push(format!("--set {}: {why}{hint}", a.dotted()));
        }
    }
    if !problems.is_empty() {
        return Err(CliError::Usage(problems));
    }
    let mut out = Map::new();
    for a in assignments {
        insert(&mut out, &a.path, a.value.clone());
    }
    Ok(out)
}

/// Puts `value` at `path`, making the objects on the way (an earlier non-object value on the
/// way is replaced, as a merge patch would).
fn insert(doc: &mut Map<String, Value>, path: &[String], value: Value) {
    let Some((last, outer)) = path.split_last() else {
        return;
    };
    let mut at = doc;
    for m in outer {
        let slot = at.entry(m.clone()).or_insert(Value::Null);
        if !slot.is_object() {
            *slot = Value::Object(Map::new());
        }
        let Value::Object(next) = slot else {
            return; // unreachable: made an object just above
        };
        at = next;
    }
    at.insert(last.clone(), value);
}

/// The schema that is always satisfied (a free-form member).
static ANY: Value = Value::Bool(true);

/// Checks that `path` names a member of `root`'s document, through `$ref`s and the
/// `oneOf`/`anyOf`/`allOf` branches (a path is fine if any branch has it: `controller.rho`
/// exists for the LQR kinds).
fn check(root: &Value, path: &[String]) -> Result<(), String> {
    let mut here: Vec<&Value> = vec![root];
    for (depth, name) in path.iter().enumerate() {
        let mut next = Vec::new();
        for s in &here {
            member(root, s, name, &mut next);
        }
        if next.is_empty() {
            let at = if depth == 0 {
                "the document".to_string()
            } else {
                format!("'{}'", path[..depth].join("."))
            };
            let mut known = Vec::new();
            for s in &here {
                member_names(root, s, &mut known);
            }
            known.sort();
            known.dedup();
            return Err(if known.is_empty() {
                format!(
                    "{at} is {}, it has no members: set it whole ({}=VALUE)",
                    kind(root, &here),
                    path[..depth].join(".")
                )
            } else {
                format!("{at} has no member '{name}' (known: {})", known.join(", "))
            });
        }
        here = next;
    }
    Ok(())
}

/// Follows a local `$ref` (`#/$defs/Name`); anything else is returned as is.
fn resolve<'a>(root: &'a Value, s: &'a Value) -> &'a Value {
    let mut s = s;
    // A chain of refs is short; the bound only guards against a cycle.
    for _ in 0..16 {
        let Some(r) = s.get("$ref").and_then(Value::as_str) else {
            break;
        };
        let Some(pointer) = r.strip_prefix('#') else {
            break;
        };
        match root.pointer(pointer) {
            Some(t) => s = t,
            None => break,
        }
    }
    s
}

/// The branches of a combinator schema.
fn branches(s: &Value) -> impl Iterator<Item = &Value> {
    ["oneOf", "anyOf", "allOf"]
        .into_iter()
        .filter_map(|k| s.get(k).and_then(Value::as_array))
        .flatten()
}

/// Whether a schema says nothing about its members (`true`, `{}`, or an object type with
/// neither `properties` nor `additionalProperties`).
fn free_form(s: &Value) -> bool {
    match s {
        Value::Bool(b) => *b,
        Value::Object(o) => {
            o.is_empty()
                || (has_type(s, "object")
                    && !o.contains_key("properties")
                    && !o.contains_key("additionalProperties"))
        }
        _ => false,
    }
}

fn has_type(s: &Value, t: &str) -> bool {
    match s.get("type") {
        Some(Value::String(x)) => x == t,
        Some(Value::Array(xs)) => xs.iter().any(|x| x == t),
        _ => false,
    }
}

/// Collects the schemas member `name` of `s` may have.
fn member<'a>(root: &'a Value, s: &'a Value, name: &str, out: &mut Vec<&'a Value>) {
    let s = resolve(root, s);
    if free_form(s) {
        out.push(&ANY);
        return;
    }
    for b in branches(s) {
        member(root, b, name, out);
    }
    if let Some(p) = s.get("properties").and_then(|p| p.get(name)) {
        out.push(p);
    } else if let Some(extra) = s
        .get("additionalProperties")
        .filter(|a| **a != Value::Bool(false))
    {
        // A map: any member name, each of this schema.
        out.push(extra);
    }
}

/// Collects the member names `s` declares.
fn member_names(root: &Value, s: &Value, out: &mut Vec<String>) {
    let s = resolve(root, s);
    for b in branches(s) {
        member_names(root, b, out);
    }
    if let Some(p) = s.get("properties").and_then(Value::as_object) {
        out.extend(p.keys().cloned());
    }
}

/// What a member without members is, for the message ("a number", "an array").
fn kind(root: &Value, schemas: &[&Value]) -> String {
    let mut kinds = Vec::new();
    fn collect(root: &Value, s: &Value, kinds: &mut Vec<&'static str>) {
        let s = resolve(root, s);
        for b in branches(s) {
            collect(root, b, kinds);
        }
        for (t, name) in [
            ("number", "a number"),
            ("integer", "an integer"),
            ("string", "a string"),
            ("boolean", "a boolean"),
            ("array", "an array"),
        ] {
            if has_type(s, t) {
                kinds.push(name);
            }
        }
        if s.get("enum").is_some() || s.get("const").is_some() {
            kinds.push("a fixed value");
        }
    }
    for s in schemas {
        collect(root, s, &mut kinds);
    }
    kinds.dedup();
    if kinds.is_empty() {
        "a value".to_string()
    } else {
        kinds.join(" or ")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn sets(list: &[&str]) -> Vec<Assignment> {
        list.iter().map(|s| parse(s).unwrap()).collect()
    }

    #[test]
    fn values_are_json_when_they_parse_else_strings() {
        let a = parse("params.m2=0.2").unwrap();
        assert_eq!(a.path, ["params", "m2"]);
        assert_eq!(a.value, json!(0.2));
        assert_eq!(parse("controller.kind=lqr").unwrap().value, json!("lqr"));
        assert_eq!(parse("loop.u_max=null").unwrap().value, Value::Null);
        assert_eq!(
            parse("maneuver.initial=[0.7,0,1.57,0]").unwrap().value,
            json!([0.7, 0, 1.57, 0])
        );
        assert_eq!(
            parse("x= a=b ").unwrap().value,
            json!(" a=b "),
            "split at the first ="
        );
        assert!(parse("params.m2").unwrap_err().contains("PATH=VALUE"));
        assert!(parse("=1").unwrap_err().contains("missing the path"));
        assert!(parse("params..m2=1").unwrap_err().contains("empty member"));
    }

    #[test]
    fn short_names_are_their_paths_in_every_document() {
        for (short, dotted) in ALIASES {
            let a = parse(&format!("{short}=0.5")).unwrap();
            assert_eq!(a.dotted(), *dotted);
            assert_eq!(a.alias, Some(*short));
            for doc in [
                Document::CreateSession,
                Document::SessionPatch,
                Document::BatchConfig,
            ] {
                assert!(
                    build(doc, std::slice::from_ref(&a)).is_ok(),
                    "{short} in {doc:?}"
                );
            }
        }
        assert_eq!(parse("noise_std=0.01").unwrap().value, json!([0.01, 0.01]));
        assert_eq!(parse("params.m2=0.4").unwrap().alias, None);
        assert_eq!(
            Value::Object(build(Document::BatchConfig, &sets(&["m2=0.4", "u_max=1.2"])).unwrap()),
            json!({"params": {"m2": 0.4}, "loop": {"u_max": 1.2}})
        );
    }

    #[test]
    fn known_paths_build_one_partial_document_in_order() {
        let doc = build(
            Document::CreateSession,
            &sets(&[
                "params.m2=0.1",
                "controller.kind=lqr",
                "controller.rho=10",
                "maneuver.duration_s=2",
                "maneuver.schedule.rule=ramp",
                "loop.u_max=null",
                "real_time_factor=5",
                "params.m2=0.25",
            ]),
        )
        .unwrap();
        assert_eq!(
            Value::Object(doc),
            json!({
                "params": {"m2": 0.25},
                "controller": {"kind": "lqr", "rho": 10},
                "maneuver": {"duration_s": 2, "schedule": {"rule": "ramp"}},
                "loop": {"u_max": null},
                "real_time_factor": 5,
            })
        );
        // A whole part, then a member of it.
        let doc = build(
            Document::SessionPatch,
            &sets(&[r#"params={"m1":0.3}"#, "params.m2=0.2"]),
        )
        .unwrap();
        assert_eq!(
            Value::Object(doc),
            json!({"params": {"m1": 0.3, "m2": 0.2}})
        );
    }

    #[test]
    fn unknown_paths_are_usage_errors_naming_what_exists() {
        let e = build(Document::CreateSession, &sets(&["params.mass=1"])).unwrap_err();
        assert_eq!(e.exit_code(), 2);
        let text = e.to_string();
        assert!(
            text.contains("--set params.mass: 'params' has no member 'mass' (known: ")
                && text.contains("m2"),
            "{text}"
        );
        let text = build(Document::SessionPatch, &sets(&["mass=0.1", "loop.ts.x=1"]))
            .unwrap_err()
            .to_string();
        assert!(
            text.contains("--set mass: the document has no member 'mass' (known: actuator, commands, controller, disturbance, loop, maneuver, params, plant, real_time_factor, sensor)"),
            "{text}"
        );
        assert!(
            text.contains("--set loop.ts.x: 'loop.ts' is a number, it has no members"),
            "every problem is listed: {text}"
        );
        let text = build(Document::BatchConfig, &sets(&["real_time_factor=2"]))
            .unwrap_err()
            .to_string();
        assert!(text.contains("add --real-time"), "{text}");
        let text = build(Document::SessionPatch, &sets(&["controller.bogus=1"]))
            .unwrap_err()
            .to_string();
        assert!(
            text.contains("'controller' has no member 'bogus'")
                && text.contains("deadline_us")
                && text.contains("rho"),
            "the members of every controller kind are offered: {text}"
        );
        // A session's `plant` is the simulated truth's parameters; at creation it names the rig.
        assert!(build(Document::SessionPatch, &sets(&["plant.mass=1"])).is_err());
        assert!(build(Document::SessionPatch, &sets(&["plant.m2=0.3"])).is_ok());
        assert!(build(Document::CreateSession, &sets(&["plant=simulated"])).is_ok());
    }

    #[test]
    fn every_controller_kind_s_members_are_reachable() {
        for path in [
            "controller.kind=external",
            "controller.deadline_us=500",
            "controller.fallback=hold",
            "controller.use_true_state=true",
            "controller.u=0.1",
            "sensor.noise_std_rad=[0.001,0.001]",
            "sensor.seed=7",
            "loop.theta2_limit_rad=0.5",
        ] {
            build(Document::CreateSession, &sets(&[path]))
                .unwrap_or_else(|e| panic!("{path}: {e}"));
        }
    }
}
