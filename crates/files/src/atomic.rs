//! Files that appear whole or not at all.

use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};

use crate::Error;

/// A file being written atomically: bytes go to the temporary; [`AtomicFile::finish`]
/// moves it into place, and dropping it unfinished removes it. It is `Write + Seek`, so
/// a writer that needs both (an MCAP writer) can own it.
pub struct AtomicFile {
    path: PathBuf,
    temporary: PathBuf,
    writer: Option<BufWriter<File>>,
}

impl AtomicFile {
    /// Starts writing `path`, creating its parent folders.
    pub fn create(path: &Path) -> Result<AtomicFile, Error> {
        if let Some(parent) = path.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent).map_err(Error::at(parent))?;
        }
        let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let temporary = path.with_file_name(format!(".tmp-{}-{name}", std::process::id()));
        let file = File::create(&temporary).map_err(Error::at(&temporary))?;
        Ok(AtomicFile { path: path.to_path_buf(), temporary, writer: Some(BufWriter::new(file)) })
    }

    /// Where the bytes go until [`AtomicFile::finish`] (for error messages).
    pub fn temporary_path(&self) -> &Path {
        &self.temporary
    }

    fn writer(&mut self) -> &mut BufWriter<File> {
        self.writer.as_mut().expect("an AtomicFile is used only until it is finished")
    }

    /// Flushes the bytes to disk and renames the temporary over the target; on any
    /// failure the temporary is removed.
    pub fn finish(mut self) -> Result<(), Error> {
        let writer = self.writer.take().expect("finish is called once");
        // Failures name the target: the temporary is ours, the file is what the caller wrote.
        let moved = (|| {
            let file = writer.into_inner().map_err(|e| Error::at(&self.path)(e.into_error()))?;
            file.sync_all().map_err(Error::at(&self.path))?;
            drop(file);
            std::fs::rename(&self.temporary, &self.path).map_err(Error::at(&self.path))?;
            // The rename itself on disk (where the file system lets a folder be synced).
            if let Some(parent) = self.path.parent().filter(|p| !p.as_os_str().is_empty()) {
                let _ = File::open(parent).and_then(|folder| folder.sync_all());
            }
            Ok(())
        })();
        if moved.is_err() {
            let _ = std::fs::remove_file(&self.temporary);
        }
        moved
    }
}

/// Removes the temporaries that writers killed before they finished left in `dir` (not
/// its subfolders). Only for a folder nobody else writes in now: its lock's holder.
pub fn remove_temporaries(dir: &Path) -> Result<usize, Error> {
    let entries = match std::fs::read_dir(dir) {
        Ok(entries) => entries,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(Error::Io { path: dir.to_path_buf(), source: e }),
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        if entry.file_name().to_string_lossy().starts_with(".tmp-") && entry.path().is_file() {
            std::fs::remove_file(entry.path()).map_err(Error::at(&entry.path()))?;
            removed += 1;
        }
    }
    Ok(removed)
}

impl Write for AtomicFile {
    fn write(&mut self, bytes: &[u8]) -> std::io::Result<usize> {
        self.writer().write(bytes)
    }

    fn flush(&mut self) -> std::io::Result<()> {
        self.writer().flush()
    }
}

impl Seek for AtomicFile {
    fn seek(&mut self, to: SeekFrom) -> std::io::Result<u64> {
        self.writer().seek(to)
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.writer.take().is_some() {
            // Not finished: the half-written temporary must not survive.
            let _ = std::fs::remove_file(&self.temporary);
        }
    }
}

/// Writes `path` atomically through `fill`, whose error type takes this crate's.
pub fn write_atomically<E: From<Error>>(
    path: &Path,
    fill: impl FnOnce(&mut AtomicFile) -> Result<(), E>,
) -> Result<(), E> {
    let mut file = AtomicFile::create(path)?;
    fill(&mut file)?;
    Ok(file.finish()?)
}

/// Writes `bytes` to `path` atomically.
pub fn write_bytes(path: &Path, bytes: &[u8]) -> Result<(), Error> {
    write_atomically(path, |file: &mut AtomicFile| file.write_all(bytes).map_err(Error::at(path)))
}

/// Writes `value` to `path` atomically as pretty JSON ending with a newline.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<(), Error> {
    let mut text = serde_json::to_string_pretty(value).map_err(|source| Error::Json { path: path.into(), source })?;
    text.push('\n');
    write_bytes(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn folder(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("tvsyn-files-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_failed_fill_leaves_the_old_file_and_no_temporary() {
        let dir = folder("failed");
        let path = dir.join("a.txt");
        write_bytes(&path, b"old").unwrap();
        let err = write_atomically(&path, |file: &mut AtomicFile| {
            file.write_all(b"half").unwrap();
            Err(Error::Io { path: path.clone(), source: std::io::Error::other("stopped") })
        });
        assert!(err.is_err());
        assert_eq!(std::fs::read(&path).unwrap(), b"old");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1, "no temporary left");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_dropped_file_leaves_nothing_and_a_finished_one_replaces_the_old() {
        let dir = folder("dropped");
        let path = dir.join("nested/b.bin");
        let mut file = AtomicFile::create(&path).unwrap();
        file.write_all(b"abcdef").unwrap();
        assert!(file.temporary_path().exists() && !path.exists(), "only the temporary while writing");
        drop(file);
        assert_eq!(std::fs::read_dir(path.parent().unwrap()).unwrap().count(), 0);
        write_bytes(&path, b"old").unwrap();
        let mut file = AtomicFile::create(&path).unwrap();
        file.write_all(b"abcdef").unwrap();
        // Seeking back overwrites in place, as an MCAP writer does with its header.
        file.seek(SeekFrom::Start(1)).unwrap();
        file.write_all(b"X").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"old", "the old file until finished");
        file.finish().unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"aXcdef");
        assert_eq!(std::fs::read_dir(path.parent().unwrap()).unwrap().count(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_unwritable_target_names_the_path() {
        let dir = folder("unwritable");
        std::fs::create_dir_all(&dir).unwrap();
        // The target is a folder: the rename fails, and the temporary is removed.
        let target = dir.join("is-a-folder");
        std::fs::create_dir_all(target.join("inside")).unwrap();
        let err = write_bytes(&target, b"x").unwrap_err();
        assert!(matches!(&err, Error::Io { path, .. } if *path == target), "{err}");
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 1);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
