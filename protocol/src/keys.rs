//! zenoh key expressions of a pendulab lab: every node publishes under `pendulab/<node>/…`.
//!
//! ```text
//! pendulab/<node>                               liveliness token while the node runs
//! pendulab/<node>/info                          queryable: the node's URL, version and rigs (JSON, NodeInfo)
//! pendulab/<node>/sessions                      queryable: the session list (JSON, as GET /api/v1/sessions)
//! pendulab/<node>/sessions/<id>                 liveliness token while the session exists
//! pendulab/<node>/sessions/<id>/telemetry       put: batched frames (JSON, type "frames")
//! pendulab/<node>/sessions/<id>/events          put: state changes, faults, drop notices (JSON)
//! pendulab/<node>/sessions/<id>/state           queryable: the latest frame (JSON, as GET …/state)
//! pendulab/<node>/sessions/<id>/observation     put: each period's observation for an external controller (JSON)
//! pendulab/<node>/sessions/<id>/cmd/reference   subscribed: {"theta1": rad}
//! pendulab/<node>/sessions/<id>/cmd/estop       subscribed: any payload; zero torque, run stopped
//! pendulab/<node>/sessions/<id>/cmd/torque      subscribed: {"k": step, "u": N·m} (external controller)
//! pendulab/<node>/studies/<id>/progress         put: a design study's progress (JSON, StudyProgress)
//! ```
//!
//! Plain strings: this crate does no I/O and does not depend on zenoh.

/// The first chunk of every pendulab key.
pub const ROOT: &str = "pendulab";

/// Whether `chunk` can stand as one chunk of a key expression (a node name or a session
/// id): non-empty, no `/`, no wildcard or selector characters (`*`, `$`, `#`, `?`), no
/// whitespace or control characters.
pub fn is_valid_chunk(chunk: &str) -> bool {
    !chunk.is_empty()
        && chunk.chars().all(|c| {
            !matches!(c, '/' | '*' | '$' | '#' | '?') && !c.is_whitespace() && !c.is_control()
        })
}

/// `pendulab/<node>`: the node's liveliness token.
pub fn node(node: &str) -> String {
    format!("{ROOT}/{node}")
}

/// `pendulab/<node>/info`: the node-info queryable.
pub fn info(node: &str) -> String {
    format!("{ROOT}/{node}/info")
}

/// Splits a node token `pendulab/<node>` into the node's name.
pub fn parse_node(key: &str) -> Option<&str> {
    let node = key.strip_prefix(ROOT)?.strip_prefix('/')?;
    is_valid_chunk(node).then_some(node)
}

/// `pendulab/<node>/sessions`: the session-list queryable.
pub fn sessions(node: &str) -> String {
    format!("{ROOT}/{node}/sessions")
}

/// `pendulab/<node>/sessions/<id>`: the session's liveliness token (and prefix of its keys).
pub fn session(node: &str, id: &str) -> String {
    format!("{ROOT}/{node}/sessions/{id}")
}

/// `…/sessions/<id>/telemetry`: batched frames.
pub fn telemetry(node: &str, id: &str) -> String {
    format!("{}/telemetry", session(node, id))
}

/// `…/sessions/<id>/events`: events and drop notices.
pub fn events(node: &str, id: &str) -> String {
    format!("{}/events", session(node, id))
}

/// `…/sessions/<id>/state`: the latest-frame queryable.
pub fn state(node: &str, id: &str) -> String {
    format!("{}/state", session(node, id))
}

/// `…/sessions/<id>/observation`: the external controller's per-period observations.
pub fn observation(node: &str, id: &str) -> String {
    format!("{}/observation", session(node, id))
}

/// `pendulab/<node>/studies/<id>/progress`: a design study's progress.
pub fn study_progress(node: &str, id: &str) -> String {
    format!("{ROOT}/{node}/studies/{id}/progress")
}

/// A command a session accepts over zenoh.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cmd {
    /// `cmd/reference`: a new final θ1.
    Reference,
    /// `cmd/estop`: zero torque now, the run ends stopped.
    Estop,
    /// `cmd/torque`: the external controller's torque for one step.
    Torque,
}

impl Cmd {
    /// Every command.
    pub const ALL: [Cmd; 3] = [Cmd::Reference, Cmd::Estop, Cmd::Torque];

    /// The last chunk of its key.
    pub fn as_str(self) -> &'static str {
        match self {
            Cmd::Reference => "reference",
            Cmd::Estop => "estop",
            Cmd::Torque => "torque",
        }
    }
}

/// `…/sessions/<id>/cmd/<cmd>`.
pub fn cmd(node: &str, id: &str, cmd: Cmd) -> String {
    format!("{}/cmd/{}", session(node, id), cmd.as_str())
}

/// Splits a session key `pendulab/<node>/sessions/<id>` into `(node, id)`.
pub fn parse_session(key: &str) -> Option<(&str, &str)> {
    let mut parts = key.split('/');
    let (Some(ROOT), Some(node), Some("sessions"), Some(id), None) = (
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
        parts.next(),
    ) else {
        return None;
    };
    Some((node, id))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout() {
        assert_eq!(node("a"), "pendulab/a");
        assert_eq!(sessions("a"), "pendulab/a/sessions");
        assert_eq!(telemetry("a", "s1"), "pendulab/a/sessions/s1/telemetry");
        assert_eq!(
            cmd("a", "s1", Cmd::Estop),
            "pendulab/a/sessions/s1/cmd/estop"
        );
        assert_eq!(parse_session("pendulab/a/sessions/s1"), Some(("a", "s1")));
        assert_eq!(study_progress("a", "x"), "pendulab/a/studies/x/progress");
        assert_eq!(parse_session("pendulab/a/sessions/s1/state"), None);
        assert_eq!(parse_session("pendulab/a"), None);
        assert_eq!(info("a"), "pendulab/a/info");
        assert_eq!(parse_node("pendulab/a"), Some("a"));
        assert_eq!(parse_node("pendulab/a/sessions"), None);
        assert_eq!(parse_node("pendulab"), None);
    }

    #[test]
    fn chunks() {
        assert!(is_valid_chunk("rig-1.lab"));
        for bad in ["", "a/b", "*", "a*", "$x", "a#", "a?", "a b"] {
            assert!(!is_valid_chunk(bad), "{bad:?}");
        }
    }
}
