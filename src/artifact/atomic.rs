//! Atomic files: written beside their destination and renamed into place, with the checks that keep a
//! writer from replacing its own inputs or something that is not a file.

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::*;

/// A file written to a temporary path in its final directory and renamed into place on `commit`.
/// Dropped without commit (error, panic), the temporary file is removed; killed, the final path is
/// never created.
pub struct AtomicFile {
    /// None once committed.
    tmp: Option<tempfile::NamedTempFile>,
    pub(super) dest: PathBuf,
    /// The outermost directory this writer created for `dest`: removed again (with the empty ones below it)
    /// when the file is abandoned, so a failed command leaves no empty output directory behind.
    created: Option<PathBuf>,
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if let Some(tmp) = self.tmp.take() {
            drop(tmp);
            if let (Some(top), Some(mut d)) = (&self.created, self.dest.parent()) {
                while fs::remove_dir(d).is_ok() && d != top.as_path() {
                    match d.parent() {
                        Some(p) => d = p,
                        None => break,
                    }
                }
            }
        }
    }
}

/// Removes `.NAME.PID.*.tmp` files in `dir` left by writers of NAME whose process is gone (killed before they
/// could clean up); temporary files of live writers are left alone.
pub(crate) fn remove_dead_temps(dir: &Path, name: &str) {
    let Ok(entries) = fs::read_dir(dir) else {
        return;
    };
    let prefix = format!(".{name}.");
    for e in entries.flatten() {
        let file = e.file_name().to_string_lossy().into_owned();
        let Some(rest) = file
            .strip_prefix(&prefix)
            .and_then(|r| r.strip_suffix(".tmp"))
        else {
            continue;
        };
        let Some(pid) = rest.split('.').next().and_then(|p| p.parse::<i32>().ok()) else {
            continue;
        };
        let alive = pid as u32 == std::process::id() || crate::kernels::os::process_exists(pid);
        if !alive {
            let _ = fs::remove_file(e.path());
        }
    }
}

/// Refuses an output path that exists and is not a regular file: a device (`/dev/null`), a pipe, a socket or a
/// directory is never replaced.
pub fn check_replaceable(dest: &Path) -> Result<()> {
    use std::os::unix::fs::FileTypeExt;
    let Ok(meta) = fs::metadata(dest) else {
        return Ok(());
    };
    let t = meta.file_type();
    let kind = if t.is_file() {
        return Ok(());
    } else if t.is_dir() {
        "a directory"
    } else if t.is_fifo() {
        "a named pipe"
    } else if t.is_char_device() || t.is_block_device() {
        "a device"
    } else if t.is_socket() {
        "a socket"
    } else {
        "not a regular file"
    };
    Err(ArtifactError::invalid(
        dest,
        format!(
            "the output path is {kind}, which gas-etl never replaces; fix: write to a new or regular file path"
        ),
    ))
}

/// Refuses outputs that are one of the same command's inputs (the same file, through any path or link): the
/// output would replace the table it is computed from.
pub fn check_not_inputs(outputs: &[&Path], inputs: &[&Path]) -> Result<()> {
    use std::os::unix::fs::MetadataExt;
    let id = |p: &Path| fs::metadata(p).ok().map(|m| (m.dev(), m.ino()));
    for out in outputs {
        let Some(o) = id(out) else { continue };
        if let Some(input) = inputs.iter().find(|i| id(i) == Some(o)) {
            return Err(ArtifactError::invalid(
                out,
                format!(
                    "the output is the input {} of the same command, which it would overwrite; fix: write \
                     the output to another path",
                    input.display()
                ),
            ));
        }
    }
    Ok(())
}

impl AtomicFile {
    /// A temporary file beside `dest`, created with mode 0666 less the process's umask (what a plain
    /// `File::create` gives), so that colleagues on a shared machine can read the tables.
    pub fn create(dest: &Path) -> Result<Self> {
        check_replaceable(dest)?;
        let dir = match dest.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let created = dir
            .ancestors()
            .take_while(|a| !a.as_os_str().is_empty() && !a.exists())
            .last()
            .map(Path::to_path_buf);
        fs::create_dir_all(&dir).map_err(|e| ArtifactError::io(&dir, e))?;
        let name = dest
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        remove_dead_temps(&dir, &name);
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}.{}.", std::process::id()))
            .suffix(".tmp")
            .permissions(std::os::unix::fs::PermissionsExt::from_mode(0o666))
            .tempfile_in(&dir)
            .map_err(|e| ArtifactError::io(&dir, e))?;
        Ok(Self {
            tmp: Some(tmp),
            dest: dest.to_path_buf(),
            created,
        })
    }

    pub fn file(&mut self) -> &mut File {
        self.tmp.as_mut().expect("not yet committed").as_file_mut()
    }

    /// fsync, rename into place, fsync the directory.
    pub fn commit(mut self) -> Result<()> {
        let dest = self.dest.clone();
        let tmp = self.tmp.as_ref().expect("not yet committed");
        tmp.as_file()
            .sync_all()
            .map_err(|e| ArtifactError::io(&dest, e))?;
        let tmp = self.tmp.take().expect("not yet committed");
        if let Err(e) = tmp.persist(&dest) {
            // put it back so that Drop removes it (and any directory this writer created)
            self.tmp = Some(e.file);
            return Err(ArtifactError::io(&dest, e.error));
        }
        if let Some(dir) = dest.parent()
            && let Ok(d) = File::open(if dir.as_os_str().is_empty() {
                Path::new(".")
            } else {
                dir
            })
        {
            let _ = d.sync_all();
        }
        Ok(())
    }
}

/// Write bytes atomically.
pub fn write_atomic(dest: &Path, bytes: &[u8]) -> Result<()> {
    let mut f = AtomicFile::create(dest)?;
    f.file()
        .write_all(bytes)
        .map_err(|e| ArtifactError::io(dest, e))?;
    f.commit()
}
