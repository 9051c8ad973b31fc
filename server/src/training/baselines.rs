//! The random policy's score, kept server-wide per (environment, episodes,
//! seed): the 0 of every normalized return, which each job used to measure
//! again (100 episodes by default: seconds on CartPole, minutes on a slow
//! simulator), though jobs of the same environment and seed get the same
//! episodes.
//!
//! A file a key, `<data dir>/baselines/<sha256>.json`, the key hashing the
//! evaluation environment's whole `[env]` table (id, options, an external
//! one's declaration), the episode count and the seed. A learned
//! environment is never cached (its id names a path whose model may
//! change). A file that cannot be read or parsed is measured again and
//! written over; a write that fails is logged and costs nothing else.

use std::path::{Path, PathBuf};

use irl_jobfile::EnvSpec;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tracing::warn;

/// Where the server keeps its random-policy scores (None: no cache, as in
/// the training loop's unit tests).
#[derive(Clone, Debug)]
pub(crate) struct Baselines {
    dir: PathBuf,
}

/// One cached score, with what it was measured on (for a person reading
/// the file; the key alone decides a hit).
#[derive(Debug, Serialize, Deserialize)]
struct Entry {
    env_id: String,
    episodes: u32,
    seed: u64,
    random_return: f64,
}

impl Baselines {
    pub(crate) fn new(dir: PathBuf) -> Self {
        Self { dir }
    }

    /// The file of this baseline; None for an environment that is not cached.
    fn path(&self, env: &EnvSpec, episodes: u32, seed: u64) -> Option<PathBuf> {
        if env.model_path().is_some() {
            return None;
        }
        let key = serde_json::json!({ "env": env, "episodes": episodes, "seed": seed });
        let digest = Sha256::digest(key.to_string().as_bytes());
        let hex: String = digest.iter().map(|b| format!("{b:02x}")).collect();
        Some(self.dir.join(format!("{hex}.json")))
    }

    /// The random policy's mean return, if it was measured before.
    pub(crate) fn get(&self, env: &EnvSpec, episodes: u32, seed: u64) -> Option<f64> {
        let bytes = std::fs::read(self.path(env, episodes, seed)?).ok()?;
        let entry: Entry = serde_json::from_slice(&bytes).ok()?;
        entry.random_return.is_finite().then_some(entry.random_return)
    }

    /// Keeps a measured mean return for the jobs after this one.
    pub(crate) fn put(&self, env: &EnvSpec, episodes: u32, seed: u64, random_return: f64) {
        let Some(path) = self.path(env, episodes, seed) else { return };
        let entry = Entry { env_id: env.id.clone(), episodes, seed, random_return };
        let text = serde_json::to_string_pretty(&entry).expect("an entry serializes");
        if let Err(e) = write(&path, text.as_bytes()) {
            warn!(path = %path.display(), error = %e, "cannot keep the random policy's score");
        }
    }
}

fn write(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir)?;
    }
    irl_core::write_atomically(path, bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(toml: &str) -> EnvSpec {
        toml::from_str(toml).expect("an [env] table")
    }

    #[test]
    fn a_score_is_found_again_only_for_the_same_env_options_episodes_and_seed() {
        let dir = std::env::temp_dir().join(format!("irl-baselines-{}", std::process::id()));
        let cache = Baselines::new(dir.clone());
        let cartpole = env("id = \"CartPole-v1\"");
        assert_eq!(cache.get(&cartpole, 100, 7), None);
        cache.put(&cartpole, 100, 7, 22.5);
        assert_eq!(cache.get(&cartpole, 100, 7), Some(22.5));
        assert_eq!(cache.get(&cartpole, 100, 8), None, "another seed");
        assert_eq!(cache.get(&cartpole, 50, 7), None, "other episodes");
        assert_eq!(cache.get(&env("id = \"CartPole-v1\"\nmax_episode_steps = 200"), 100, 7), None, "other options");
        let learned = env("id = \"learned:model.safetensors\"");
        cache.put(&learned, 100, 7, 1.0);
        assert_eq!(cache.get(&learned, 100, 7), None, "a learned environment is never cached");
        // A damaged file is a miss, and is written over.
        let path = cache.path(&cartpole, 100, 7).unwrap();
        std::fs::write(&path, b"{not json").unwrap();
        assert_eq!(cache.get(&cartpole, 100, 7), None);
        cache.put(&cartpole, 100, 7, 23.0);
        assert_eq!(cache.get(&cartpole, 100, 7), Some(23.0));
        std::fs::remove_dir_all(dir).unwrap();
    }
}
