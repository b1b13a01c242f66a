//! Paths from the wire, confined to the server's root directory.
//!
//! As PX4 (`mavlink_ftp.cpp`, `_constructPath`), every path is taken relative to the root:
//! `/a/b`, `a/b` and `./a//b` name the same file. Unlike PX4, which only refuses a `..`
//! component (`_validatePath`) and follows any symbolic link, a path is refused here when it
//! is not UTF-8, when a component is `..` or is not a plain name on this platform, or when an
//! existing part of it resolves (through symbolic links) to a place outside the root: the
//! storage directory is the vehicle's "SD card", and a ground station may not reach past it.
//! FTP cannot create links, so links in the root are the operator's; one that points inside is
//! followed, one that points outside (or nowhere) is refused.

use std::path::{Component, Path, PathBuf};

/// The `@MAV_LOG` virtual directory of the spec ("Virtual Directory Entries"), mapped, as PX4
/// maps it (`_mav_log_dir`, PX4_STORAGEDIR "/log"), to `log/` of the root.
const MAV_LOG_ALIAS: &str = "@MAV_LOG";
const LOG_DIR: &str = "log";

/// Why a path was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PathError {
    /// Not UTF-8 (NAK Fail).
    NotUtf8,
    /// Would leave the root (NAK FileProtected, as PX4 answers a `..`).
    Outside,
}

/// The canonical root directory and the resolution of wire paths below it.
#[derive(Debug, Clone)]
pub struct Root {
    dir: PathBuf,
}

/// A resolved path.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Resolved {
    /// The path on disk (root joined with the relative part; links not resolved).
    pub full: PathBuf,
    /// Whether it is the root itself (which may not be removed or renamed).
    pub is_root: bool,
}

impl Root {
    /// `dir` must exist; it is canonicalised once, here.
    pub fn new(dir: &Path) -> std::io::Result<Root> {
        Ok(Root {
            dir: dir.canonicalize()?,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Resolves the bytes of a wire path (up to its first NUL).
    pub fn resolve(&self, raw: &[u8]) -> Result<Resolved, PathError> {
        let raw = raw.split(|&b| b == 0).next().unwrap_or(&[]);
        let text = std::str::from_utf8(raw).map_err(|_| PathError::NotUtf8)?;
        let text = match text.strip_prefix(MAV_LOG_ALIAS) {
            Some(rest) if rest.is_empty() || rest.starts_with('/') => format!("{LOG_DIR}{rest}"),
            _ => text.to_string(),
        };
        let mut rel = PathBuf::new();
        for part in text.split('/') {
            match part {
                "" | "." => continue,
                ".." => return Err(PathError::Outside),
                p => {
                    // One plain name, nothing the platform reads as a prefix, a root or a
                    // separator of its own (a `C:` or `a\b` on Windows).
                    let mut c = Path::new(p).components();
                    match (c.next(), c.next()) {
                        (Some(Component::Normal(n)), None) if n == p => rel.push(p),
                        _ => return Err(PathError::Outside),
                    }
                }
            }
        }
        let is_root = rel.as_os_str().is_empty();
        let full = self.dir.join(&rel);
        self.check_inside(&full)?;
        Ok(Resolved { full, is_root })
    }

    /// The deepest part of `full` that exists must resolve, links followed, inside the root
    /// (the parts below it do not exist, so they cannot be links).
    fn check_inside(&self, full: &Path) -> Result<(), PathError> {
        let mut p = full;
        loop {
            if p.symlink_metadata().is_ok() {
                // A dangling link cannot be canonicalised: refused, as one pointing out.
                return match p.canonicalize() {
                    Ok(c) if c.starts_with(&self.dir) => Ok(()),
                    _ => Err(PathError::Outside),
                };
            }
            match p.parent() {
                Some(parent) if parent.starts_with(&self.dir) => p = parent,
                _ => return Err(PathError::Outside),
            }
        }
    }
}
