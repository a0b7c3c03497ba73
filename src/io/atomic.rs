//! The one way heapflow writes an output file: whole or not at all, through a
//! temporary file of a unique name in the target's directory, synced and renamed into
//! place (then the directory synced), so that a kill leaves the old file or the new
//! one and nothing beside them is touched. The target is never a non-regular file (a
//! FIFO, a device, a symlink, a directory): renaming over one would replace it.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::Path;

/// Whether [`write_file`] may replace a regular file already at the target.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Replace {
    /// Refuse (a user's output: `--force` says otherwise).
    Refuse,
    /// Replace it (a file heapflow owns: a cache entry, a checkpoint).
    Allow,
}

/// Writes `bytes` to `path` as described in the module header. Errors say, for a
/// target that exists, why it was left alone; like any `io::Error` they do not name
/// `path` (the caller does, once).
pub fn write_file(path: &Path, bytes: &[u8], replace: Replace) -> io::Result<()> {
    check_target(path, replace)?;
    let dir = match path.parent() {
        Some(d) if !d.as_os_str().is_empty() => d,
        _ => Path::new("."),
    };
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned());
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!(".{}.", name.as_deref().unwrap_or("out")))
        .suffix(".tmp")
        .tempfile_in(dir)?;
    tmp.write_all(bytes)?;
    tmp.as_file().sync_all()?;
    match replace {
        // Fails, rather than replacing, if a file appeared meanwhile.
        Replace::Refuse => tmp.persist_noclobber(path).map_err(|e| e.error)?,
        Replace::Allow => tmp.persist(path).map_err(|e| e.error)?,
    };
    File::open(dir).and_then(|d| d.sync_all())
}

/// Whether [`write_file`] would write `path`: refuses a non-regular file there, and
/// with [`Replace::Refuse`] any file; for checking an output before a long run.
pub fn check_target(path: &Path, replace: Replace) -> io::Result<()> {
    let refuse = |why: &str| io::Error::new(io::ErrorKind::AlreadyExists, why.to_string());
    match fs::symlink_metadata(path) {
        Ok(m) if !m.file_type().is_file() => Err(refuse(
            "exists and is not a regular file (a link, FIFO, device or directory); refusing \
             to replace it",
        )),
        Ok(_) if replace == Replace::Refuse => Err(refuse(
            "already exists; refusing to overwrite it (--force overwrites it)",
        )),
        Ok(_) => Ok(()),
        Err(e) if e.kind() == io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_whole_files_and_leaves_others_alone() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("x.hfpile");
        // An unrelated X.tmp beside the target survives (the old pattern replaced it).
        let beside = dir.path().join("x.tmp");
        fs::write(&beside, "keep").unwrap();
        write_file(&out, b"one", Replace::Refuse).unwrap();
        assert_eq!(fs::read(&out).unwrap(), b"one");
        let e = write_file(&out, b"two", Replace::Refuse).unwrap_err();
        assert!(e.to_string().contains("--force"), "{e}");
        assert_eq!(fs::read(&out).unwrap(), b"one");
        write_file(&out, b"two", Replace::Allow).unwrap();
        assert_eq!(fs::read(&out).unwrap(), b"two");
        assert_eq!(fs::read_to_string(&beside).unwrap(), "keep");
        // Nothing else is left in the directory.
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 2);
    }

    #[test]
    fn never_replaces_a_fifo_or_a_symlink() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo");
        nix::unistd::mkfifo(&fifo, nix::sys::stat::Mode::S_IRWXU).unwrap();
        let link = dir.path().join("null");
        std::os::unix::fs::symlink("/dev/null", &link).unwrap();
        for p in [&fifo, &link] {
            for replace in [Replace::Refuse, Replace::Allow] {
                let e = write_file(p, b"x", replace).unwrap_err();
                assert!(e.to_string().contains("not a regular file"), "{e}");
            }
        }
        use std::os::unix::fs::FileTypeExt;
        assert!(fs::symlink_metadata(&fifo).unwrap().file_type().is_fifo());
        assert_eq!(fs::read_link(&link).unwrap(), Path::new("/dev/null"));
    }
}
