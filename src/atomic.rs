//! Outputs that never harm inputs and never leave half a file under the final name.
//!
//! Every output is written to a temporary file in its target directory and renamed into
//! place only once complete and synced, so an interrupted run leaves the old file (or
//! none) under the final name and at worst a `.name.tmp*` file beside it, which the
//! next run does not read. [`refuse_overwriting`] stops an output from being one of the
//! inputs however it is spelled (relative path, symlink, hard link, a directory holding
//! the input).

use std::io::Write;
use std::path::{Path, PathBuf};

/// Why an output cannot be written.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The output names an input.
    #[error("output {output} would overwrite input {input}")]
    IsInput {
        /// The output path as given.
        output: String,
        /// The input it resolves to.
        input: String,
    },
    /// The output directory exists and is not empty.
    #[error("output {0} already exists and is not an empty directory")]
    Exists(String),
    /// Creating, writing, syncing or renaming failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The OS error.
        source: std::io::Error,
    },
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> OutputError + '_ {
    move |source| OutputError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// The absolute, link-free form of a path that may not exist yet (its parent must).
fn resolved(path: &Path) -> Option<PathBuf> {
    if let Ok(p) = path.canonicalize() {
        return Some(p);
    }
    let name = path.file_name()?;
    let parent = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    };
    Some(parent.canonicalize().ok()?.join(name))
}

/// Refuses an `output` that is one of the `inputs` (same device and inode, after
/// following links), that is a directory containing an input, or that lies inside an
/// input directory (a rosbag2 bag).
pub fn refuse_overwriting(inputs: &[&Path], output: &Path) -> Result<(), OutputError> {
    let out = resolved(output);
    for input in inputs {
        let refused = || OutputError::IsInput {
            output: output.display().to_string(),
            input: input.display().to_string(),
        };
        if output.exists() && same_file::is_same_file(input, output).unwrap_or(false) {
            return Err(refused());
        }
        if let (Some(out), Ok(inp)) = (&out, input.canonicalize()) {
            if inp.starts_with(out) || (inp.is_dir() && out.starts_with(&inp)) {
                return Err(refused());
            }
        }
    }
    Ok(())
}

/// A file being written under a temporary name beside `path`; [`AtomicFile::commit`]
/// syncs it and renames it to `path`. Dropped without a commit, it is removed.
pub struct AtomicFile {
    tmp: tempfile::NamedTempFile,
    path: PathBuf,
}

/// The directory a path's file lives in (`.` for a bare name).
fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

fn tmp_prefix(path: &Path) -> String {
    format!(
        ".{}.tmp",
        path.file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default()
    )
}

impl AtomicFile {
    /// Starts writing `path` (its directory must exist).
    pub fn create(path: impl AsRef<Path>) -> Result<Self, OutputError> {
        let path = path.as_ref();
        let dir = parent_dir(path);
        let tmp = tempfile::Builder::new()
            .prefix(&tmp_prefix(path))
            .tempfile_in(dir)
            .map_err(io(path))?;
        Ok(AtomicFile {
            tmp,
            path: path.to_path_buf(),
        })
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The open temporary file.
    pub fn file(&self) -> &std::fs::File {
        self.tmp.as_file()
    }

    /// A handle to the temporary file for writers that want to own one (the handle
    /// shares the file; commit after dropping or flushing the writer).
    pub fn try_clone_file(&self) -> Result<std::fs::File, OutputError> {
        self.tmp.as_file().try_clone().map_err(io(&self.path))
    }

    /// Syncs the file and renames it to the final path (replacing what is there).
    pub fn commit(self) -> Result<(), OutputError> {
        let path = self.path;
        self.tmp.as_file().sync_all().map_err(io(&path))?;
        self.tmp.persist(&path).map_err(|e| OutputError::Io {
            path: path.display().to_string(),
            source: e.error,
        })?;
        sync_dir(parent_dir(&path));
        Ok(())
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        self.tmp.write(buf)
    }
    fn flush(&mut self) -> std::io::Result<()> {
        self.tmp.flush()
    }
}

/// Makes a rename durable; best effort, as not every file system can sync a directory.
fn sync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Writes `bytes` to `path` atomically (see the module docs).
pub fn write(path: impl AsRef<Path>, bytes: impl AsRef<[u8]>) -> Result<(), OutputError> {
    let mut f = AtomicFile::create(path.as_ref())?;
    f.write_all(bytes.as_ref()).map_err(io(path.as_ref()))?;
    f.commit()
}

/// Lets `produce` write a file by path (image encoders, safetensors, …) under a
/// temporary name beside `path` that keeps its extension, then syncs and renames it to
/// `path`. On an error from `produce` the temporary file is removed and `path` is
/// left as it was.
pub fn write_with<E: From<OutputError>>(
    path: impl AsRef<Path>,
    produce: impl FnOnce(&Path) -> Result<(), E>,
) -> Result<(), E> {
    let path = path.as_ref();
    let suffix = path
        .extension()
        .map(|e| format!(".{}", e.to_string_lossy()))
        .unwrap_or_default();
    let tmp = tempfile::Builder::new()
        .prefix(&tmp_prefix(path))
        .suffix(&suffix)
        .tempfile_in(parent_dir(path))
        .map_err(io(path))?
        .into_temp_path();
    produce(&tmp)?;
    std::fs::File::open(&tmp)
        .and_then(|f| f.sync_all())
        .map_err(io(path))?;
    tmp.persist(path).map_err(|e| OutputError::Io {
        path: path.display().to_string(),
        source: e.error,
    })?;
    sync_dir(parent_dir(path));
    Ok(())
}

/// A directory being filled under a temporary name beside `path`;
/// [`AtomicDir::commit`] syncs its files and renames it to `path`, which must not exist
/// or be an empty directory. Dropped without a commit, it is removed.
pub struct AtomicDir {
    tmp: tempfile::TempDir,
    path: PathBuf,
}

impl AtomicDir {
    /// Starts filling `path`; refuses at once if it exists and is not an empty directory.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, OutputError> {
        let path = path.as_ref();
        check_free_dir(path)?;
        let tmp = tempfile::Builder::new()
            .prefix(&tmp_prefix(path))
            .tempdir_in(parent_dir(path))
            .map_err(io(path))?;
        Ok(AtomicDir {
            tmp,
            path: path.to_path_buf(),
        })
    }

    /// Where to write the files now.
    pub fn staging(&self) -> &Path {
        self.tmp.path()
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Syncs every file and renames the directory into place.
    pub fn commit(self) -> Result<(), OutputError> {
        let staging = self.tmp.path().to_path_buf();
        for entry in std::fs::read_dir(&staging).map_err(io(&staging))? {
            let entry = entry.map_err(io(&staging))?;
            std::fs::File::open(entry.path())
                .and_then(|f| f.sync_all())
                .map_err(io(&entry.path()))?;
        }
        sync_dir(&staging);
        check_free_dir(&self.path)?;
        if self.path.is_dir() {
            std::fs::remove_dir(&self.path).map_err(io(&self.path))?;
        }
        let staging = self.tmp.keep();
        std::fs::rename(&staging, &self.path).map_err(|source| {
            let _ = std::fs::remove_dir_all(&staging);
            OutputError::Io {
                path: self.path.display().to_string(),
                source,
            }
        })?;
        sync_dir(parent_dir(&self.path));
        Ok(())
    }
}

fn check_free_dir(path: &Path) -> Result<(), OutputError> {
    match std::fs::read_dir(path).map(|mut entries| entries.next().is_none()) {
        Ok(true) => Ok(()),
        Ok(false) => Err(OutputError::Exists(path.display().to_string())),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(_) => Err(OutputError::Exists(path.display().to_string())),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_reaches_the_final_name_before_commit() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("out.json");
        std::fs::write(&path, "old").unwrap();
        let mut f = AtomicFile::create(&path).unwrap();
        f.write_all(b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
        drop(f);
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "old");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1, "temp file left");
        write(&path, "new").unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "new");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn path_writers_keep_the_extension_and_fail_cleanly() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("plot.png");
        write_with(&path, |tmp: &Path| {
            assert_eq!(tmp.extension().unwrap(), "png");
            std::fs::write(tmp, "png").map_err(io(tmp))
        })
        .unwrap();
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "png");
        let failed: Result<(), OutputError> = write_with(&path, |tmp: &Path| {
            std::fs::write(tmp, "half").unwrap();
            Err(OutputError::Exists("stop".into()))
        });
        assert!(failed.is_err());
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "png");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
    }

    #[test]
    fn directories_are_renamed_into_place_whole() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("bag");
        let d = AtomicDir::create(&path).unwrap();
        std::fs::write(d.staging().join("a"), "x").unwrap();
        assert!(!path.exists());
        d.commit().unwrap();
        assert_eq!(std::fs::read_to_string(path.join("a")).unwrap(), "x");
        assert!(matches!(AtomicDir::create(&path), Err(OutputError::Exists(_))));
    }

    #[test]
    fn every_spelling_of_an_input_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("in.mcap");
        std::fs::write(&input, "bag").unwrap();
        let link = dir.path().join("link.mcap");
        std::os::unix::fs::symlink(&input, &link).unwrap();
        let hard = dir.path().join("hard.mcap");
        std::fs::hard_link(&input, &hard).unwrap();
        let dotted = dir.path().join(".").join("in.mcap");
        for out in [&input, &link, &hard, &dotted, &dir.path().to_path_buf()] {
            assert!(
                refuse_overwriting(&[&input], out).is_err(),
                "{} accepted",
                out.display()
            );
        }
        let bagdir = dir.path().join("bagdir");
        std::fs::create_dir(&bagdir).unwrap();
        assert!(refuse_overwriting(&[&bagdir], &bagdir.join("x.mcap")).is_err());
        assert!(refuse_overwriting(&[&input], &dir.path().join("other.mcap")).is_ok());
    }
}
