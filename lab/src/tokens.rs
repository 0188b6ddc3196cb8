//! API tokens: random bearer secrets (`plb_` + 256 bits in hex, so secret scanners find
//! them), stored only as their SHA-256 in the run store's `tokens` table, verified by a
//! constant-time comparison against every live token, revocable from the next request on.
//!
//! The live tokens are held in memory (a handful: a lab's staff and students); writes go to
//! SQLite first, so a token the server confirmed survives a crash, and a revoked one never
//! comes back.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::{Mutex, RwLock};

use pendulab_protocol::access::{CreateToken, CreatedToken, Role, TokenInfo};
use rusqlite::{params, Connection, OptionalExtension as _};
use sha2::{Digest as _, Sha256};
use subtle::ConstantTimeEq as _;

use crate::access::Principal;
use crate::error::LabError;
use crate::store::{now_ms, open_conn};

/// The prefix of every secret.
pub const PREFIX: &str = "plb_";
/// The admin token's file in the data directory (mode 0600).
pub const ADMIN_FILE: &str = "admin.token";

/// One live token: what it is and the hash of its secret.
struct Entry {
    info: TokenInfo,
    hash: [u8; 32],
}

impl Entry {
    fn live_at(&self, now: i64) -> bool {
        self.info.expires_at_ms.is_none_or(|e| now < e)
    }
}

/// The token table.
pub struct Tokens {
    conn: Mutex<Connection>,
    live: RwLock<Vec<Entry>>,
    /// Bumped on every revocation: open streams re-check their token.
    revoked: tokio::sync::watch::Sender<u64>,
}

fn internal(e: impl std::fmt::Display) -> LabError {
    LabError::Internal(format!("token store: {e}"))
}

fn hash(secret: &str) -> [u8; 32] {
    Sha256::digest(secret.as_bytes()).into()
}

/// A new secret: the prefix and 32 random bytes from the OS, in hex.
fn new_secret() -> Result<String, LabError> {
    let mut bytes = [0u8; 32];
    getrandom::fill(&mut bytes).map_err(|e| internal(format!("random source: {e}")))?;
    let mut s = String::with_capacity(PREFIX.len() + 64);
    s.push_str(PREFIX);
    for b in bytes {
        s.push_str(&format!("{b:02x}"));
    }
    Ok(s)
}

impl Tokens {
    /// Opens the table in the store's database `db` and loads the live tokens.
    pub fn open(db: &Path) -> Result<Tokens, LabError> {
        let conn = open_conn(db).map_err(internal)?;
        let mut live = Vec::new();
        {
            let mut stmt = conn
                .prepare(
                    "SELECT id, name, role, hash, created_ms, expires_ms FROM tokens
                     WHERE revoked_ms IS NULL ORDER BY created_ms, id",
                )
                .map_err(internal)?;
            let rows = stmt
                .query_map([], |r| {
                    Ok((
                        r.get::<_, String>(0)?,
                        r.get::<_, String>(1)?,
                        r.get::<_, String>(2)?,
                        r.get::<_, Vec<u8>>(3)?,
                        r.get::<_, i64>(4)?,
                        r.get::<_, Option<i64>>(5)?,
                    ))
                })
                .map_err(internal)?;
            for row in rows {
                let (id, name, role, h, created_at_ms, expires_at_ms) = row.map_err(internal)?;
                let (Some(role), Ok(hash)) = (Role::parse(&role), <[u8; 32]>::try_from(h)) else {
                    tracing::warn!(token = %id, "a stored token is unreadable; it is ignored");
                    continue;
                };
                live.push(Entry {
                    info: TokenInfo {
                        id,
                        name,
                        role,
                        created_at_ms,
                        expires_at_ms,
                    },
                    hash,
                });
            }
        }
        Ok(Tokens {
            conn: Mutex::new(conn),
            live: RwLock::new(live),
            revoked: tokio::sync::watch::Sender::new(0),
        })
    }

    /// Mints a token (blocking: one SQLite write). The name must be unique among live
    /// tokens: it names the sessions its holder owns.
    pub fn create(&self, req: &CreateToken) -> Result<CreatedToken, LabError> {
        req.validate().into_result()?;
        let now = now_ms();
        let expires_at_ms = req
            .expires_in_s
            .map(|s| now.saturating_add((s as i64).saturating_mul(1000)));
        let secret = new_secret()?;
        let info = TokenInfo {
            id: uuid::Uuid::new_v4().simple().to_string()[..16].to_string(),
            name: req.name.clone(),
            role: req.role,
            created_at_ms: now,
            expires_at_ms,
        };
        let entry = Entry {
            info: info.clone(),
            hash: hash(&secret),
        };
        // The write lock spans the check and the insert, so two creates cannot both win a name.
        let mut live = self.live.write().map_err(internal)?;
        if live
            .iter()
            .any(|e| e.info.name == req.name && e.live_at(now))
        {
            return Err(LabError::invalid(
                "name",
                format!("a live token is already named {}", req.name),
            ));
        }
        let conn = self.conn.lock().map_err(internal)?;
        conn.execute(
            "INSERT INTO tokens (id, name, role, hash, created_ms, expires_ms)
             VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
            params![
                info.id,
                info.name,
                info.role.as_str(),
                entry.hash.to_vec(),
                info.created_at_ms,
                info.expires_at_ms
            ],
        )
        .map_err(internal)?;
        live.push(entry);
        tracing::info!(token = %info.id, name = %info.name, role = info.role.as_str(), "token created");
        Ok(CreatedToken {
            info,
            token: secret,
        })
    }

    /// The live (unexpired, unrevoked) tokens, oldest first.
    pub fn list(&self) -> Vec<TokenInfo> {
        let now = now_ms();
        self.live
            .read()
            .map(|l| {
                l.iter()
                    .filter(|e| e.live_at(now))
                    .map(|e| e.info.clone())
                    .collect()
            })
            .unwrap_or_default()
    }

    /// Revokes a token (blocking: one SQLite write); it is refused from the next request
    /// on, and open streams of it are told.
    pub fn revoke(&self, id: &str) -> Result<(), LabError> {
        let mut live = self.live.write().map_err(internal)?;
        let Some(pos) = live.iter().position(|e| e.info.id == id) else {
            return Err(LabError::NotFound {
                what: "token",
                id: id.into(),
            });
        };
        let conn = self.conn.lock().map_err(internal)?;
        conn.execute(
            "UPDATE tokens SET revoked_ms = ?2 WHERE id = ?1",
            params![id, now_ms()],
        )
        .map_err(internal)?;
        let gone = live.remove(pos);
        drop(live);
        self.revoked.send_modify(|n| *n += 1);
        tracing::info!(token = %gone.info.id, name = %gone.info.name, "token revoked");
        Ok(())
    }

    /// Who holds `secret`, or unauthorized. Every live token's hash is compared in
    /// constant time, and all of them, so the time taken says nothing about the secret.
    pub fn verify(&self, secret: &str) -> Result<Principal, LabError> {
        let h = hash(secret);
        let now = now_ms();
        let live = self.live.read().map_err(internal)?;
        let mut found: Option<&Entry> = None;
        for e in live.iter() {
            if bool::from(e.hash.ct_eq(&h)) {
                found = Some(e);
            }
        }
        match found {
            Some(e) if e.live_at(now) => Ok(Principal {
                token_id: Some(e.info.id.clone()),
                name: e.info.name.clone(),
                role: e.info.role,
            }),
            Some(_) => Err(LabError::Unauthorized("the token has expired".into())),
            None => Err(LabError::Unauthorized(
                "the token is not valid (unknown or revoked)".into(),
            )),
        }
    }

    /// Whether the token `id` still works (not revoked, not expired).
    pub fn is_live(&self, id: &str) -> bool {
        let now = now_ms();
        self.live
            .read()
            .map(|l| l.iter().any(|e| e.info.id == id && e.live_at(now)))
            .unwrap_or(false)
    }

    /// Changes after every revocation.
    pub fn revocations(&self) -> tokio::sync::watch::Receiver<u64> {
        self.revoked.subscribe()
    }

    /// With no live admin token, mints one named `admin` and writes its secret to
    /// `<data_dir>/admin.token` (mode 0600, written whole then renamed into place).
    /// Returns the file's path when it wrote one. Never logs the secret.
    pub fn bootstrap_admin(&self, data_dir: &Path) -> Result<Option<PathBuf>, LabError> {
        let now = now_ms();
        let has_admin = self
            .live
            .read()
            .map_err(internal)?
            .iter()
            .any(|e| e.info.role == Role::Admin && e.live_at(now));
        if has_admin {
            return Ok(None);
        }
        let taken = |n: &str| self.list().iter().any(|t| t.name == n);
        let mut name = "admin".to_string();
        let mut i = 2;
        while taken(&name) {
            name = format!("admin-{i}");
            i += 1;
        }
        let created = self.create(&CreateToken {
            name,
            role: Role::Admin,
            expires_in_s: None,
        })?;
        let path = data_dir.join(ADMIN_FILE);
        write_secret(&path, &created.token)
            .map_err(|e| LabError::Unavailable(format!("cannot write {}: {e}", path.display())))?;
        Ok(Some(path))
    }

    /// The stored row count, revoked included (for tests and `/metrics`).
    pub fn stored(&self) -> Result<u64, LabError> {
        let conn = self.conn.lock().map_err(internal)?;
        conn.query_row("SELECT COUNT(*) FROM tokens", [], |r| r.get::<_, i64>(0))
            .optional()
            .map_err(internal)
            .map(|n| n.unwrap_or(0).max(0) as u64)
    }
}

/// Writes `secret` to `path` with mode 0600 from its creation on (a temporary file in the
/// same directory, renamed over the old one).
fn write_secret(path: &Path, secret: &str) -> std::io::Result<()> {
    use std::os::unix::fs::OpenOptionsExt as _;
    let tmp = path.with_extension("token.tmp");
    let _ = std::fs::remove_file(&tmp);
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(&tmp)?;
    f.write_all(secret.as_bytes())?;
    f.write_all(b"\n")?;
    f.sync_all()?;
    std::fs::rename(&tmp, path)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn fresh(name: &str) -> (PathBuf, Tokens) {
        let dir =
            std::env::temp_dir().join(format!("pendulab-tokens-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let db = dir.join("t.sqlite");
        let conn = open_conn(&db).unwrap();
        conn.execute_batch(crate::store::SCHEMA).unwrap();
        drop(conn);
        let t = Tokens::open(&db).unwrap();
        (dir, t)
    }

    #[test]
    fn secrets_verify_revoke_and_survive_a_reopen() {
        let (dir, t) = fresh("cycle");
        let c = t
            .create(&CreateToken {
                name: "alice".into(),
                role: Role::Operator,
                expires_in_s: None,
            })
            .unwrap();
        assert!(c.token.starts_with(PREFIX) && c.token.len() == PREFIX.len() + 64);
        let who = t.verify(&c.token).unwrap();
        assert_eq!((who.name.as_str(), who.role), ("alice", Role::Operator));
        assert!(matches!(t.verify("plb_00"), Err(LabError::Unauthorized(_))));
        // A second live "alice" is refused, naming the field.
        let dup = t.create(&CreateToken {
            name: "alice".into(),
            role: Role::Observer,
            expires_in_s: None,
        });
        assert!(matches!(dup, Err(LabError::Invalid(e)) if e.errors[0].field == "name"));
        // Only the hash is stored.
        let conn = open_conn(&dir.join("t.sqlite")).unwrap();
        let stored: Vec<u8> = conn
            .query_row("SELECT hash FROM tokens", [], |r| r.get(0))
            .unwrap();
        assert_eq!(stored.len(), 32);
        assert!(!String::from_utf8_lossy(&stored).contains(&c.token[4..20]));
        let reopened = Tokens::open(&dir.join("t.sqlite")).unwrap();
        assert_eq!(reopened.verify(&c.token).unwrap().name, "alice");
        let rx = reopened.revocations();
        reopened.revoke(&c.info.id).unwrap();
        assert!(rx.has_changed().unwrap());
        assert!(reopened.verify(&c.token).is_err() && !reopened.is_live(&c.info.id));
        assert!(Tokens::open(&dir.join("t.sqlite"))
            .unwrap()
            .verify(&c.token)
            .is_err());
        assert!(matches!(
            reopened.revoke(&c.info.id),
            Err(LabError::NotFound { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_admin_token_file_is_private_and_made_once() {
        use std::os::unix::fs::PermissionsExt as _;
        let (dir, t) = fresh("admin");
        let path = t.bootstrap_admin(&dir).unwrap().expect("written");
        let mode = std::fs::metadata(&path).unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        let secret = std::fs::read_to_string(&path).unwrap();
        assert_eq!(t.verify(secret.trim()).unwrap().role, Role::Admin);
        assert_eq!(t.bootstrap_admin(&dir).unwrap(), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_expired_token_is_refused() {
        let (dir, t) = fresh("expiry");
        let c = t
            .create(&CreateToken {
                name: "short".into(),
                role: Role::Observer,
                expires_in_s: Some(1),
            })
            .unwrap();
        assert!(t.verify(&c.token).is_ok());
        std::thread::sleep(std::time::Duration::from_millis(1100));
        assert!(
            matches!(t.verify(&c.token), Err(LabError::Unauthorized(m)) if m.contains("expired"))
        );
        assert!(t.list().is_empty());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
