//! Checkpoints: a job's whole training state between two iterations, so a
//! restarted server picks the job up where it stopped.
//!
//! A [`State`] is named f32 tensors (network weights, normalizer statistics,
//! optimizer moments) and named JSON values (counters, generator states),
//! filled by each part of the job for itself under its own prefix. On disk
//! (`<job dir>/checkpoints/iter-000040.ckpt`) it is safetensors bytes (the
//! JSON as the "state" metadata entry, the format's version as "format")
//! behind a 16-byte header: the magic `IRLCKPT1`, the payload's length
//! (u32 LE) and its CRC-32 (u32 LE), so a torn or bit-flipped file is
//! detected and the previous one used instead. Files are written atomically
//! (temporary file, fsync, rename, fsync of the directory); the newest `keep`
//! are kept.
//!
//! What the values hold is the server's own serde types (the training
//! loop's counters and progress, each algorithm's generators), never wire
//! messages, so changing the protocol does not change the format. The
//! format is versioned: [`FORMAT`] is what this server writes and reads; a
//! checkpoint of another version (irl-checkpoint/1, written before the
//! counters became the server's own types) is refused, naming the file and
//! its version, and its job is failed rather than silently started over.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

use irl_core::safetensors_io::{self, Array, TensorFile};
use serde::Serialize;
use serde::de::DeserializeOwned;
use tch::{Device, Kind, Tensor, nn};
use tracing::warn;

const MAGIC: &[u8; 8] = b"IRLCKPT1";
const HEADER: usize = 16;
/// The format this server writes and reads.
pub(crate) const FORMAT: &str = "irl-checkpoint/2";

/// Why a checkpoint (or a value in it) cannot be used.
#[derive(Debug, thiserror::Error)]
pub(crate) enum CheckpointError {
    #[error("not an irl checkpoint (bad header)")]
    BadHeader,
    #[error("truncated: {got} bytes of payload, the header says {want}")]
    Truncated { got: usize, want: usize },
    #[error("CRC-32 mismatch: the file is corrupt")]
    Crc,
    #[error("{0}")]
    Payload(String),
    /// Written by another version of irl: not a corrupt file, a different one.
    #[error("format '{found}', and this server reads '{FORMAT}' only (the job cannot resume from it: resubmit it)")]
    Version { found: String },
    #[error("the checkpoint has no {what} '{name}'")]
    Missing { what: &'static str, name: String },
    #[error("'{name}' has shape {stored:?} in the checkpoint, {wanted:?} in the job")]
    Shape { name: String, stored: Vec<usize>, wanted: Vec<usize> },
    #[error("the checkpoint's '{key}': {source}")]
    Value { key: String, source: serde_json::Error },
    #[error("'{name}': {source}")]
    Torch { name: String, source: tch::TchError },
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

/// Named tensors and values: what a job needs to continue.
#[derive(Default)]
pub(crate) struct State {
    tensors: BTreeMap<String, (Vec<usize>, Vec<f32>)>,
    blobs: BTreeMap<String, Vec<u8>>,
    /// JSON texts, not values: generators hold u128s, which serde_json
    /// writes and reads as text but cannot hold in a `Value`.
    values: BTreeMap<String, String>,
}

impl State {
    pub(crate) fn new() -> Self {
        Self::default()
    }

    /// Stores a copy of `tensor` (any float kind, any device) as f32.
    pub(crate) fn put_tensor(&mut self, name: impl Into<String>, tensor: &Tensor) {
        let t = tensor.detach().to_device(Device::Cpu).to_kind(Kind::Float).contiguous();
        let shape = t.size().iter().map(|d| *d as usize).collect();
        let values = Vec::<f32>::try_from(t.view([-1])).expect("a float tensor converts to Vec<f32>");
        self.tensors.insert(name.into(), (shape, values));
    }

    /// Copies the stored tensor `name` into `target`, whose shape it must have.
    pub(crate) fn copy_tensor(&self, name: &str, target: &Tensor) -> Result<(), CheckpointError> {
        let (shape, values) = self.tensors.get(name).ok_or_else(|| CheckpointError::Missing { what: "tensor", name: name.to_string() })?;
        let want: Vec<usize> = target.size().iter().map(|d| *d as usize).collect();
        if *shape != want {
            return Err(CheckpointError::Shape { name: name.to_string(), stored: shape.clone(), wanted: want });
        }
        let dims: Vec<i64> = want.iter().map(|d| *d as i64).collect();
        let source = Tensor::from_slice(values).view(dims.as_slice()).to_device(target.device()).to_kind(target.kind());
        tch::no_grad(|| target.shallow_clone().f_copy_(&source))
            .map(|_| ())
            .map_err(|source| CheckpointError::Torch { name: name.to_string(), source })
    }

    /// Every variable of `vs` (weights and normalizer statistics), under `prefix`.
    pub(crate) fn put_vars(&mut self, prefix: &str, vs: &nn::VarStore) {
        for (name, tensor) in vs.variables() {
            self.put_tensor(format!("{prefix}{name}"), &tensor);
        }
    }

    /// Restores every variable of `vs` from `prefix`; all must be present.
    pub(crate) fn load_vars(&self, prefix: &str, vs: &nn::VarStore) -> Result<(), CheckpointError> {
        for (name, tensor) in vs.variables() {
            self.copy_tensor(&format!("{prefix}{name}"), &tensor)?;
        }
        Ok(())
    }

    /// The stored tensors whose names start with `prefix`, flat, by name.
    #[cfg(test)]
    pub(crate) fn tensors_under(&self, prefix: &str) -> Vec<(String, Vec<f32>)> {
        self.tensors.iter().filter(|(name, _)| name.starts_with(prefix)).map(|(name, (_, values))| (name.clone(), values.clone())).collect()
    }

    /// Stores opaque bytes (a weights file, say).
    pub(crate) fn put_bytes(&mut self, name: impl Into<String>, bytes: &[u8]) {
        self.blobs.insert(name.into(), bytes.to_vec());
    }

    pub(crate) fn bytes(&self, name: &str) -> Result<&[u8], CheckpointError> {
        self.blobs.get(name).map(Vec::as_slice).ok_or_else(|| CheckpointError::Missing { what: "bytes", name: name.to_string() })
    }

    pub(crate) fn put<T: Serialize>(&mut self, key: impl Into<String>, value: &T) {
        self.values.insert(key.into(), serde_json::to_string(value).expect("checkpoint values serialize"));
    }

    pub(crate) fn get<T: DeserializeOwned>(&self, key: &str) -> Result<T, CheckpointError> {
        let value = self.values.get(key).ok_or_else(|| CheckpointError::Missing { what: "value", name: key.to_string() })?;
        serde_json::from_str(value).map_err(|source| CheckpointError::Value { key: key.to_string(), source })
    }

    /// The file's bytes: header, then safetensors.
    pub(crate) fn to_bytes(&self) -> Vec<u8> {
        let names: Vec<String> = self.tensors.keys().map(|n| format!("t/{n}")).chain(self.blobs.keys().map(|n| format!("b/{n}"))).collect();
        let data = self
            .tensors
            .values()
            .map(|(s, v)| (s.clone(), Array::F32(v)))
            .chain(self.blobs.values().map(|b| (vec![b.len()], Array::U8(b))));
        let arrays: Vec<(&str, Vec<usize>, Array)> = names.iter().zip(data).map(|(n, (s, a))| (n.as_str(), s, a)).collect();
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("state".to_string(), serde_json::to_string(&self.values).expect("strings serialize"));
        let payload = safetensors_io::encode(&arrays, meta).expect("finite shapes encode");
        let mut bytes = Vec::with_capacity(HEADER + payload.len());
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        bytes.extend_from_slice(&payload);
        bytes
    }

    /// Parses and verifies a checkpoint file's bytes.
    pub(crate) fn from_bytes(bytes: &[u8]) -> Result<Self, CheckpointError> {
        if bytes.len() < HEADER || &bytes[..8] != MAGIC {
            return Err(CheckpointError::BadHeader);
        }
        let len = u32::from_le_bytes(bytes[8..12].try_into().expect("4 bytes")) as usize;
        let crc = u32::from_le_bytes(bytes[12..16].try_into().expect("4 bytes"));
        let payload = &bytes[HEADER..];
        if payload.len() != len {
            return Err(CheckpointError::Truncated { got: payload.len(), want: len });
        }
        if crc32fast::hash(payload) != crc {
            return Err(CheckpointError::Crc);
        }
        let bad = |e: irl_core::safetensors_io::TensorFileError| CheckpointError::Payload(e.to_string());
        let file = TensorFile::parse(payload).map_err(bad)?;
        let format = file.metadata("format").map_err(bad)?;
        if format != FORMAT {
            return Err(CheckpointError::Version { found: format.to_string() });
        }
        let values: BTreeMap<String, String> = serde_json::from_str(file.metadata("state").map_err(bad)?)
            .map_err(|e| CheckpointError::Payload(format!("its state is not a JSON object of texts: {e}")))?;
        let (mut tensors, mut blobs) = (BTreeMap::new(), BTreeMap::new());
        for name in file.names() {
            if let Some(tensor) = name.strip_prefix("t/") {
                tensors.insert(tensor.to_string(), file.f32(&name).map_err(bad)?);
            } else if let Some(blob) = name.strip_prefix("b/") {
                blobs.insert(blob.to_string(), file.u8(&name).map_err(bad)?.1);
            } else {
                return Err(CheckpointError::Payload(format!("unexpected entry '{name}'")));
            }
        }
        Ok(Self { tensors, blobs, values })
    }
}

/// A job's checkpoint directory.
pub(crate) struct Checkpoints {
    dir: PathBuf,
    keep: usize,
}

impl Checkpoints {
    pub(crate) fn new(job_dir: &Path, keep: usize) -> Self {
        Self { dir: job_dir.join("checkpoints"), keep: keep.max(1) }
    }

    fn path(&self, iteration: u64) -> PathBuf {
        self.dir.join(format!("iter-{iteration:06}.ckpt"))
    }

    /// The iterations that have a checkpoint file, newest first.
    pub(crate) fn iterations(&self) -> Vec<u64> {
        let mut found: Vec<u64> = std::fs::read_dir(&self.dir)
            .into_iter()
            .flatten()
            .filter_map(|e| e.ok()?.file_name().to_str()?.strip_prefix("iter-")?.strip_suffix(".ckpt")?.parse().ok())
            .collect();
        found.sort_unstable_by(|a, b| b.cmp(a));
        found
    }

    /// Writes the checkpoint of `iteration` atomically, then drops all but
    /// the newest `keep`.
    pub(crate) fn save(&self, iteration: u64, state: &State) -> Result<PathBuf, CheckpointError> {
        let path = self.path(iteration);
        // Temporary files of writes a crash interrupted (one writer per job,
        // so none is in progress now).
        for entry in std::fs::read_dir(&self.dir).into_iter().flatten().flatten() {
            if entry.file_name().to_str().is_some_and(|n| n.contains(".tmp.")) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
        irl_core::write_atomically(&path, &state.to_bytes()).map_err(|source| CheckpointError::Io { path: path.clone(), source })?;
        for old in self.iterations().into_iter().skip(self.keep) {
            let _ = std::fs::remove_file(self.path(old));
        }
        Ok(path)
    }

    /// The newest checkpoint that reads back whole, with its iteration;
    /// each unreadable newer one is logged (naming the file and what is
    /// wrong) and set aside as `iter-N.ckpt.corrupt`, out of the retention
    /// count: the resumed run's own checkpoints are the ones kept. One of
    /// another format version is an error: the job cannot resume from any
    /// of its checkpoints then.
    pub(crate) fn load_latest(&self, job_id: &str) -> Result<Option<(u64, State)>, CheckpointError> {
        for iteration in self.iterations() {
            let path = self.path(iteration);
            let read = std::fs::read(&path).map_err(|source| CheckpointError::Io { path: path.clone(), source });
            match read.and_then(|b| State::from_bytes(&b)) {
                Ok(state) => return Ok(Some((iteration, state))),
                Err(CheckpointError::Version { found }) => {
                    return Err(CheckpointError::Payload(format!(
                        "{}: format '{found}', and this server reads '{FORMAT}' only (the job cannot resume from it: resubmit it)",
                        path.display()
                    )));
                }
                Err(reason) => {
                    warn!(job_id, file = %path.display(), %reason, "checkpoint unreadable; set aside, falling back to the previous one");
                    let aside = path.with_extension("ckpt.corrupt");
                    std::fs::rename(&path, &aside).map_err(|source| CheckpointError::Io { path: aside, source })?;
                }
            }
        }
        Ok(None)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample() -> State {
        let mut s = State::new();
        s.put_tensor("a", &Tensor::from_slice(&[1f32, 2.0, 3.0, 4.0]).view([2, 2]));
        s.put("iteration", &7u64);
        s.put("rng", &rand_pcg::Pcg64::new(u128::MAX - 3, 5));
        s.put_bytes("blob", b"abc");
        s
    }

    #[test]
    fn round_trips_tensors_and_values() {
        let back = State::from_bytes(&sample().to_bytes()).unwrap();
        let t = Tensor::zeros([2, 2], (Kind::Float, Device::Cpu));
        back.copy_tensor("a", &t).unwrap();
        assert_eq!(Vec::<f32>::try_from(t.view([-1])).unwrap(), vec![1.0, 2.0, 3.0, 4.0]);
        assert_eq!(back.get::<u64>("iteration").unwrap(), 7);
        assert_eq!(back.bytes("blob").unwrap(), b"abc");
        assert_eq!(back.get::<rand_pcg::Pcg64>("rng").unwrap(), rand_pcg::Pcg64::new(u128::MAX - 3, 5));
        let wrong = Tensor::zeros([4], (Kind::Float, Device::Cpu));
        assert!(back.copy_tensor("a", &wrong).unwrap_err().to_string().contains("shape"));
    }

    #[test]
    fn any_flipped_bit_or_truncation_is_detected() {
        let bytes = sample().to_bytes();
        for i in [0, 9, 13, HEADER, bytes.len() / 2, bytes.len() - 1] {
            let mut bad = bytes.clone();
            bad[i] ^= 0x10;
            assert!(State::from_bytes(&bad).is_err(), "flip at {i} not detected");
        }
        assert!(State::from_bytes(&bytes[..bytes.len() - 1]).err().unwrap().to_string().contains("truncated"));
    }

    #[test]
    fn a_checkpoint_of_another_format_version_is_refused_naming_it() {
        // What irl 0.1 wrote: the same framing, format irl-checkpoint/1.
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), "irl-checkpoint/1".to_string());
        meta.insert("state".to_string(), "{}".to_string());
        let payload = safetensors_io::encode(&[("t/a", vec![1], Array::F32(&[1.0]))], meta).unwrap();
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        bytes.extend_from_slice(&crc32fast::hash(&payload).to_le_bytes());
        bytes.extend_from_slice(&payload);
        assert!(matches!(State::from_bytes(&bytes), Err(CheckpointError::Version { ref found }) if found == "irl-checkpoint/1"));
        let dir = std::env::temp_dir().join(format!("irl-ckpt-version-{}", std::process::id()));
        let store = Checkpoints::new(&dir, 2);
        store.save(3, &sample()).unwrap();
        std::fs::write(store.path(5), &bytes).unwrap();
        let message = store.load_latest("job").err().expect("refused, not skipped").to_string();
        assert!(message.contains("iter-000005.ckpt") && message.contains("irl-checkpoint/1") && message.contains("resubmit"), "{message}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn keeps_the_newest_and_falls_back_past_a_corrupt_one() {
        let dir = std::env::temp_dir().join(format!("irl-ckpt-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Checkpoints::new(&dir, 2);
        for it in [5, 10, 15] {
            let mut s = sample();
            s.put("iteration", &it);
            store.save(it, &s).unwrap();
        }
        assert_eq!(store.iterations(), vec![15, 10]);
        std::fs::write(store.path(15), b"IRLCKPT1 garbage").unwrap();
        let (it, state) = store.load_latest("job").unwrap().unwrap();
        assert_eq!((it, state.get::<u64>("iteration").unwrap()), (10, 10));
        // The corrupt one is set aside: the resumed run's checkpoints 11
        // and 12 are the two kept, not 15 and 12.
        assert!(dir.join("checkpoints/iter-000015.ckpt.corrupt").exists());
        for it in [11, 12] {
            store.save(it, &sample()).unwrap();
        }
        assert_eq!(store.iterations(), vec![12, 11]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
