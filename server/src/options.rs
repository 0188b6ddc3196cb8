//! How an option struct written once for clap and serde yields its defaults, its
//! `PENDULAB_*` variables and the precedence flag > variable > file > default.
//!
//! A field's `#[arg]` is the one definition: its id is the TOML key (a dotted path for a
//! nested table, `zenoh.listen`), its `long` the flag, its `default_value_t` the default;
//! the variable is the flag's name in capitals behind `PENDULAB_`. The defaults come from
//! clap so that `Default`, serde's `#[serde(default)]` and `--help` cannot disagree.

use clap::parser::ValueSource;

/// The prefix of every option's environment variable.
const VARIABLE_PREFIX: &str = "PENDULAB_";

/// `--max-sessions` → `PENDULAB_MAX_SESSIONS`.
pub fn variable_of(long: &str) -> String {
    format!("{VARIABLE_PREFIX}{}", long.to_uppercase().replace('-', "_"))
}

/// `cmd` with a `PENDULAB_*` variable for each flag. Only the command that reads the real
/// command line gets them: the defaults below must not depend on the environment.
pub fn with_variables(cmd: clap::Command) -> clap::Command {
    cmd.mut_args(|a| match a.get_long().map(variable_of) {
        Some(var) => a.env(var),
        None => a,
    })
}

/// The defaults of `T`'s options: what clap makes of an empty command line, no variables.
pub fn defaults<T: clap::Args + clap::FromArgMatches>() -> T {
    let cmd = T::augment_args(clap::Command::new("defaults"));
    // Infallible for every option struct here: none has a required argument, and each
    // `default_value` parses (the `defaults_parse` tests in `config` and `zenoh_link` call
    // this for both structs).
    #[allow(clippy::expect_used)]
    let matches = cmd
        .try_get_matches_from(["defaults"])
        .expect("every option has a default");
    #[allow(clippy::expect_used)]
    T::from_arg_matches(&matches).expect("every default is of its field's type")
}

/// Why the given values could not be laid over the file's: a value TOML cannot hold (an
/// integer above `i64::MAX`).
#[derive(Debug, thiserror::Error)]
#[error("cannot combine the options: {0}")]
pub struct OverlayError(String);

/// `file` with every option the command line or a variable gave (`matches`, parsed into
/// `given`) put over it: the one place the precedence is decided. Options clap filled in
/// from their defaults leave the file's value alone.
pub fn overlay<T>(file: &T, given: &T, matches: &clap::ArgMatches) -> Result<T, OverlayError>
where
    T: serde::Serialize + serde::de::DeserializeOwned,
{
    let table = |v: &T| toml::Table::try_from(v).map_err(|e| OverlayError(e.to_string()));
    let mut merged = table(file)?;
    let given = table(given)?;
    for id in matches.ids() {
        let key = id.as_str();
        let explicit = matches!(
            matches.value_source(key),
            Some(ValueSource::CommandLine | ValueSource::EnvVariable)
        );
        if !explicit {
            continue;
        }
        // Switches such as `--config` that are not options of `T` are absent from `given`.
        if let Some(value) = lookup(&given, key) {
            insert(&mut merged, key, value.clone());
        }
    }
    T::deserialize(merged).map_err(|e| OverlayError(e.to_string()))
}

/// The value at dotted `key` in `t`.
fn lookup<'t>(t: &'t toml::Table, key: &str) -> Option<&'t toml::Value> {
    match key.split_once('.') {
        Some((table, rest)) => lookup(t.get(table)?.as_table()?, rest),
        None => t.get(key),
    }
}

/// Puts `value` at dotted `key` in `t`, making the tables on the way.
fn insert(t: &mut toml::Table, key: &str, value: toml::Value) {
    match key.split_once('.') {
        Some((table, rest)) => {
            let inner = t
                .entry(table)
                .or_insert_with(|| toml::Value::Table(toml::Table::new()));
            if let toml::Value::Table(inner) = inner {
                insert(inner, rest, value);
            }
        }
        None => {
            t.insert(key.to_string(), value);
        }
    }
}
