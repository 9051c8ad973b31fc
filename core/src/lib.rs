//! irl-core: the pieces shared by the learner server, the rollout workers and
//! the CLI. Nothing here knows about gRPC or tokio.
//!
//! - [`space`]: observation and action spaces.
//! - [`env`]: the gymnasium-style [`env::Env`] trait and the TimeLimit wrapper.
//! - [`envs`]: native environments and the registry that builds them by id.
//! - [`rollout`]: stepping many environments with one policy into segments.
//! - [`trajectory`]: segments of experience: what a rollout yields and a demo file holds.
//! - [`demos`]: the demonstration file format (safetensors).
//! - [`dynamics`]: fitted dynamics ensembles, stepped in plain Rust by learned environments.
//! - [`logs`]: logged product data (CSV, JSON Lines, Parquet) read by a schema.
//! - [`arch`]: activations and the policy architecture (no tch).
//! - [`nets`]: policy, value and discriminator networks (tch, the `torch`
//!   feature) and weight transfer.
//! - [`device`]: the learner's device (`auto`, `cpu`, `cuda:N`) and loading
//!   libtorch's CUDA half when asked for.
//! - [`onnx`]: a policy file as an ONNX graph (no tch).
//! - [`seed`]: the named random streams of a job; [`stats`]: mean, spread, correlation.

#![warn(missing_docs)]

pub mod arch;
pub mod demos;
pub mod device;
pub mod dynamics;
pub mod env;
pub mod envs;
pub mod epic;
pub mod logs;
#[cfg(feature = "torch")]
pub mod nets;
pub mod np_random;
pub mod onnx;
pub mod packing;
pub mod rollout;
pub mod safetensors_io;
pub mod seed;
pub mod space;
pub mod stats;
pub mod trajectory;

pub use env::{Env, EnvError, StepOutcome};
pub use space::Space;
pub use trajectory::Segment;

/// This machine's (or container's) host name, if it has one.
pub fn host_name() -> Option<String> {
    let name = std::fs::read_to_string("/etc/hostname").ok()?.trim().to_string();
    (!name.is_empty()).then_some(name)
}

/// Writes `bytes` to `path` through a temporary file in the same directory,
/// fsync, rename and fsync of the directory: readers see the old file or the
/// new one, never half, and after a crash the new one is there or the old.
pub fn write_atomically(path: &std::path::Path, bytes: &[u8]) -> std::io::Result<()> {
    use std::io::Write;
    use std::sync::atomic::{AtomicU64, Ordering};
    // Distinct per write, so two threads writing the same path never share one.
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let dir = path.parent().filter(|d| !d.as_os_str().is_empty());
    if let Some(dir) = dir {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = path.with_extension(format!("tmp.{}.{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed)));
    let written = std::fs::File::create(&tmp).and_then(|mut file| {
        file.write_all(bytes)?;
        file.sync_all()
    });
    // A full disk must not also fill up with half-written temporary files.
    if let Err(e) = written.and_then(|()| std::fs::rename(&tmp, path)) {
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    // The rename itself is durable only once the directory is synced.
    if let Ok(dir) = std::fs::File::open(dir.unwrap_or(std::path::Path::new("."))) {
        let _ = dir.sync_all();
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #[test]
    fn a_failed_atomic_write_leaves_no_temporary_file() {
        let dir = std::env::temp_dir().join(format!("irl-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        // The target is a non-empty directory: the rename fails after the
        // temporary file was written.
        std::fs::create_dir_all(dir.join("target/inside")).unwrap();
        assert!(super::write_atomically(&dir.join("target"), b"bytes").is_err());
        let left: Vec<_> = std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name()).collect();
        assert_eq!(left, vec![std::ffi::OsString::from("target")]);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
