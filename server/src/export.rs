//! GetArtifacts: a finished job's files streamed from disk a chunk at a
//! time (an export holds one chunk in memory, not the file), at most
//! [`MAX_EXPORTS`] at once, each file checked at its end against the
//! SHA-256 the store recorded when the job ended.

use std::path::PathBuf;
use std::pin::Pin;
use std::sync::Arc;

use futures::{Stream, StreamExt};
use irl_proto::v1 as pb;
use sha2::{Digest, Sha256};
use tokio::io::AsyncReadExt;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::Status;

/// Bytes of one ArtifactChunk.
const CHUNK_BYTES: usize = 1 << 20;

/// Exports streaming at once; one more is refused (ResourceExhausted)
/// rather than queued, so stalled clients cannot pile up.
pub(crate) const MAX_EXPORTS: usize = 8;

pub(crate) type ChunkStream = Pin<Box<dyn Stream<Item = Result<pb::ArtifactChunk, Status>> + Send>>;

/// An artifact to send: its name in the job directory and, if the store
/// indexed it, the SHA-256 it had when the job ended.
pub(crate) struct Artifact {
    pub(crate) name: String,
    pub(crate) sha256: Option<String>,
}

/// The exports in progress.
#[derive(Clone)]
pub(crate) struct Exports(Arc<Semaphore>);

impl Default for Exports {
    fn default() -> Self {
        Self(Arc::new(Semaphore::new(MAX_EXPORTS)))
    }
}

impl Exports {
    /// The stream of `files` of `dir`, or a refusal if [`MAX_EXPORTS`] are
    /// streaming already.
    pub(crate) fn stream(&self, dir: PathBuf, files: Vec<Artifact>) -> Result<ChunkStream, Status> {
        let permit = self.0.clone().try_acquire_owned().map_err(|_| {
            Status::resource_exhausted(format!("{MAX_EXPORTS} exports are streaming from this server already; try again shortly"))
        })?;
        let chunks = futures::stream::iter(files).flat_map(move |artifact| file_chunks(dir.join(&artifact.name), artifact));
        Ok(Box::pin(Held { inner: Box::pin(chunks), _permit: permit }))
    }
}

/// A stream that holds an export slot until it is dropped.
struct Held {
    inner: ChunkStream,
    _permit: OwnedSemaphorePermit,
}

impl Stream for Held {
    type Item = Result<pb::ArtifactChunk, Status>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut std::task::Context<'_>) -> std::task::Poll<Option<Self::Item>> {
        self.inner.as_mut().poll_next(cx)
    }
}

/// Where one file's stream is.
struct Reading {
    path: PathBuf,
    artifact: Artifact,
    file: Option<tokio::fs::File>,
    hasher: Sha256,
    sent_any: bool,
    done: bool,
}

/// One file's chunks (an empty file is one empty chunk), then an error
/// instead of the end if its bytes no longer match the recorded digest.
fn file_chunks(path: PathBuf, artifact: Artifact) -> impl Stream<Item = Result<pb::ArtifactChunk, Status>> + Send {
    let start = Reading { path, artifact, file: None, hasher: Sha256::new(), sent_any: false, done: false };
    futures::stream::unfold(start, |mut at| async move {
        if at.done {
            return None;
        }
        let name = at.artifact.name.clone();
        let chunk = next_chunk(&mut at).await.map(|data| pb::ArtifactChunk { file_name: name, data });
        if chunk.is_err() {
            at.done = true;
        }
        match chunk {
            Ok(c) if c.data.is_empty() && at.sent_any => None,
            chunk => {
                at.sent_any = true;
                Some((chunk, at))
            }
        }
    })
}

/// The next bytes of the file (empty at its end, once checked).
async fn next_chunk(at: &mut Reading) -> Result<Vec<u8>, Status> {
    let name = &at.artifact.name;
    if at.file.is_none() {
        at.file = Some(tokio::fs::File::open(&at.path).await.map_err(|e| Status::internal(format!("{name}: {e}")))?);
    }
    let file = at.file.as_mut().expect("opened above");
    let mut data = Vec::with_capacity(CHUNK_BYTES);
    file.take(CHUNK_BYTES as u64).read_to_end(&mut data).await.map_err(|e| Status::internal(format!("{name}: {e}")))?;
    if !data.is_empty() {
        at.hasher.update(&data);
        return Ok(data);
    }
    at.done = true;
    let got = crate::store::hex(&std::mem::take(&mut at.hasher).finalize());
    match &at.artifact.sha256 {
        Some(want) if *want != got => Err(Status::data_loss(format!(
            "{name}: its contents no longer match the SHA-256 recorded when the job ended (the file was changed or damaged on the server's disk)"
        ))),
        _ => Ok(data),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn collect(stream: ChunkStream) -> Vec<Result<pb::ArtifactChunk, Status>> {
        tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap().block_on(stream.collect())
    }

    fn sha(bytes: &[u8]) -> Option<String> {
        Some(crate::store::hex(&Sha256::digest(bytes)))
    }

    #[test]
    fn files_stream_in_chunks_and_a_changed_file_is_an_error() {
        let dir = std::env::temp_dir().join(format!("irl-export-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let big: Vec<u8> = (0..CHUNK_BYTES + 5).map(|i| i as u8).collect();
        std::fs::write(dir.join("big"), &big).unwrap();
        std::fs::write(dir.join("empty"), b"").unwrap();
        std::fs::write(dir.join("changed"), b"now").unwrap();
        let exports = Exports::default();
        let files = vec![
            Artifact { name: "big".into(), sha256: sha(&big) },
            Artifact { name: "empty".into(), sha256: sha(b"") },
            Artifact { name: "changed".into(), sha256: sha(b"then") },
        ];
        let chunks = collect(exports.stream(dir.clone(), files).unwrap());
        let sizes: Vec<(String, usize)> =
            chunks.iter().filter_map(|c| c.as_ref().ok()).map(|c| (c.file_name.clone(), c.data.len())).collect();
        assert_eq!(sizes, [("big".into(), CHUNK_BYTES), ("big".into(), 5), ("empty".into(), 0), ("changed".into(), 3)]);
        let error = chunks.last().unwrap().as_ref().unwrap_err();
        assert_eq!(error.code(), tonic::Code::DataLoss);
        assert!(error.message().starts_with("changed: its contents no longer match"), "{}", error.message());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn exports_past_the_limit_are_refused_until_one_ends() {
        let exports = Exports::default();
        let held: Vec<_> = (0..MAX_EXPORTS).map(|_| exports.stream(PathBuf::from("/nonexistent"), vec![]).unwrap()).collect();
        let refused = exports.stream(PathBuf::from("/nonexistent"), vec![]).err().unwrap();
        assert_eq!(refused.code(), tonic::Code::ResourceExhausted);
        drop(held);
        assert!(exports.stream(PathBuf::from("/nonexistent"), vec![]).is_ok());
    }
}
