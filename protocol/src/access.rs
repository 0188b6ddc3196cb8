//! Who may do what: roles, API tokens as a resource (`/api/v1/tokens`), the caller's own
//! identity (`/api/v1/whoami`), and the log-safe form of any client-sent text.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// A token's role; each includes the ones before it.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize, JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum Role {
    /// Reads and streams; never acts.
    Observer,
    /// Creates and drives their own sessions, leases devices.
    Operator,
    /// Everything, including other people's sessions and token management.
    Admin,
}

impl Role {
    /// The wire name.
    pub fn as_str(self) -> &'static str {
        match self {
            Role::Observer => "observer",
            Role::Operator => "operator",
            Role::Admin => "admin",
        }
    }

    /// Parses a wire name.
    pub fn parse(s: &str) -> Option<Role> {
        match s {
            "observer" => Some(Role::Observer),
            "operator" => Some(Role::Operator),
            "admin" => Some(Role::Admin),
            _ => None,
        }
    }
}

/// Longest token name.
pub const MAX_TOKEN_NAME: usize = 64;
/// Longest token lifetime: ten years, in seconds.
pub const MAX_TOKEN_TTL_S: u64 = 10 * 365 * 24 * 3600;

/// `POST /api/v1/tokens`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CreateToken {
    /// Who holds it: 1..=64 characters of `A-Z a-z 0-9 . _ - @`; it names the sessions
    /// they own, so it is unique among live tokens.
    pub name: String,
    /// What it may do.
    pub role: Role,
    /// Lifetime in seconds (1..=315360000); none: until revoked.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    #[schemars(range(min = 1, max = 315_360_000))]
    pub expires_in_s: Option<u64>,
}

impl CreateToken {
    /// Checks the name's characters and length and the lifetime's range.
    pub fn validate(&self) -> crate::ValidationErrors {
        let mut e = crate::ValidationErrors::new();
        if let Err(m) = check_name(&self.name) {
            e.push("name", m);
        }
        if let Some(s) = self.expires_in_s {
            if !(1..=MAX_TOKEN_TTL_S).contains(&s) {
                e.push(
                    "expires_in_s",
                    format!("must satisfy 1 <= expires_in_s <= {MAX_TOKEN_TTL_S}"),
                );
            }
        }
        e
    }
}

/// Whether `name` is a valid token (and owner) name.
pub fn check_name(name: &str) -> Result<(), String> {
    if name.is_empty() || name.len() > MAX_TOKEN_NAME {
        return Err(format!("must be 1..={MAX_TOKEN_NAME} characters"));
    }
    if !name
        .chars()
        .all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-' | '@'))
    {
        return Err("may only hold A-Z a-z 0-9 . _ - @".into());
    }
    Ok(())
}

/// A token as listed: never its secret.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TokenInfo {
    /// Token id (not secret; used to revoke it).
    pub id: String,
    /// Who holds it.
    pub name: String,
    /// What it may do.
    pub role: Role,
    /// Creation time (ms since the Unix epoch).
    pub created_at_ms: i64,
    /// When it stops working (ms since the Unix epoch), if ever.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub expires_at_ms: Option<i64>,
}

/// `201` to `POST /api/v1/tokens`: the token, with its secret shown this once.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct CreatedToken {
    /// The token.
    #[serde(flatten)]
    pub info: TokenInfo,
    /// The bearer secret (`plb_…`); the server keeps only its hash.
    pub token: String,
}

/// `GET /api/v1/tokens`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct TokenList {
    /// Live tokens, oldest first.
    pub tokens: Vec<TokenInfo>,
}

/// `GET /api/v1/whoami`: the caller as the server sees it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct WhoAmI {
    /// The token's name (`anonymous` without auth, `public` for a tokenless reader).
    pub name: String,
    /// What the caller may do.
    pub role: Role,
    /// Whether the server checks tokens at all (false under `--no-auth`).
    pub auth: bool,
}

/// Longest client-sent text the server writes to its log.
pub const MAX_LOGGED_TEXT: usize = 200;

/// Client-sent text made safe to log: at most [`MAX_LOGGED_TEXT`] characters (longer
/// text is cut and marked with its full length), control characters escaped (`\n`,
/// `\u{1b}`), so no client can forge a log line or flood the log.
pub fn log_safe(text: &str) -> String {
    let mut out = String::with_capacity(text.len().min(MAX_LOGGED_TEXT) + 16);
    for (taken, c) in text.chars().enumerate() {
        if taken == MAX_LOGGED_TEXT {
            out.push_str(&format!("… ({} bytes in all)", text.len()));
            return out;
        }
        if c.is_control() {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Text heavy in what forges log lines: newlines, escapes, C1 controls, long runs.
    fn hostile_text() -> impl Strategy<Value = String> {
        let c = prop_oneof![
            4 => any::<char>(),
            2 => prop::char::range('\u{0}', '\u{1f}'),
            1 => prop::char::range('\u{7f}', '\u{9f}'),
            1 => Just('\n'),
            1 => Just('\\'),
        ];
        prop_oneof![
            4 => prop::collection::vec(c, 0..400).prop_map(|v| v.into_iter().collect()),
            1 => (1usize..5000, any::<char>()).prop_map(|(n, c)| std::iter::repeat_n(c, n).collect()),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig {
            cases: 1024,
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        /// No control character survives, the length is bounded whatever comes in, and the
        /// text is the client's own: its first characters (controls escaped), then, if it
        /// was longer, a mark with its full length.
        #[test]
        fn logged_text_is_escaped_bounded_and_faithful(text in hostile_text()) {
            let safe = log_safe(&text);
            prop_assert!(!safe.chars().any(char::is_control), "{:?}", safe);
            // A control character escapes to at most 6 (`\u{9f}`), others take at most 4 bytes.
            prop_assert!(safe.len() <= MAX_LOGGED_TEXT * 6 + 40, "{} bytes", safe.len());
            let kept: String = text
                .chars()
                .take(MAX_LOGGED_TEXT)
                .flat_map(|c| {
                    let e: Vec<char> = if c.is_control() { c.escape_default().collect() } else { vec![c] };
                    e
                })
                .collect();
            if text.chars().count() > MAX_LOGGED_TEXT {
                prop_assert_eq!(safe, format!("{kept}… ({} bytes in all)", text.len()));
            } else {
                prop_assert_eq!(safe, kept);
            }
        }
    }

    #[test]
    fn roles_are_ordered_and_round_trip() {
        assert!(Role::Observer < Role::Operator && Role::Operator < Role::Admin);
        for r in [Role::Observer, Role::Operator, Role::Admin] {
            assert_eq!(Role::parse(r.as_str()), Some(r));
            let json = serde_json::to_string(&r).unwrap_or_default();
            assert_eq!(json, format!("\"{}\"", r.as_str()));
        }
        assert_eq!(Role::parse("root"), None);
    }

    #[test]
    fn names_are_checked() {
        assert!(check_name("alice@lab-1.b_c").is_ok());
        for bad in ["", "a b", "a\nb", "ä", &"x".repeat(65)] {
            assert!(check_name(bad).is_err(), "{bad:?}");
        }
        let t = CreateToken {
            name: "ok".into(),
            role: Role::Observer,
            expires_in_s: Some(0),
        };
        assert_eq!(t.validate().errors[0].field, "expires_in_s");
    }

    #[test]
    fn logged_text_cannot_forge_lines_or_flood() {
        let forged = "stop\n2026-12-15T00:00:00Z INFO pendulab_server: FAKE LINE\u{1b}[31m";
        let safe = log_safe(forged);
        assert!(!safe.contains('\n') && !safe.contains('\u{1b}'), "{safe}");
        assert!(safe.contains("\\n2026") && safe.contains("FAKE LINE"));
        let huge = "a".repeat(100_000);
        let safe = log_safe(&huge);
        assert!(
            safe.chars().count() < MAX_LOGGED_TEXT + 40,
            "{}",
            safe.len()
        );
        assert!(safe.ends_with("(100000 bytes in all)"));
        assert_eq!(log_safe("é ok"), "é ok");
    }
}
