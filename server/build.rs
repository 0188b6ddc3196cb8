//! Embeds the web dashboard (`web/index.html` and everything under `web/assets/`) in the
//! server binary: writes `$OUT_DIR/web_assets.rs`, a table of (path, bytes, ETag) whose bytes
//! are `include_bytes!` of each file.
//!
//! A build script rather than `include_dir`/`rust-embed`: those macros cannot tell cargo
//! about files added to the folder on stable Rust, so a new asset would be missing until a
//! clean build. Here `rerun-if-changed` on `web/assets` makes cargo rescan the whole folder
//! (additions, removals, edits), and `web/tests/` is never looked at.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

fn main() {
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_default());
    let web = manifest.join("../web");
    let index = web.join("index.html");
    let assets = web.join("assets");
    println!("cargo:rerun-if-changed={}", index.display());
    println!("cargo:rerun-if-changed={}", assets.display());

    let mut files = vec![(String::from("index.html"), index)];
    collect(&assets, "assets", &mut files);
    files.sort();

    let mut out = String::from(
        "/// Every embedded file: its path under `web/`, its bytes and a strong ETag (FNV-1a 64 of the bytes).\n\
         pub static ASSETS: &[Asset] = &[\n",
    );
    for (name, path) in &files {
        let bytes = match std::fs::read(path) {
            Ok(b) => b,
            Err(e) => panic!("reading web asset {}: {e}", path.display()),
        };
        let abs = match path.canonicalize() {
            Ok(p) => p,
            Err(e) => panic!("resolving web asset {}: {e}", path.display()),
        };
        let _ = writeln!(
            out,
            "    Asset {{ path: {name:?}, bytes: include_bytes!({abs:?}), etag: \"\\\"{:016x}\\\"\" }},",
            fnv1a(&bytes),
        );
    }
    out.push_str("];\n");
    let dest = PathBuf::from(std::env::var_os("OUT_DIR").unwrap_or_default()).join("web_assets.rs");
    if let Err(e) = std::fs::write(&dest, out) {
        panic!("writing {}: {e}", dest.display());
    }
}

/// Every regular file under `dir`, named `prefix/relative/path` with `/` separators;
/// dotfiles (editor swap files, `.DS_Store`) are left out.
fn collect(dir: &Path, prefix: &str, files: &mut Vec<(String, PathBuf)>) {
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) => panic!("reading {}: {e}", dir.display()),
    };
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue;
        }
        let path = entry.path();
        let rel = format!("{prefix}/{name}");
        if path.is_dir() {
            collect(&path, &rel, files);
        } else if path.is_file() {
            files.push((rel, path));
        }
    }
}

/// FNV-1a, 64 bits: enough to tell two versions of a file apart for caching.
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in bytes {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}
