//! Output files that appear only when complete: write to a temporary file in the target's
//! directory, rename over the target on success, remove the temporary file otherwise.

use std::fs::{File, OpenOptions};
use std::path::{Path, PathBuf};

use anyhow::{bail, Context};

/// A file being written: its final path and the temporary file that becomes it.
#[derive(Debug)]
pub struct PendingFile {
    /// Where the file goes when complete.
    dest: PathBuf,
    /// The temporary file in the same directory (so the rename is atomic), named with the
    /// same extension because the PNG encoder picks the format from it.
    tmp: PathBuf,
    /// Renamed into place: the drop guard must not delete it.
    committed: bool,
}

impl PendingFile {
    /// Creates the temporary file for `dest` now, so an unwritable directory fails before the
    /// run starts. Returns the guard and the open (empty) temporary file.
    pub fn create(dest: &Path) -> anyhow::Result<(Self, File)> {
        let Some(name) = dest.file_name() else {
            bail!("{}: not a file name", dest.display());
        };
        if dest.is_dir() {
            bail!("{}: is a directory", dest.display());
        }
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let mut tmp_name = format!(".{}.{}.tmp", name.to_string_lossy(), std::process::id());
        if let Some(ext) = dest.extension() {
            tmp_name.push('.');
            tmp_name.push_str(&ext.to_string_lossy());
        }
        let tmp = dir.join(tmp_name);
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&tmp)
            .with_context(|| format!("cannot write {}", dest.display()))?;
        Ok((
            Self {
                dest: dest.to_path_buf(),
                tmp,
                committed: false,
            },
            file,
        ))
    }

    /// The temporary file's path (for writers that open by path, like the PNG encoder).
    pub fn tmp_path(&self) -> &Path {
        &self.tmp
    }

    /// The final path.
    pub fn dest(&self) -> &Path {
        &self.dest
    }

    /// Moves the finished file into place.
    pub fn commit(mut self) -> anyhow::Result<()> {
        std::fs::rename(&self.tmp, &self.dest)
            .with_context(|| format!("cannot write {}", self.dest.display()))?;
        self.committed = true;
        Ok(())
    }
}

impl Drop for PendingFile {
    fn drop(&mut self) {
        if !self.committed {
            // Best effort: the error that got us here is the one worth reporting, and a
            // leftover dot-file is harmless.
            let _ = std::fs::remove_file(&self.tmp);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn scratch(name: &str) -> PathBuf {
        let d =
            std::env::temp_dir().join(format!("pendulab-cli-out-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn file_appears_only_on_commit() {
        let dir = scratch("commit");
        let dest = dir.join("run.csv");
        let (p, mut f) = PendingFile::create(&dest).unwrap();
        f.write_all(b"k\n").unwrap();
        assert!(!dest.exists());
        assert!(p.tmp_path().extension().is_some_and(|e| e == "csv"));
        p.commit().unwrap();
        assert_eq!(std::fs::read(&dest).unwrap(), b"k\n");
        assert_eq!(
            std::fs::read_dir(&dir).unwrap().count(),
            1,
            "no temporary file left"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn dropped_file_leaves_nothing_and_bad_dirs_fail_early() {
        let dir = scratch("drop");
        let (p, _f) = PendingFile::create(&dir.join("plot.png")).unwrap();
        drop(p);
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        assert!(PendingFile::create(&dir.join("missing/plot.png")).is_err());
        assert!(PendingFile::create(&dir).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
