//! The one output writer of the studies: a result directory built in a hidden sibling
//! and renamed into place, so an interrupted command leaves nothing half-written.

use crate::studies::plots;
use anyhow::{Context as _, Result, bail};
use std::path::{Path, PathBuf};

/// A new, empty hidden directory beside `out` (`.<name>.partial-<pid>`) to write
/// into before renaming it to `out`.
/// Refuses an output directory that exists and is not empty, before any work is done:
/// results are never mixed into an earlier run's.
pub(crate) fn ensure_new_output_dir(out: &Path) -> Result<()> {
    if out.exists() && std::fs::read_dir(out).map_or(true, |mut d| d.next().is_some()) {
        bail!(
            "output directory {} already exists and is not empty; choose a new one",
            out.display()
        );
    }
    Ok(())
}

/// Writes an output directory as a whole or not at all: `write` fills a hidden sibling
/// of `out`, which is then renamed to `out` (which must be absent or empty); on an
/// error the sibling is removed and `out` is left as it was.
pub(crate) fn write_dir_atomically<T>(
    out: &Path,
    write: impl FnOnce(&Path) -> Result<T>,
) -> Result<T> {
    let tmp = hidden_sibling(out)?;
    let written = match write(&tmp) {
        Ok(v) => v,
        Err(e) => {
            let _ = std::fs::remove_dir_all(&tmp);
            return Err(e);
        }
    };
    if out.exists() {
        std::fs::remove_dir(out).with_context(|| format!("replacing empty {}", out.display()))?;
    }
    std::fs::rename(&tmp, out)
        .with_context(|| format!("moving {} to {}", tmp.display(), out.display()))?;
    Ok(written)
}

pub(crate) fn hidden_sibling(out: &Path) -> Result<PathBuf> {
    let name = out
        .file_name()
        .with_context(|| format!("{} has no directory name", out.display()))?;
    let parent = out.parent().filter(|p| !p.as_os_str().is_empty());
    let parent = parent.unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent).with_context(|| format!("creating {}", parent.display()))?;
    let tmp = parent.join(format!(
        ".{}.partial-{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).with_context(|| format!("clearing {}", tmp.display()))?;
    }
    std::fs::create_dir(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    Ok(tmp)
}

/// Writes `data` to `dir/name` and records `name` among the files written (the
/// outputs of `analyze`, `tradeoff` and `compare-tiers`).
pub(crate) fn write_output(
    dir: &Path,
    name: &str,
    data: &[u8],
    files: &mut Vec<PathBuf>,
) -> Result<()> {
    let p = dir.join(name);
    std::fs::write(&p, data).with_context(|| format!("writing {}", p.display()))?;
    files.push(PathBuf::from(name));
    Ok(())
}

/// Records a plot's two files among the files written, relative to `dir`.
pub(crate) fn record_plot(dir: &Path, f: plots::PlotFiles, files: &mut Vec<PathBuf>) {
    for p in [f.png, f.svg] {
        files.push(p.strip_prefix(dir).map(Path::to_path_buf).unwrap_or(p));
    }
}
