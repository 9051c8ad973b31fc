//! Seeds: every random stream of a job is derived from the job's seed and
//! the stream's name, so two streams never share numbers by accident and a
//! seeded job gives the same result wherever it runs.

/// The random streams of a job. Each derives its seed from the job's seed
/// with [`SeedStream::of`] (more parts, such as the iteration and the task,
/// with [`SeedStream::with`]). The numbers are part of what makes a seeded
/// run repeatable: do not renumber them.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum SeedStream {
    /// The policy optimizer's own draws (minibatch order).
    Optimizer = 1,
    /// The learned reward's draws (its minibatches).
    RewardLearner = 2,
    /// The random policy's episodes, the 0 of the normalized return.
    RandomPolicyEpisodes = 3,
    /// The evaluations during training (the same seeds each time).
    Evaluation = 4,
    /// Training rollouts, with the iteration and the task.
    Rollouts = 5,
    /// The final evaluation, on seeds nothing else used.
    FinalEvaluation = 6,
    /// Behavioural cloning's minibatches.
    Cloning = 7,
    /// EPIC's samples of actions.
    EpicActions = 8,
    /// The client's recording of expert demonstrations.
    DemoRecording = 9,
    /// Initial weights of the policy network.
    PolicyInit = 10,
    /// Initial weights of the value network.
    ValueInit = 11,
    /// Initial weights of the learned reward's networks.
    RewardInit = 12,
    /// A dynamics fit: bootstrap resamples, initial weights, minibatches.
    Dynamics = 13,
}

impl SeedStream {
    /// The stream's seed for a job seeded with `job_seed`.
    pub fn of(self, job_seed: u64) -> u64 {
        mix_seed(&[job_seed, self as u64])
    }

    /// The stream's seed for `job_seed` and further `parts` (iteration, task...).
    pub fn with(self, job_seed: u64, parts: &[u64]) -> u64 {
        let mut all = vec![job_seed, self as u64];
        all.extend_from_slice(parts);
        mix_seed(&all)
    }
}

/// splitmix64 over a tuple: well-spread seeds from (job seed, stream, ...).
pub fn mix_seed(parts: &[u64]) -> u64 {
    let mut z = 0x9E37_79B9_7F4A_7C15u64;
    for p in parts {
        z = z.wrapping_add(*p).wrapping_add(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
    }
    z
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_are_the_mixes_of_their_numbers() {
        // The rollout seeds of the trainers before this module existed.
        assert_eq!(SeedStream::Rollouts.with(3, &[1, 0]), mix_seed(&[3, 5, 1, 0]));
        assert_eq!(SeedStream::Evaluation.of(3), mix_seed(&[3, 4]));
        assert_ne!(SeedStream::Cloning.of(3), SeedStream::DemoRecording.of(3));
        // By hand (Python's integers): two golden-ratio increments, then
        // splitmix64's finalizer.
        assert_eq!(mix_seed(&[0]), 0x6E78_9E6A_A1B9_65F4);
    }
}
