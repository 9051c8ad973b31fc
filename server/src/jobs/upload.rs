//! A job's uploads (its demos or logs, its model) received into files of
//! `<data-dir>/uploads/` as their bytes arrive and hashed on the way: the
//! server never holds an upload whole in memory (docs/DEMOS.md, "What demos
//! cost in memory"). The demos are then parsed from that file, and the
//! store's blob and the job directory's copy are linked from it
//! ([`crate::store::link_or_copy`]).
//!
//! A file is named `upload.tmp.<pid>.<n>`: one a crash leaves behind is
//! removed when the next server opens the data directory, as the other
//! temporary files are.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use sha2::{Digest, Sha256};
use tokio::io::AsyncWriteExt;

use super::SubmitError;
use crate::store::hex;

/// An upload received whole into its file, which goes with it.
#[derive(Debug)]
pub(crate) struct Staged {
    path: PathBuf,
    len: u64,
    sha256: String,
}

impl Staged {
    /// Where its bytes are.
    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    /// Its size in bytes.
    pub(crate) fn len(&self) -> u64 {
        self.len
    }

    /// The SHA-256 of its bytes, hex.
    pub(crate) fn sha256(&self) -> &str {
        &self.sha256
    }

    /// Its bytes, read whole: for a model, which its job keeps to send to
    /// its workers.
    pub(crate) fn read(&self) -> Result<Vec<u8>, SubmitError> {
        std::fs::read(&self.path).map_err(|source| SubmitError::Io { path: self.path.clone(), source })
    }

    /// Writes `bytes` (an upload that came whole, in a SubmitJob message)
    /// into a file of `dir`, so that it is parsed from there as a streamed
    /// one is.
    pub(crate) fn write(dir: &Path, bytes: &[u8]) -> Result<Self, SubmitError> {
        let path = staging_path(dir);
        let io = |source| SubmitError::Io { path: path.clone(), source };
        std::fs::write(&path, bytes).map_err(io)?;
        let staged = Self { path: path.clone(), len: bytes.len() as u64, sha256: hex(&Sha256::digest(bytes)) };
        std::fs::File::open(&path).and_then(|f| f.sync_all()).map_err(io)?;
        Ok(staged)
    }
}

impl Drop for Staged {
    fn drop(&mut self) {
        // The store and the job directory hold links of their own by now,
        // or the submission was refused.
        let _ = std::fs::remove_file(&self.path);
    }
}

/// An upload being received: its file, its digest so far, and the size its
/// sender declared (more bytes are refused as they come, fewer at the end).
pub(crate) struct Receiver {
    file: tokio::fs::File,
    hasher: Sha256,
    received: u64,
    /// Removed if the upload does not complete.
    staged: Staged,
    declared: u64,
    field: &'static str,
}

impl Receiver {
    /// Starts receiving `declared` bytes of `field` (`demos_bytes`,
    /// `env_model_bytes`) into a new file of `dir`.
    pub(crate) async fn create(dir: &Path, field: &'static str, declared: u64) -> Result<Self, SubmitError> {
        let path = staging_path(dir);
        let file = tokio::fs::File::create(&path).await.map_err(|source| SubmitError::Io { path: path.clone(), source })?;
        let staged = Staged { path, len: 0, sha256: String::new() };
        Ok(Self { file, hasher: Sha256::new(), received: 0, staged, declared, field })
    }

    /// Bytes still to come.
    pub(crate) fn remaining(&self) -> u64 {
        self.declared - self.received
    }

    /// Appends `bytes`; more than were declared are refused, naming the field.
    pub(crate) async fn write(&mut self, bytes: &[u8]) -> Result<(), SubmitError> {
        if bytes.len() as u64 > self.remaining() {
            return Err(SubmitError::Upload(format!("{}: {} bytes were declared, and more were sent", self.field, self.declared)));
        }
        self.hasher.update(bytes);
        self.received += bytes.len() as u64;
        self.file.write_all(bytes).await.map_err(|source| SubmitError::Io { path: self.staged.path.clone(), source })
    }

    /// The upload, once all its declared bytes have come and are on disk.
    pub(crate) async fn finish(mut self) -> Result<Staged, SubmitError> {
        if self.received != self.declared {
            return Err(SubmitError::Upload(format!(
                "{}: {} bytes were declared, and the upload ended after {}",
                self.field, self.declared, self.received
            )));
        }
        let io = |source| SubmitError::Io { path: self.staged.path.clone(), source };
        self.file.flush().await.map_err(io)?;
        // On disk before the store points at it: a job resumed after a
        // crash reads it from there.
        self.file.sync_all().await.map_err(io)?;
        self.staged.len = self.received;
        self.staged.sha256 = hex(&self.hasher.finalize());
        Ok(self.staged)
    }
}

/// A new file name in `dir`, never the same twice in one process.
fn staging_path(dir: &Path) -> PathBuf {
    static NEXT: AtomicU64 = AtomicU64::new(0);
    dir.join(format!("upload.tmp.{}.{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::store::link_or_copy;

    fn dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("irl-upload-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[tokio::test]
    async fn a_received_upload_is_its_bytes_and_their_digest_and_goes_when_dropped() {
        let dir = dir("received");
        let mut r = Receiver::create(&dir, "demos_bytes", 10).await.unwrap();
        r.write(b"hello").await.unwrap();
        r.write(b"world").await.unwrap();
        let staged = r.finish().await.unwrap();
        assert_eq!(std::fs::read(staged.path()).unwrap(), b"helloworld");
        assert_eq!(staged.sha256(), hex(&Sha256::digest(b"helloworld")));
        assert_eq!(staged.len(), 10);
        let written = Staged::write(&dir, b"helloworld").unwrap();
        assert_eq!(written.sha256(), staged.sha256());
        let path = staged.path().to_path_buf();
        link_or_copy(&path, &dir.join("kept")).unwrap();
        drop(staged);
        assert!(!path.exists());
        assert_eq!(std::fs::read(dir.join("kept")).unwrap(), b"helloworld");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[tokio::test]
    async fn more_or_fewer_bytes_than_declared_are_refused_naming_the_field() {
        let dir = dir("declared");
        let mut r = Receiver::create(&dir, "demos_bytes", 4).await.unwrap();
        let err = r.write(b"12345").await.unwrap_err().to_string();
        assert!(err.contains("demos_bytes: 4 bytes were declared, and more were sent"), "{err}");
        r.write(b"12").await.unwrap();
        let err = r.finish().await.unwrap_err().to_string();
        assert!(err.contains("demos_bytes: 4 bytes were declared, and the upload ended after 2"), "{err}");
        // Nothing is left of the refused upload.
        assert_eq!(std::fs::read_dir(&dir).unwrap().count(), 0);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
