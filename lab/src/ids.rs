//! Resources by a unique prefix of their id, as people copy them from a table or the
//! dashboard (which shows the first 8 characters of a uuid).
//!
//! Only text that could be a shortened uuid is looked up: 4 to 35 characters of lowercase
//! hex and hyphens. A full id, a name, or anything else is left for the exact lookup to
//! find or not. Fewer than 4 characters never resolve, so a stray `a` cannot name (and
//! delete) a session by chance.

use crate::error::LabError;

/// The shortest prefix that is looked up.
pub const MIN_PREFIX: usize = 4;
/// A uuid's length as text: a full id is never a prefix.
pub const FULL_ID: usize = 36;
/// Candidates named in an ambiguity, at most.
pub const MAX_CANDIDATES: usize = 10;

/// The kinds of resource addressed by a uuid in a path.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum IdKind {
    /// A session.
    Session,
    /// A recorded run.
    Run,
    /// A design study.
    Study,
    /// A registered rig.
    Device,
}

impl IdKind {
    /// The resource's name in messages (`session`).
    pub fn what(self) -> &'static str {
        match self {
            IdKind::Session => "session",
            IdKind::Run => "run",
            IdKind::Study => "study",
            IdKind::Device => "device",
        }
    }
}

/// Whether `text` is worth a prefix lookup.
pub fn is_prefix(text: &str) -> bool {
    (MIN_PREFIX..FULL_ID).contains(&text.len())
        && text
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b) || b == b'-')
}

/// The one id among `candidates` (ids that start with `prefix`, at most
/// [`MAX_CANDIDATES`] + 1 of them): `None` when there is none, a conflict naming them when
/// there are several.
pub fn pick(
    kind: IdKind,
    prefix: &str,
    mut candidates: Vec<String>,
) -> Result<Option<String>, LabError> {
    candidates.retain(|c| c.starts_with(prefix));
    candidates.sort();
    candidates.dedup();
    match candidates.len() {
        0 => Ok(None),
        1 => Ok(candidates.pop()),
        _ => {
            let more = candidates.len() > MAX_CANDIDATES;
            candidates.truncate(MAX_CANDIDATES);
            Err(LabError::Ambiguous {
                what: kind.what(),
                prefix: prefix.to_string(),
                candidates,
                more,
            })
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_shortened_uuids_are_looked_up() {
        assert!(is_prefix("3db1ed41"));
        assert!(is_prefix("3db1"));
        assert!(is_prefix("3db1ed41-7c2a"));
        assert!(!is_prefix("3db"), "too short to be safe");
        assert!(
            !is_prefix("3db1ed41-7c2a-4b8e-9d1f-0a1b2c3d4e5f"),
            "a full id"
        );
        assert!(!is_prefix("table1"), "a name");
        assert!(!is_prefix("3DB1ED41"), "ids are lowercase");
        assert!(!is_prefix("3db1%2F"));
    }

    #[test]
    fn one_match_resolves_none_passes_several_conflict_naming_them() {
        let ids = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
        assert_eq!(
            pick(IdKind::Run, "3db1", ids(&["3db1ed41-x", "77aa-y"])).unwrap(),
            Some("3db1ed41-x".to_string())
        );
        assert_eq!(pick(IdKind::Run, "3db1", ids(&["77aa-y"])).unwrap(), None);
        let e = pick(
            IdKind::Session,
            "3db1",
            ids(&["3db1ed41-x", "3db1ff00-z", "9"]),
        )
        .unwrap_err();
        let LabError::Ambiguous {
            what,
            candidates,
            more,
            ..
        } = &e
        else {
            panic!("{e:?}")
        };
        assert_eq!(*what, "session");
        assert_eq!(candidates, &ids(&["3db1ed41-x", "3db1ff00-z"]));
        assert!(!more);
        assert!(e.to_string().contains("3db1ed41-x, 3db1ff00-z"), "{e}");
        let many: Vec<String> = (0..MAX_CANDIDATES + 1)
            .map(|i| format!("3db1{i:02}"))
            .collect();
        let LabError::Ambiguous {
            candidates, more, ..
        } = pick(IdKind::Study, "3db1", many).unwrap_err()
        else {
            panic!()
        };
        assert_eq!(candidates.len(), MAX_CANDIDATES);
        assert!(more);
    }
}
