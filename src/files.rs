//! Reading input files with a size bound, and writing outputs so that nothing is destroyed
//! (docs/ARCHITECTURE.md, "Files"):
//!
//! - [`read_capped`] refuses what is not a regular file (`/dev/zero`, a FIFO, a directory)
//!   and a file larger than the bound its kind has ([`DBC_MAX`], [`CONFIG_MAX`],
//!   [`URDF_MAX`]), before reading it;
//! - [`refuse_same_file`] refuses an output that resolves to one of the inputs (same device
//!   and inode, after symlinks), before anything is opened for writing;
//! - [`Output`] writes to a fresh temporary file in the target's directory and renames it into
//!   place on [`Output::commit`]: an existing file survives a failed command;
//! - a path under `<built-in>/` names a file built into the binary ([`embedded`]): the
//!   readers here serve it from there, with the same bound.

use std::fs::File;
use std::io::Read;
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};

pub mod embedded;

/// The largest DBC file read (real ones are at most a few MB; the largest seen, 50 MB).
pub const DBC_MAX: u64 = 64 << 20;
/// The largest config file read.
pub const CONFIG_MAX: u64 = 4 << 20;
/// The largest URDF file read (meshes are separate files).
pub const URDF_MAX: u64 = 32 << 20;

/// Why an input file was not read.
#[derive(Debug, thiserror::Error)]
pub enum ReadError {
    /// It could not be opened or read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// It is a device, FIFO, socket or directory.
    #[error("{}: not a regular file ({kind})", path.display())]
    NotRegular {
        /// The file.
        path: PathBuf,
        /// What it is instead.
        kind: &'static str,
    },
    /// It is larger than its kind's bound.
    #[error("{}: {size} bytes is more than the {limit} bytes a {what} may have", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// Its size.
        size: u64,
        /// The bound.
        limit: u64,
        /// The kind of file ("DBC file", "config file", ...).
        what: &'static str,
    },
    /// A `<built-in>/` path that names no file built into the binary.
    #[error(transparent)]
    NotBuiltIn(#[from] embedded::NotBuiltIn),
}

/// What a file that is not a regular file is, for a message ("a directory", "a FIFO", ...).
pub fn kind_of(ft: std::fs::FileType) -> &'static str {
    use std::os::unix::fs::FileTypeExt;
    if ft.is_dir() {
        "a directory"
    } else if ft.is_char_device() {
        "a character device"
    } else if ft.is_block_device() {
        "a block device"
    } else if ft.is_fifo() {
        "a FIFO"
    } else if ft.is_socket() {
        "a socket"
    } else {
        "not a file"
    }
}

/// Opens `path` for reading if it is a regular file (after symlinks); `-` is not special here.
pub fn open_regular(path: &Path) -> Result<(File, u64), ReadError> {
    let io = |source| ReadError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = File::open(path).map_err(io)?;
    let meta = file.metadata().map_err(io)?;
    if !meta.is_file() {
        return Err(ReadError::NotRegular {
            path: path.to_path_buf(),
            kind: kind_of(meta.file_type()),
        });
    }
    Ok((file, meta.len()))
}

/// Reads a regular file of at most `limit` bytes. The bound also holds for a file that grows
/// while it is read.
/// A `<built-in>/` path is served from the binary ([`embedded`]), with the same bound.
pub fn read_capped(path: &Path, limit: u64, what: &'static str) -> Result<Vec<u8>, ReadError> {
    let too_large = |size| ReadError::TooLarge {
        path: path.to_path_buf(),
        size,
        limit,
        what,
    };
    if let Some(found) = embedded::lookup(path) {
        let data = found?.data;
        if data.len() as u64 > limit {
            return Err(too_large(data.len() as u64));
        }
        return Ok(data.to_vec());
    }
    let (file, size) = open_regular(path)?;
    if size > limit {
        return Err(too_large(size));
    }
    let mut buf = Vec::with_capacity(usize::try_from(size).unwrap_or(0));
    file.take(limit + 1)
        .read_to_end(&mut buf)
        .map_err(|source| ReadError::Io {
            path: path.to_path_buf(),
            source,
        })?;
    if buf.len() as u64 > limit {
        return Err(too_large(buf.len() as u64));
    }
    Ok(buf)
}

/// [`read_capped`] as UTF-8 text (a BOM is kept: the parsers name it).
pub fn read_text_capped(path: &Path, limit: u64, what: &'static str) -> Result<String, ReadError> {
    let bytes = read_capped(path, limit, what)?;
    String::from_utf8(bytes).map_err(|e| ReadError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!("not valid UTF-8 at byte {}", e.utf8_error().valid_up_to()),
        ),
    })
}

/// The whole of `path` (`std::fs::read`), or of the built-in file it names ([`embedded`]).
pub fn read_all(path: &Path) -> std::io::Result<Vec<u8>> {
    match embedded::lookup(path) {
        Some(Ok(f)) => Ok(f.data.to_vec()),
        Some(Err(e)) => Err(std::io::Error::new(std::io::ErrorKind::NotFound, e.why)),
        None => std::fs::read(path),
    }
}

/// True when `a` and `b` name the same file (device and inode, after symlinks). A path that
/// does not exist is the same as nothing.
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// An output that resolves to an input.
#[derive(Debug, thiserror::Error)]
#[error("{}: the output is the input {} (same file); nothing was written", output.display(), input.display())]
pub struct SameFile {
    /// The output path as given.
    pub output: PathBuf,
    /// The input it resolves to.
    pub input: PathBuf,
}

/// Refuses `output` when it is one of `inputs` (see [`same_file`]).
pub fn refuse_same_file<'a>(
    output: &Path,
    inputs: impl IntoIterator<Item = &'a Path>,
) -> Result<(), SameFile> {
    for input in inputs {
        if same_file(output, input) {
            return Err(SameFile {
                output: output.to_path_buf(),
                input: input.to_path_buf(),
            });
        }
    }
    Ok(())
}

/// An output file being written: a fresh temporary file (mode 0600, created with `O_EXCL`) in
/// the target's directory, renamed onto the target by [`Output::commit`]. Dropped without a
/// commit, the temporary file is removed and the target is left as it was. A target that
/// exists and is not a regular file (`/dev/null`, `/dev/full`, `/dev/stdout`, a FIFO) is
/// written as it is, never replaced by a file.
#[derive(Debug)]
pub struct Output {
    inner: Inner,
    target: PathBuf,
}

#[derive(Debug)]
enum Inner {
    Temp(tempfile::NamedTempFile),
    Device(File),
}

impl Output {
    /// Creates the temporary file beside `target` (or opens a device target). Fails when its
    /// directory does not exist or cannot be written, or when `target` is a directory.
    pub fn create(target: &Path) -> std::io::Result<Output> {
        match std::fs::metadata(target) {
            Ok(m) if m.is_dir() => {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::IsADirectory,
                    format!("{} is a directory", target.display()),
                ));
            }
            Ok(m) if !m.is_file() => {
                let f = std::fs::OpenOptions::new().write(true).open(target)?;
                return Ok(Output {
                    inner: Inner::Device(f),
                    target: target.to_path_buf(),
                });
            }
            _ => {}
        }
        let dir = match target.parent() {
            Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
            _ => PathBuf::from("."),
        };
        let name = target
            .file_name()
            .map_or_else(|| "out".into(), |n| n.to_string_lossy().into_owned());
        let tmp = tempfile::Builder::new()
            .prefix(&format!(".{name}."))
            .suffix(".partial")
            .tempfile_in(&dir)
            .map_err(without_temp_name)?;
        Ok(Output {
            inner: Inner::Temp(tmp),
            target: target.to_path_buf(),
        })
    }

    /// The file to write to.
    pub fn file(&mut self) -> &mut File {
        match &mut self.inner {
            Inner::Temp(t) => t.as_file_mut(),
            Inner::Device(f) => f,
        }
    }

    /// A second handle on the file (for a writer that owns its file).
    pub fn try_clone(&self) -> std::io::Result<File> {
        match &self.inner {
            Inner::Temp(t) => t.as_file().try_clone(),
            Inner::Device(f) => f.try_clone(),
        }
    }

    /// Where the data is until the commit (the target itself for a device).
    pub fn temp_path(&self) -> &Path {
        match &self.inner {
            Inner::Temp(t) => t.path(),
            Inner::Device(_) => &self.target,
        }
    }

    /// The target path.
    pub fn target(&self) -> &Path {
        &self.target
    }

    /// Flushes the file to disk and renames it onto the target.
    pub fn commit(self) -> std::io::Result<()> {
        match self.inner {
            Inner::Temp(t) => {
                t.as_file().sync_all()?;
                t.persist(&self.target).map_err(|e| e.error)?;
            }
            // A device has nothing to sync (`/dev/null` refuses fsync) or rename.
            Inner::Device(_) => {}
        }
        Ok(())
    }

    /// Keeps the temporary file under its own name (a partial output worth keeping, such as a
    /// recording cut short by a full disk) and returns that name; the target is left as it was.
    pub fn keep_partial(self) -> std::io::Result<PathBuf> {
        match self.inner {
            Inner::Temp(t) => {
                let (_, path) = t.keep().map_err(|e| e.error)?;
                Ok(path)
            }
            Inner::Device(_) => Ok(self.target),
        }
    }
}

/// The OS error alone, without the temporary file's name that `tempfile` appends to a failed
/// create (`… at path "dir/.name.XXXX.partial"`, its source lost): the callers name the
/// target. The kind is kept.
fn without_temp_name(e: std::io::Error) -> std::io::Error {
    if e.raw_os_error().is_some() {
        return e;
    }
    let text = e.to_string();
    match text.find(" at path \"") {
        Some(at) => std::io::Error::new(e.kind(), &text[..at]),
        None => e,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir() -> tempfile::TempDir {
        tempfile::tempdir().expect("tempdir")
    }

    #[test]
    fn special_and_oversized_files_are_refused_before_reading() {
        let e = read_capped(Path::new("/dev/zero"), DBC_MAX, "DBC file").expect_err("refused");
        assert!(matches!(e, ReadError::NotRegular { .. }), "{e}");
        assert!(e.to_string().contains("character device"), "{e}");
        let d = dir();
        assert!(matches!(
            read_capped(d.path(), DBC_MAX, "DBC file").expect_err("refused"),
            ReadError::NotRegular { .. }
        ));
        let big = d.path().join("big.toml");
        std::fs::write(&big, vec![b'#'; 101]).expect("write");
        let e = read_capped(&big, 100, "config file").expect_err("refused");
        assert_eq!(
            e.to_string(),
            format!(
                "{}: 101 bytes is more than the 100 bytes a config file may have",
                big.display()
            )
        );
        assert_eq!(
            read_capped(&big, 101, "config file").expect("fits").len(),
            101
        );
    }

    #[test]
    fn an_output_through_a_symlink_to_the_input_is_the_same_file() {
        let d = dir();
        let input = d.path().join("orig.mcap");
        std::fs::write(&input, b"data").expect("write");
        let link = d.path().join("link.log");
        std::os::unix::fs::symlink(&input, &link).expect("symlink");
        assert!(refuse_same_file(&link, [input.as_path()]).is_err());
        assert!(refuse_same_file(&input, [input.as_path()]).is_err());
        let other = d.path().join("other.log");
        assert!(refuse_same_file(&other, [input.as_path()]).is_ok());
        assert_eq!(std::fs::read(&input).expect("read"), b"data");
    }

    #[test]
    fn an_uncommitted_output_leaves_the_target_as_it_was() {
        use std::io::Write;
        let d = dir();
        let target = d.path().join("out.mcap");
        std::fs::write(&target, b"old").expect("write");
        {
            let mut out = Output::create(&target).expect("create");
            out.file().write_all(b"new, half").expect("write");
        }
        assert_eq!(std::fs::read(&target).expect("read"), b"old");
        assert_eq!(std::fs::read_dir(d.path()).expect("dir").count(), 1);
        let mut out = Output::create(&target).expect("create");
        out.file().write_all(b"new").expect("write");
        out.commit().expect("commit");
        assert_eq!(std::fs::read(&target).expect("read"), b"new");
        assert_eq!(std::fs::read_dir(d.path()).expect("dir").count(), 1);
        let e = Output::create(&d.path().join("missing/out.mcap")).expect_err("no such dir");
        assert_eq!(e.kind(), std::io::ErrorKind::NotFound);
        assert!(!e.to_string().contains(".partial"), "{e}");
        assert!(Output::create(d.path()).is_err());
    }

    #[test]
    fn a_device_target_is_written_as_it_is_never_replaced() {
        use std::io::Write;
        let mut out = Output::create(Path::new("/dev/null")).expect("open");
        assert_eq!(out.temp_path(), Path::new("/dev/null"));
        out.file().write_all(b"gone").expect("write");
        out.commit().expect("commit");
        let m = std::fs::metadata("/dev/null").expect("stat");
        assert!(!m.is_file(), "/dev/null must stay a device");
        let mut full = Output::create(Path::new("/dev/full")).expect("open");
        let e = full.file().write_all(b"x").expect_err("ENOSPC");
        assert_eq!(e.raw_os_error(), Some(28));
    }
}
