//! The module layering the crates' docs promise, checked against their sources: in each
//! layered module list (a `# Layout` section of `lib.rs` or `mod.rs`), a module may name
//! only modules listed above it, so there are no import cycles and no arrow points up.
//! The lab's own dependency list keeps transport crates out.

use std::path::{Path, PathBuf};

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate sits in the workspace")
        .to_path_buf()
}

/// The module names of a `# Layout` list, in order (`//! - [`name`]: …`).
fn layout(doc_file: &Path) -> Vec<String> {
    let text = std::fs::read_to_string(doc_file).expect("readable");
    text.lines()
        .filter_map(|l| l.trim_start().strip_prefix("//! - [`"))
        .filter_map(|l| l.split('`').next())
        .filter(|n| n.chars().all(|c| c.is_ascii_lowercase() || c == '_'))
        .map(String::from)
        .collect()
}

/// How much of a folder module a check reads.
#[derive(Clone, Copy)]
enum Folders {
    /// Its `mod.rs` only (the folder's own layout list checks the rest).
    ModRs,
    /// Every file in it: what the folder as a whole imports.
    Whole,
}

/// The source of module `name` under `dir` (`name.rs`, or `name/mod.rs` or every file of
/// `name/`), without comments and without `#[cfg(test)]` tails.
fn code(dir: &Path, name: &str, folders: Folders) -> String {
    let folder = dir.join(name);
    if let (Folders::Whole, true) = (folders, folder.is_dir()) {
        let mut files: Vec<PathBuf> = std::fs::read_dir(&folder)
            .expect("readable folder")
            .map(|e| e.expect("a folder entry").path())
            .filter(|p| p.extension().is_some_and(|e| e == "rs"))
            .collect();
        files.sort();
        return files
            .iter()
            .map(|f| code_of(f.as_path()))
            .collect::<Vec<_>>()
            .join("\n");
    }
    let file = [dir.join(format!("{name}.rs")), folder.join("mod.rs")]
        .into_iter()
        .find(|p| p.exists())
        .unwrap_or_else(|| panic!("no source for module {name} in {}", dir.display()));
    code_of(&file)
}

/// One file's code, without comments and without its `#[cfg(test)]` tail.
fn code_of(file: &Path) -> String {
    let text = std::fs::read_to_string(file).expect("readable");
    let text = text.split("#[cfg(test)]").next().unwrap_or("");
    text.lines()
        .filter(|l| !l.trim_start().starts_with("//"))
        .collect::<Vec<_>>()
        .join("\n")
}

/// Whether `code` names module `m` through `prefix` (`crate::` or `super::`).
fn names(code: &str, prefix: &str, m: &str) -> bool {
    let pat = format!("{prefix}{m}");
    code.match_indices(&pat).any(|(i, _)| {
        let before_ok = code[..i]
            .chars()
            .last()
            .is_none_or(|c| !(c.is_alphanumeric() || c == '_'));
        let after = code[i + pat.len()..].chars().next();
        before_ok && after.is_none_or(|c| !(c.is_alphanumeric() || c == '_'))
    })
}

/// Every module of the list at `doc_file` names only modules above it.
fn check(doc_file: &Path, dir: &Path, prefix: &str, folders: Folders) -> Vec<String> {
    let order = layout(doc_file);
    assert!(order.len() >= 3, "no layout list in {}", doc_file.display());
    let mut upward = Vec::new();
    for (i, m) in order.iter().enumerate() {
        let src = code(dir, m, folders);
        for other in &order[i + 1..] {
            if names(&src, prefix, other) {
                upward.push(format!("{m} → {other} (in {})", dir.display()));
            }
        }
    }
    upward
}

#[test]
fn no_module_imports_one_above_it() {
    let ws = workspace();
    let mut upward = Vec::new();
    upward.extend(check(
        &ws.join("lab/src/lib.rs"),
        &ws.join("lab/src"),
        "crate::",
        Folders::ModRs,
    ));
    upward.extend(check(
        &ws.join("server/src/lib.rs"),
        &ws.join("server/src"),
        "crate::",
        Folders::ModRs,
    ));
    upward.extend(check(
        &ws.join("server/src/http/mod.rs"),
        &ws.join("server/src/http"),
        "super::",
        Folders::ModRs,
    ));
    // The CLI's folders (offline, emulate, remote) as wholes: no folder reaches one above.
    upward.extend(check(
        &ws.join("client-cli/src/lib.rs"),
        &ws.join("client-cli/src"),
        "crate::",
        Folders::Whole,
    ));
    upward.extend(check(
        &ws.join("client-cli/src/offline/mod.rs"),
        &ws.join("client-cli/src/offline"),
        "crate::offline::",
        Folders::ModRs,
    ));
    assert!(upward.is_empty(), "imports that point up: {upward:#?}");
}

#[test]
fn the_lab_knows_no_transport() {
    let manifest =
        std::fs::read_to_string(workspace().join("lab/Cargo.toml")).expect("lab manifest");
    let deps = manifest
        .split("[dependencies]")
        .nth(1)
        .and_then(|d| d.split("\n[").next())
        .expect("a dependency table");
    for banned in ["axum", "hyper", "tower", "zenoh", "tungstenite"] {
        assert!(
            !deps.lines().any(|l| l.trim_start().starts_with(banned)),
            "pendulab-lab depends on {banned}"
        );
    }
}
