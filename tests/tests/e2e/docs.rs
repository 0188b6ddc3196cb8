//! The docs' snippets, held to what they say: every ```sh block of README.md and docs/*.md
//! runs here, in bash with `set -euo pipefail`, against a real server (auth on, its data in
//! `./pendulab-data` as a first start leaves it) with the real `pendulab` CLI on PATH; or one
//! of its lines says why not (`# not run by the tests: …`), visible to the reader. Every
//! ```json block parses.
//!
//! Two things are the test's, not the snippet's: the docs' `http://127.0.0.1:8080` becomes
//! the test server's address, and `curl` fails on an HTTP error (`--fail-with-body`), so a
//! snippet whose request the server refuses fails here too.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use pendulab_test_support::{cli_binary, Server, TempDir};

/// A line of a shell snippet the tests do not run, followed by the reason.
const NOT_RUN: &str = "# not run by the tests:";
/// The address the docs write for a server on its defaults.
const DOCS_SERVER: &str = "http://127.0.0.1:8080";
/// One snippet's longest run (a real-time run of a few seconds, a few simulations).
const SNIPPET_TIMEOUT: Duration = Duration::from_secs(180);

/// A fenced block of a doc.
struct Snippet {
    /// `README.md` or `docs/NAME.md`, for the failure message.
    file: String,
    /// The line of its opening fence.
    line: usize,
    /// The fence's language (`sh`, `json`, …).
    lang: String,
    /// Its lines, without the fences.
    text: String,
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("the tests crate sits in the workspace")
        .to_path_buf()
}

/// The docs a newcomer reads: the README and every page of `docs/`.
fn doc_files() -> Vec<PathBuf> {
    let ws = workspace();
    let mut files: Vec<PathBuf> = std::fs::read_dir(ws.join("docs"))
        .expect("docs/")
        .map(|e| e.expect("a docs/ entry").path())
        .filter(|p| p.extension().is_some_and(|e| e == "md"))
        .collect();
    files.sort();
    files.insert(0, ws.join("README.md"));
    files
}

/// Every fenced block of `path`.
fn snippets_of(path: &Path) -> Vec<Snippet> {
    let text = std::fs::read_to_string(path).expect("readable doc");
    let name = path
        .strip_prefix(workspace())
        .unwrap_or(path)
        .display()
        .to_string();
    let mut out = Vec::new();
    let mut open: Option<(usize, String, Vec<&str>)> = None;
    for (i, line) in text.lines().enumerate() {
        match (&mut open, line.strip_prefix("```")) {
            (None, Some(lang)) => open = Some((i + 1, lang.trim().to_string(), Vec::new())),
            (Some(_), Some("")) => {
                if let Some((at, lang, lines)) = open.take() {
                    out.push(Snippet {
                        file: name.clone(),
                        line: at,
                        lang,
                        text: lines.join("\n"),
                    });
                }
            }
            (Some((_, _, lines)), _) => lines.push(line),
            (None, None) => {}
        }
    }
    assert!(open.is_none(), "{name}: a code fence is never closed");
    out
}

fn all_snippets() -> Vec<Snippet> {
    doc_files()
        .iter()
        .flat_map(|f| snippets_of(f.as_path()))
        .collect()
}

/// Runs `script` in bash in `dir`, bounded; `Err` with what it printed when it fails.
fn run_script(script: &str, dir: &Path, server: &Server, path: &str) -> Result<(), String> {
    let prelude = "set -euo pipefail\nshopt -s expand_aliases\n\
                   curl() { command curl --fail-with-body \"$@\"; }\n";
    let (out_path, err_path) = (dir.join(".snippet.stdout"), dir.join(".snippet.stderr"));
    let out_file = std::fs::File::create(&out_path).map_err(|e| e.to_string())?;
    let err_file = std::fs::File::create(&err_path).map_err(|e| e.to_string())?;
    let mut child = Command::new("bash")
        .arg("-c")
        .arg(format!("{prelude}{script}"))
        .current_dir(dir)
        .env("PATH", path)
        .env("PENDULAB_SERVER", &server.base)
        .env("PENDULAB_TOKEN", server.token().unwrap_or_default())
        .stdin(Stdio::null())
        // Files, not pipes: a snippet may print more than a pipe holds (a run's CSV), and
        // nothing reads a pipe while the loop below waits.
        .stdout(out_file.try_clone().map_err(|e| e.to_string())?)
        .stderr(err_file.try_clone().map_err(|e| e.to_string())?)
        .spawn()
        .map_err(|e| format!("bash: {e}"))?;
    let deadline = Instant::now() + SNIPPET_TIMEOUT;
    loop {
        match child.try_wait().map_err(|e| e.to_string())? {
            Some(_) => break,
            None if Instant::now() > deadline => {
                let _ = child.kill();
                let _ = child.wait();
                return Err(format!("still running after {SNIPPET_TIMEOUT:?}"));
            }
            None => std::thread::sleep(Duration::from_millis(50)),
        }
    }
    let status = child.wait().map_err(|e| e.to_string())?;
    if status.success() {
        Ok(())
    } else {
        // The tail of each: enough to see the failing command without a run's CSV.
        let tail = |p: &Path| {
            let text = std::fs::read(p).unwrap_or_default();
            let text = String::from_utf8_lossy(&text).into_owned();
            let start = text.len().saturating_sub(4000);
            let start = (start..text.len())
                .find(|&i| text.is_char_boundary(i))
                .unwrap_or(0);
            text[start..].to_string()
        };
        Err(format!(
            "{status}\n--- stdout (tail)\n{}\n--- stderr (tail)\n{}",
            tail(&out_path),
            tail(&err_path)
        ))
    }
}

#[test]
fn every_shell_snippet_runs_or_says_why_not() {
    let snippets: Vec<Snippet> = all_snippets()
        .into_iter()
        .filter(|s| s.lang == "sh")
        .collect();
    let (skipped, runnable): (Vec<&Snippet>, Vec<&Snippet>) = snippets
        .iter()
        .partition(|s| s.text.lines().any(|l| l.starts_with(NOT_RUN)));
    for s in &skipped {
        let marker = s.text.lines().find(|l| l.starts_with(NOT_RUN));
        let reason = marker.unwrap_or_default()[NOT_RUN.len()..].trim();
        assert!(
            reason.len() > 8,
            "{}:{}: `{NOT_RUN}` without a reason",
            s.file,
            s.line
        );
    }
    assert!(
        runnable.len() >= 4,
        "only {} shell snippets run: {:?}",
        runnable.len(),
        runnable
            .iter()
            .map(|s| format!("{}:{}", s.file, s.line))
            .collect::<Vec<_>>()
    );
    let _serial = crate::serial();
    let dir = TempDir::new("docs").unwrap();
    let server = Server::start(&dir.path().join("pendulab-data")).unwrap();
    let cli = cli_binary().unwrap();
    let bin_dir = cli.parent().expect("the CLI's folder");
    let path = format!(
        "{}:{}",
        bin_dir.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let mut failed = Vec::new();
    for s in &runnable {
        let script = s.text.replace(DOCS_SERVER, &server.base);
        if let Err(e) = run_script(&script, dir.path(), &server, &path) {
            failed.push(format!("{}:{}:\n{}\n=> {e}", s.file, s.line, s.text));
        }
    }
    assert!(
        failed.is_empty(),
        "snippets that fail:\n{}",
        failed.join("\n\n")
    );
}

#[test]
fn every_json_snippet_parses() {
    for s in all_snippets().iter().filter(|s| s.lang == "json") {
        if let Err(e) = serde_json::from_str::<serde_json::Value>(&s.text) {
            panic!("{}:{}: not JSON: {e}\n{}", s.file, s.line, s.text);
        }
    }
}

/// No other fence language hides a shell snippet from the test above.
#[test]
fn shell_snippets_are_marked_sh() {
    for s in all_snippets() {
        assert!(
            !matches!(s.lang.as_str(), "bash" | "shell" | "console" | "zsh"),
            "{}:{}: shell snippets are ```sh, so the docs test finds them",
            s.file,
            s.line
        );
    }
}
