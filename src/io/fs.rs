//! Files: reading one whole (the error names it), the one atomic write every output goes through
//! (temporary file in the destination folder, fsynced, renamed over the target, folder fsynced), and the
//! guard that refuses to write over an input.

use std::io::Write;
use std::path::{Path, PathBuf};

use super::error::{IoError, IoResult};

/// Reads a whole file, naming it in the error.
pub(crate) fn read_bytes(path: &Path) -> IoResult<Vec<u8>> {
    std::fs::read(path).map_err(|source| IoError::Read {
        path: path.to_path_buf(),
        source,
    })
}

/// Writes `bytes` to `path` atomically: the data goes to a temporary file in the destination directory, is
/// flushed to disk, and is then renamed over `path` (and the directory flushed). A reader sees either the old file or the complete new
/// one; on any error the temporary file is removed and `path` is untouched.
pub fn write_atomic(path: impl AsRef<Path>, bytes: &[u8]) -> IoResult<()> {
    write_atomic_with(path, |w| w.write_all(bytes))
}

/// [`write_atomic`] with the content produced by a closure writing into a buffered writer.
pub fn write_atomic_with(
    path: impl AsRef<Path>,
    fill: impl FnOnce(&mut dyn Write) -> std::io::Result<()>,
) -> IoResult<()> {
    let path = path.as_ref();
    let werr = |source: std::io::Error| IoError::Write {
        path: path.to_path_buf(),
        source,
    };
    if path.file_name().is_none() {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            reason: "output path has no file name".into(),
        });
    }
    if path.is_dir() {
        return Err(IoError::Invalid {
            path: path.to_path_buf(),
            reason: "output path is a directory".into(),
        });
    }
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let mut tmp = tempfile::Builder::new()
        .prefix(".ccvnorm-tmp-")
        .tempfile_in(&dir)
        .map_err(werr)?;
    {
        let mut w = std::io::BufWriter::new(tmp.as_file_mut());
        fill(&mut w).map_err(werr)?;
        w.flush().map_err(werr)?;
    }
    tmp.as_file().sync_all().map_err(werr)?;
    tmp.persist(path).map_err(|e| werr(e.error))?;
    sync_dir(&dir).map_err(werr)
}

/// Flushes a folder's entries to disk (the rename of an atomic write), where the OS supports it.
#[cfg(unix)]
fn sync_dir(dir: &Path) -> std::io::Result<()> {
    std::fs::File::open(dir)?.sync_all()
}

#[cfg(not(unix))]
fn sync_dir(_dir: &Path) -> std::io::Result<()> {
    Ok(())
}

/// Refuses to write over any of a set of input files, however the output path spells them (relative paths,
/// `..`, symbolic links, and on Unix hard links are all resolved).
#[derive(Debug, Clone, Default)]
pub struct OutputGuard {
    inputs: Vec<(PathBuf, PathBuf)>, // (as given, resolved)
}

impl OutputGuard {
    /// A guard protecting `inputs`.
    pub fn new<I, P>(inputs: I) -> OutputGuard
    where
        I: IntoIterator<Item = P>,
        P: AsRef<Path>,
    {
        OutputGuard {
            inputs: inputs
                .into_iter()
                .map(|p| (p.as_ref().to_path_buf(), resolve(p.as_ref())))
                .collect(),
        }
    }

    /// Adds one more protected input.
    pub fn protect(&mut self, input: impl AsRef<Path>) {
        let p = input.as_ref();
        self.inputs.push((p.to_path_buf(), resolve(p)));
    }

    /// `Err(WouldOverwriteInput)` when `path` is one of the protected inputs.
    pub fn check(&self, path: impl AsRef<Path>) -> IoResult<()> {
        let path = path.as_ref();
        let resolved = resolve(path);
        for (given, input) in &self.inputs {
            if *input == resolved || same_file(path, given) {
                return Err(IoError::WouldOverwriteInput {
                    path: path.to_path_buf(),
                    input: given.clone(),
                });
            }
        }
        Ok(())
    }

    /// [`check`](Self::check), then [`write_atomic`].
    pub fn write(&self, path: impl AsRef<Path>, bytes: &[u8]) -> IoResult<()> {
        self.check(&path)?;
        write_atomic(path, bytes)
    }
}

/// Absolute, symlink-free form of a path that may not exist yet (its parent is resolved instead).
fn resolve(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    let abs = if p.is_absolute() {
        p.to_path_buf()
    } else {
        std::env::current_dir().unwrap_or_default().join(p)
    };
    match (abs.parent(), abs.file_name()) {
        (Some(parent), Some(name)) => std::fs::canonicalize(parent)
            .map(|c| c.join(name))
            .unwrap_or(abs.clone()),
        _ => abs,
    }
}

#[cfg(unix)]
fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn same_file(_a: &Path, _b: &Path) -> bool {
    false
}
