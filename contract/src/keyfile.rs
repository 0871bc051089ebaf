//! Swarm key files: 64 hexadecimal digits (the text format is
//! [`covis_protocol::SwarmKey::to_key_file`]'s), readable by the owner only. `covisd keygen`
//! and `covis-swarm` write them with [`generate`]; the daemon reads them with [`read`].
//!
//! Invariant: like ssh with a private key, [`read`] refuses a file that group or others may
//! access (any of the mode bits 0o077) unless the caller passes [`KeyAccess::AnyMode`]; the
//! mode is taken from the opened file itself, so a file swapped in between a check and the
//! read cannot slip through.

use std::fmt;
use std::io::{self, Read, Write};
use std::os::unix::fs::{OpenOptionsExt, PermissionsExt};
use std::path::{Path, PathBuf};

use covis_protocol::{KeyFileError, SwarmKey};

/// Why a key file could not be written or read.
#[derive(Debug)]
pub enum KeyFileIoError {
    /// The operating system's random source failed.
    Random(io::Error),
    /// The file could not be created, written or read (it exists, for [`generate`]).
    File {
        /// The key file.
        path: PathBuf,
        /// Why.
        source: io::Error,
    },
    /// Group or others may access the file (and the caller asked for [`KeyAccess::OwnerOnly`]).
    Permissions {
        /// The key file.
        path: PathBuf,
        /// Its permission bits.
        mode: u32,
    },
    /// The contents are not a key.
    Contents {
        /// The key file.
        path: PathBuf,
        /// Why.
        source: KeyFileError,
    },
}

impl fmt::Display for KeyFileIoError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            KeyFileIoError::Random(e) => write!(f, "getrandom: {e}"),
            KeyFileIoError::File { path, source } => write!(f, "{}: {source}", path.display()),
            KeyFileIoError::Permissions { path, mode } => write!(
                f,
                "{}: mode {mode:04o} lets group or others access the swarm key; \
                 run `chmod 600 {}`",
                path.display(),
                path.display()
            ),
            KeyFileIoError::Contents { path, source } => {
                write!(f, "{}: {source}", path.display())
            }
        }
    }
}

impl std::error::Error for KeyFileIoError {}

/// 64 random bits from the operating system's CSPRNG.
pub fn random_u64() -> io::Result<u64> {
    let mut b = [0u8; 8];
    let mut filled = 0;
    while filled < b.len() {
        // SAFETY: the pointer and length describe the unfilled tail of `b`.
        let n = unsafe { libc::getrandom(b[filled..].as_mut_ptr().cast(), b.len() - filled, 0) };
        if n < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                continue;
            }
            return Err(e);
        }
        filled += n as usize;
    }
    Ok(u64::from_ne_bytes(b))
}

/// A fresh random swarm key from the operating system's CSPRNG (`covisd keygen -` prints
/// its [`SwarmKey::to_key_file`] text).
pub fn random_key() -> Result<SwarmKey, KeyFileIoError> {
    let mut key = [0u8; covis_protocol::auth::KEY_LEN];
    for chunk in key.chunks_mut(8) {
        let r = random_u64().map_err(KeyFileIoError::Random)?;
        chunk.copy_from_slice(&r.to_ne_bytes());
    }
    Ok(SwarmKey::from_bytes(key))
}

/// Writes a fresh random swarm key to `path` with mode 0600; never overwrites.
pub fn generate(path: &Path) -> Result<SwarmKey, KeyFileIoError> {
    let key = random_key()?;
    write(path, &key)?;
    Ok(key)
}

/// Writes `key` to a new file at `path` with mode 0600; never overwrites.
pub fn write(path: &Path, key: &SwarmKey) -> Result<(), KeyFileIoError> {
    let file_error = |source| KeyFileIoError::File {
        path: path.to_owned(),
        source,
    };
    let mut f = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .mode(0o600)
        .open(path)
        .map_err(file_error)?;
    f.write_all(key.to_key_file().as_bytes())
        .and_then(|_| f.sync_all())
        .map_err(file_error)
}

/// Which permission bits [`read`] accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KeyAccess {
    /// The owner's only (no bit of 0o077), as ssh demands of a private key.
    OwnerOnly,
    /// Any: the caller has its own reason (a systemd credential, whose directory only the
    /// service can enter) or an explicit, warned exception.
    AnyMode,
}

/// A key as [`read`] found it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ReadKey {
    /// The key.
    pub key: SwarmKey,
    /// The file's permission bits where they let group or others in (only possible with
    /// [`KeyAccess::AnyMode`]), for the caller to warn about.
    pub exposed_mode: Option<u32>,
}

/// Reads the key file at `path`, refusing group or other access unless `access` allows it.
pub fn read(path: &Path, access: KeyAccess) -> Result<ReadKey, KeyFileIoError> {
    let file_error = |source| KeyFileIoError::File {
        path: path.to_owned(),
        source,
    };
    let mut file = std::fs::File::open(path).map_err(file_error)?;
    let mode = file.metadata().map_err(file_error)?.permissions().mode() & 0o7777;
    let exposed_mode = (mode & 0o077 != 0).then_some(mode);
    if exposed_mode.is_some() && access == KeyAccess::OwnerOnly {
        return Err(KeyFileIoError::Permissions {
            path: path.to_owned(),
            mode,
        });
    }
    let mut bytes = Vec::new();
    file.read_to_end(&mut bytes).map_err(file_error)?;
    let key = SwarmKey::parse_key_file(&bytes).map_err(|source| KeyFileIoError::Contents {
        path: path.to_owned(),
        source,
    })?;
    Ok(ReadKey { key, exposed_mode })
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn generated_keys_are_private_fresh_and_never_overwritten() {
        let dir = std::env::temp_dir().join(format!("covis-keyfile-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let (a, b) = (dir.join("a.key"), dir.join("b.key"));
        let ka = generate(&a).unwrap();
        let kb = generate(&b).unwrap();
        assert_ne!(ka, kb);
        assert_eq!(read(&a, KeyAccess::OwnerOnly).unwrap().key, ka);
        let mode = std::fs::metadata(&a).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert!(matches!(generate(&a), Err(KeyFileIoError::File { .. })));
        assert_eq!(
            read(&a, KeyAccess::OwnerOnly).unwrap().key,
            ka,
            "not overwritten"
        );
        std::fs::write(&b, "xyz").unwrap();
        assert!(matches!(
            read(&b, KeyAccess::OwnerOnly),
            Err(KeyFileIoError::Contents { .. })
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn keys_open_to_group_or_others_are_refused_unless_allowed() {
        let dir = std::env::temp_dir().join(format!("covis-keymode-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("swarm.key");
        let key = generate(&path).unwrap();
        for (mode, refused) in [
            (0o600, false),
            (0o400, false),
            (0o640, true),
            (0o644, true),
            (0o604, true),
            (0o620, true),
        ] {
            std::fs::set_permissions(&path, std::fs::Permissions::from_mode(mode)).unwrap();
            match read(&path, KeyAccess::OwnerOnly) {
                Err(e @ KeyFileIoError::Permissions { .. }) => {
                    assert!(refused, "{mode:o}");
                    let text = e.to_string();
                    assert!(text.contains(&format!("mode 0{mode:o}")), "{text}");
                    assert!(text.contains("chmod 600"), "{text}");
                }
                Ok(r) => {
                    assert!(!refused, "{mode:o} accepted");
                    assert_eq!(
                        r,
                        ReadKey {
                            key: key.clone(),
                            exposed_mode: None
                        }
                    );
                }
                Err(e) => panic!("{e}"),
            }
            let r = read(&path, KeyAccess::AnyMode).unwrap();
            assert_eq!(r.key, key);
            assert_eq!(r.exposed_mode, refused.then_some(mode));
        }
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
