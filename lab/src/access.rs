//! Who is asking, and the one rule of what they may do to a session: observers read,
//! operators drive their own, admins drive anything. Every adapter (HTTP, WebSocket,
//! Foxglove, zenoh) asks [`crate::session::Sessions::authorize`], which applies
//! [`may`]; no adapter has its own rule.

use pendulab_protocol::access::Role;
use pendulab_protocol::session::ANONYMOUS;

use crate::error::LabError;

/// A caller the transport has identified (by a verified token, or none under `--no-auth`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Principal {
    /// The token's id, when a token identified the caller (revocation closes its streams).
    pub token_id: Option<String>,
    /// The owner name: the token's name, `anonymous` without auth, `public` for a tokenless
    /// reader under `--public-read`.
    pub name: String,
    /// What the caller may do.
    pub role: Role,
}

impl Principal {
    /// The single user of a server started with `--no-auth`: may do everything.
    pub fn anonymous() -> Self {
        Principal {
            token_id: None,
            name: ANONYMOUS.into(),
            role: Role::Admin,
        }
    }

    /// A tokenless reader of a server started with `--public-read`.
    pub fn public() -> Self {
        Principal {
            token_id: None,
            name: "public".into(),
            role: Role::Observer,
        }
    }

    /// Whether the caller's role is at least `role`.
    pub fn has(&self, role: Role) -> bool {
        self.role >= role
    }

    /// `Ok` when the caller's role is at least `role`, else a forbidden error saying which.
    pub fn require(&self, role: Role) -> Result<(), LabError> {
        if self.has(role) {
            Ok(())
        } else {
            Err(LabError::Forbidden(format!(
                "this needs the {} role; the token of {} is {}",
                role.as_str(),
                self.name,
                self.role.as_str()
            )))
        }
    }
}

/// What a caller wants to do with a session.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Act {
    /// Read its configuration, state, stats, runs; subscribe to its stream.
    Read,
    /// Change, start, stop, pause, e-stop, delete it, or command it over a stream.
    Drive,
}

/// The rule: anyone identified reads; only the owner (an operator or above) or an admin
/// drives. The forbidden error names the owner so the caller knows whose session it is.
pub fn may(who: &Principal, owner: &str, act: Act) -> Result<(), LabError> {
    match act {
        Act::Read => Ok(()),
        Act::Drive => {
            who.require(Role::Operator)?;
            if who.role == Role::Admin || who.name == owner {
                Ok(())
            } else {
                Err(LabError::Forbidden(format!(
                    "the session belongs to {owner}; {} may only read it",
                    who.name
                )))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn who(name: &str, role: Role) -> Principal {
        Principal {
            token_id: Some(format!("id-{name}")),
            name: name.into(),
            role,
        }
    }

    #[test]
    fn observers_read_operators_drive_their_own_admins_drive_all() {
        let (alice, bob) = (who("alice", Role::Operator), who("bob", Role::Operator));
        let (eve, root) = (who("eve", Role::Observer), who("root", Role::Admin));
        for p in [&alice, &bob, &eve, &root] {
            assert!(may(p, "alice", Act::Read).is_ok());
        }
        assert!(may(&alice, "alice", Act::Drive).is_ok());
        assert!(matches!(
            may(&bob, "alice", Act::Drive),
            Err(LabError::Forbidden(_))
        ));
        // An observer named like the owner still may not act.
        assert!(matches!(
            may(&who("alice", Role::Observer), "alice", Act::Drive),
            Err(LabError::Forbidden(_))
        ));
        assert!(may(&eve, "eve", Act::Drive).is_err());
        assert!(may(&root, "alice", Act::Drive).is_ok());
        assert!(may(&Principal::anonymous(), "alice", Act::Drive).is_ok());
        assert!(may(&Principal::public(), "alice", Act::Drive).is_err());
    }
}
