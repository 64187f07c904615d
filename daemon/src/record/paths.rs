//! A recording's directory under its root, and the files in it.
//!
//! The requested path is checked as text first (relative, no `..` or `.` components, no empty
//! ones, short names), then opened one component at a time from the root's descriptor with
//! `O_NOFOLLOW | O_DIRECTORY`: a symlink anywhere on the way is refused, whatever it points
//! to, and so is anything that is not a directory. Nothing is created until every existing
//! component has been opened and every file name is known to be free; the files are created
//! with `O_EXCL | O_NOFOLLOW` in the directory's descriptor, so nothing is ever overwritten or
//! reached through a link swapped in meanwhile.

use std::fs::File;
use std::os::fd::{AsFd, OwnedFd};
use std::path::{Path, PathBuf};

use nix::errno::Errno;
use nix::fcntl::{OFlag, openat};
use nix::sys::stat::{Mode, fstat, fstatat, mkdirat};

use crate::api::ops::OpError;
use crate::api::protocol::code;

/// Most components of a recording's directory.
pub const MAX_COMPONENTS: usize = 16;
/// Longest component (bytes), as most filesystems allow.
pub const MAX_NAME_BYTES: usize = 255;

/// An opened recording directory.
#[derive(Debug)]
pub struct RecordDir {
    fd: OwnedFd,
    path: PathBuf,
}

fn refused(message: impl Into<String>) -> OpError {
    OpError::new(code::PATH_NOT_ALLOWED, message)
}

/// The typed error of a failed filesystem call.
pub fn fs_error(errno: Errno, what: &str) -> OpError {
    match errno {
        Errno::ENOSPC | Errno::EDQUOT => OpError::new(
            code::DISK_FULL,
            format!("{what}: no space left on the device"),
        ),
        Errno::EROFS => OpError::new(
            code::READ_ONLY_FILESYSTEM,
            format!("{what}: the filesystem is read-only"),
        ),
        Errno::EEXIST => OpError::new(code::EXISTS, format!("{what}: already exists")),
        other => OpError::new(code::IO_ERROR, format!("{what}: {}", other.desc())),
    }
}

/// The components of a requested directory, checked as text.
pub fn components(dir: &str) -> Result<Vec<&str>, OpError> {
    if dir.starts_with('/') {
        return Err(refused(format!(
            "dir \"{}\" is absolute: give a path relative to the recording root",
            dir.escape_debug()
        )));
    }
    let parts: Vec<&str> = dir.strip_suffix('/').unwrap_or(dir).split('/').collect();
    if parts.len() > MAX_COMPONENTS {
        return Err(refused(format!(
            "dir has {} components; at most {MAX_COMPONENTS}",
            parts.len()
        )));
    }
    for part in &parts {
        let why = match *part {
            "" => Some("an empty component"),
            "." | ".." => Some("a '.' or '..' component"),
            p if p.len() > MAX_NAME_BYTES => Some("a component longer than 255 bytes"),
            p if p.contains('\0') => Some("a NUL byte"),
            _ => None,
        };
        if let Some(why) = why {
            return Err(refused(format!(
                "dir \"{}\" has {why}: it must stay under the recording root",
                dir.escape_debug()
            )));
        }
    }
    Ok(parts)
}

impl RecordDir {
    /// Opens (creating what is missing) `dir` under `root`, after checking that none of
    /// `files` exists in it yet.
    pub fn open(root: &Path, dir: &str, files: &[String]) -> Result<RecordDir, OpError> {
        let parts = components(dir)?;
        let dir_flags = OFlag::O_RDONLY | OFlag::O_DIRECTORY | OFlag::O_CLOEXEC;
        let root_fd = nix::fcntl::open(root, dir_flags, Mode::empty())
            .map_err(|e| fs_error(e, &format!("recording root {}", root.display())))?;
        let mut fd = root_fd;
        let mut missing = Vec::new();
        for (i, part) in parts.iter().enumerate() {
            match openat(
                fd.as_fd(),
                *part,
                dir_flags | OFlag::O_NOFOLLOW,
                Mode::empty(),
            ) {
                Ok(next) => fd = next,
                Err(Errno::ENOENT) => {
                    missing = parts[i..].to_vec();
                    break;
                }
                Err(Errno::ELOOP) | Err(Errno::ENOTDIR) => {
                    return Err(refused(format!(
                        "\"{}\" in dir \"{}\" is a symlink or not a directory",
                        part.escape_debug(),
                        dir.escape_debug()
                    )));
                }
                Err(e) => return Err(fs_error(e, &format!("dir \"{}\"", dir.escape_debug()))),
            }
        }
        if missing.is_empty() {
            for name in files {
                match fstatat(
                    fd.as_fd(),
                    name.as_str(),
                    nix::fcntl::AtFlags::AT_SYMLINK_NOFOLLOW,
                ) {
                    Err(Errno::ENOENT) => {}
                    Ok(_) => {
                        return Err(OpError::new(
                            code::EXISTS,
                            format!("{dir}/{name} exists: recordings never overwrite files"),
                        ));
                    }
                    Err(e) => return Err(fs_error(e, &format!("{dir}/{name}"))),
                }
            }
        }
        for part in missing {
            mkdirat(fd.as_fd(), part, Mode::from_bits_truncate(0o755))
                .map_err(|e| fs_error(e, &format!("creating \"{}\"", dir.escape_debug())))?;
            fd = openat(
                fd.as_fd(),
                part,
                dir_flags | OFlag::O_NOFOLLOW,
                Mode::empty(),
            )
            .map_err(|e| fs_error(e, &format!("dir \"{}\"", dir.escape_debug())))?;
        }
        let mut path = root.to_path_buf();
        path.extend(parts);
        Ok(RecordDir { fd, path })
    }

    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Creates a new, empty file (never an existing one, never through a link).
    pub fn create(&self, name: &str) -> Result<File, OpError> {
        let flags =
            OFlag::O_WRONLY | OFlag::O_CREAT | OFlag::O_EXCL | OFlag::O_NOFOLLOW | OFlag::O_CLOEXEC;
        openat(
            self.fd.as_fd(),
            name,
            flags,
            Mode::from_bits_truncate(0o644),
        )
        .map(File::from)
        .map_err(|e| fs_error(e, &format!("{}/{name}", self.path.display())))
    }

    /// Creates the recording's first files; on a failure removes those it created.
    pub fn create_files(&self, names: &[String]) -> Result<Vec<File>, OpError> {
        let mut files = Vec::with_capacity(names.len());
        for name in names {
            match self.create(name) {
                Ok(file) => files.push(file),
                Err(e) => {
                    for done in &names[..files.len()] {
                        self.remove(done);
                    }
                    return Err(e);
                }
            }
        }
        Ok(files)
    }

    /// Removes a file of the directory (an empty file of a port that recorded nothing).
    pub fn remove(&self, name: &str) {
        let _ = nix::unistd::unlinkat(
            self.fd.as_fd(),
            name,
            nix::unistd::UnlinkatFlags::NoRemoveDir,
        );
    }

    /// Whether the directory was removed since it was opened.
    pub fn removed(&self) -> bool {
        fstat(self.fd.as_fd()).is_ok_and(|st| st.st_nlink == 0)
    }
}
