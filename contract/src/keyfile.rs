//! Swarm key files: 64 hexadecimal digits (the text format is
//! [`covis_protocol::SwarmKey::to_key_file`]'s), readable by the owner only. `covisd keygen`
//! and `covis-swarm` write them with [`generate`]; the daemon reads them with [`read`].

use std::fmt;
use std::io::{self, Write};
use std::os::unix::fs::OpenOptionsExt;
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

/// Writes a fresh random swarm key to `path` with mode 0600; never overwrites.
pub fn generate(path: &Path) -> Result<SwarmKey, KeyFileIoError> {
    let mut key = [0u8; covis_protocol::auth::KEY_LEN];
    for chunk in key.chunks_mut(8) {
        let r = random_u64().map_err(KeyFileIoError::Random)?;
        chunk.copy_from_slice(&r.to_ne_bytes());
    }
    let key = SwarmKey::from_bytes(key);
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
        .map_err(file_error)?;
    Ok(key)
}

/// Reads the key file at `path`.
pub fn read(path: &Path) -> Result<SwarmKey, KeyFileIoError> {
    let bytes = std::fs::read(path).map_err(|source| KeyFileIoError::File {
        path: path.to_owned(),
        source,
    })?;
    SwarmKey::parse_key_file(&bytes).map_err(|source| KeyFileIoError::Contents {
        path: path.to_owned(),
        source,
    })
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
        assert_eq!(read(&a).unwrap(), ka);
        let mode = std::fs::metadata(&a).unwrap().permissions().mode();
        assert_eq!(mode & 0o777, 0o600);
        assert!(matches!(generate(&a), Err(KeyFileIoError::File { .. })));
        assert_eq!(read(&a).unwrap(), ka, "not overwritten");
        std::fs::write(&b, "xyz").unwrap();
        assert!(matches!(read(&b), Err(KeyFileIoError::Contents { .. })));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
