//! What a policy job makes the server and its workers do, bounded before it
//! starts: the environment steps of one iteration and of one evaluation,
//! the size of one trajectory message (an episode is one message), the
//! gradient steps of one policy update, and the size of each network. Each table's own caps bound its fields one by one;
//! these bound their products, which is what the work and the messages are
//! (`num_envs = 4096, episodes_per_env = 10000` passes both caps and means
//! 8e9 steps an iteration).

use irl_core::{Env, Space};

use crate::algo::sac::{MAX_REPLAY_MEMORY_MB, ReplayConfig};
use crate::tables::MAX_STEPS_PER_ITERATION;
use crate::{Optimizer, PolicySpec, Reward, SpecError};

/// Most gradient steps one iteration's policy update may take (PPO's
/// epochs x minibatches; REINFORCE's and TRPO's value fit): each one can
/// be stopped by a cancel, but the job would still do nothing else for
/// hours (`epochs = 10000, minibatch_size = 1` is 20M steps of a 2,048-step
/// batch).
pub const MAX_SGD_STEPS_PER_ITERATION: u64 = 1_000_000;

/// Largest trajectory message a job may imply: one episode (or one
/// segment) of observations, actions, log-probabilities and rewards, as a
/// worker sends it. A quarter of the gRPC limit, so a server can run with a
/// smaller `--max-message-mb` and still take every job that fits it.
pub const MAX_SEGMENT_BYTES: u64 = 64 << 20;

/// Largest network a job may have, in parameters (f32): 64 MB of weights,
/// three times that with Adam's moments. The policy's weights travel to
/// every worker in one message.
pub const MAX_NETWORK_PARAMETERS: u64 = 16_000_000;

/// Bytes one step adds to a trajectory message: observation, action,
/// log-probability and reward, four bytes each (a discrete action is an
/// int64, counted as two).
pub fn bytes_per_step(observation: &Space, action: &Space) -> u64 {
    let action_words = if action.is_discrete() { 2 } else { action.flat_dim() };
    4 * (observation.flat_dim() + action_words + 2) as u64
}

/// The largest trajectory message an episode of `env` makes (an episode
/// is one message at most), with room for its fixed fields.
pub fn episode_message_bytes(env: &dyn Env) -> u64 {
    let episode = env.max_episode_steps().unwrap_or(u32::MAX) as u64;
    let final_observation = 4 * env.observation_space().flat_dim() as u64;
    episode.saturating_mul(bytes_per_step(env.observation_space(), env.action_space())).saturating_add(final_observation + 1024)
}

/// Parameters of an MLP `inputs -> widths... -> outputs` with biases.
pub fn mlp_parameters(inputs: usize, widths: &[usize], outputs: usize) -> u64 {
    let sizes: Vec<u64> = std::iter::once(inputs).chain(widths.iter().copied()).chain(std::iter::once(outputs)).map(|n| n as u64).collect();
    sizes.windows(2).map(|w| w[0].saturating_mul(w[1]).saturating_add(w[1])).fold(0u64, u64::saturating_add)
}

impl PolicySpec {
    /// The bounds above for this job in `env` (the training environment,
    /// built) and its evaluation environment, if another.
    pub fn check_work(&self, env: &dyn Env, eval_env: Option<&dyn Env>) -> Result<(), SpecError> {
        self.check_steps(env, "env")?;
        if let Some(eval) = eval_env {
            self.check_steps(eval, "eval.env")?;
        }
        self.check_sgd_steps(env)?;
        self.check_replay_memory(env)?;
        self.check_networks(env)
    }

    /// `[replay] capacity` transitions of `env` fit in `[replay] memory_mb`.
    fn check_replay_memory(&self, env: &dyn Env) -> Result<(), SpecError> {
        let Some(off) = self.off_policy() else { return Ok(()) };
        let replay = &off.replay;
        let per_transition = ReplayConfig::transition_bytes(env.observation_space(), env.action_space());
        let needed = replay.capacity.saturating_mul(per_transition);
        let limit = replay.memory_mb << 20;
        if needed <= limit {
            return Ok(());
        }
        Err(SpecError::new(
            "replay.capacity",
            format!(
                "{} transitions of {per_transition} bytes ({}) take {} MB, past replay.memory_mb = {}: a capacity of at most {} fits, or raise memory_mb (at most {MAX_REPLAY_MEMORY_MB})",
                replay.capacity,
                env.observation_space().describe(),
                needed.div_ceil(1 << 20),
                replay.memory_mb,
                limit / per_transition
            ),
        ))
    }

    /// epochs x ceil(batch / minibatch) of the policy optimizer, the batch
    /// being an iteration's env steps at most.
    fn check_sgd_steps(&self, env: &dyn Env) -> Result<(), SpecError> {
        let Some(online) = self.online() else { return Ok(()) };
        let (table, epochs, minibatch) = match &online.optimizer {
            Optimizer::Ppo(c) => ("ppo", ("epochs", c.epochs), ("minibatch_size", c.minibatch_size)),
            Optimizer::Reinforce(c) => ("reinforce", ("value_epochs", c.value_epochs), ("value_minibatch_size", c.value_minibatch_size)),
            Optimizer::Trpo(c) => ("trpo", ("value_epochs", c.value_epochs), ("value_minibatch_size", c.value_minibatch_size)),
            Optimizer::A2c(_) => return Ok(()),
        };
        let rollout = &self.rollout;
        let batch = match rollout.episodes_per_env {
            Some(episodes) => {
                (rollout.num_envs as u64 * episodes as u64).saturating_mul(env.max_episode_steps().unwrap_or(u32::MAX) as u64)
            }
            None => rollout.num_envs as u64 * rollout.steps_per_env as u64,
        };
        let steps = (epochs.1 as u64).saturating_mul(batch.div_ceil(minibatch.1.max(1) as u64));
        if steps <= MAX_SGD_STEPS_PER_ITERATION {
            return Ok(());
        }
        Err(SpecError::new(
            format!("{table}.{}", epochs.0),
            format!(
                "{table}.{} = {} passes of minibatches of {table}.{} = {} over up to {batch} steps an iteration are {steps} gradient steps per iteration; at most {MAX_SGD_STEPS_PER_ITERATION}: fewer epochs or larger minibatches",
                epochs.0, epochs.1, minibatch.0, minibatch.1
            ),
        ))
    }

    fn check_steps(&self, env: &dyn Env, table: &str) -> Result<(), SpecError> {
        let episode = env.max_episode_steps().unwrap_or(u32::MAX) as u64;
        let bytes = episode_message_bytes(env);
        if bytes > MAX_SEGMENT_BYTES {
            return Err(SpecError::new(
                format!("{table}.max_episode_steps"),
                format!(
                    "an episode of {episode} steps is a {} MB message; at most {} MB: lower max_episode_steps",
                    bytes >> 20,
                    MAX_SEGMENT_BYTES >> 20
                ),
            ));
        }
        let mut counts = vec![
            ("eval.episodes", self.eval.episodes as u64),
            ("eval.final_episodes", self.eval.final_episodes as u64),
            ("eval.random_episodes", self.eval.random_episodes as u64),
        ];
        if let Some(per_env) = self.rollout.episodes_per_env.filter(|_| self.online().is_some() && table == "env") {
            counts.push(("rollout.episodes_per_env", self.rollout.num_envs as u64 * per_env as u64));
        }
        for (field, episodes) in counts {
            let steps = episodes.saturating_mul(episode);
            if steps > MAX_STEPS_PER_ITERATION {
                return Err(SpecError::new(
                    field,
                    format!(
                        "{episodes} episodes of up to {episode} steps ({table}'s limit) are up to {steps} steps at once; at most {MAX_STEPS_PER_ITERATION}"
                    ),
                ));
            }
        }
        Ok(())
    }

    fn check_networks(&self, env: &dyn Env) -> Result<(), SpecError> {
        let action = env.action_space();
        // With camera frames, each network's MLP reads the encoder's
        // features, and the encoder's weights count towards its size.
        let encoder = self.policy.encoder.for_space(env.observation_space())?;
        let flat = env.observation_space().flat_dim();
        let obs = encoder.as_ref().map_or(flat, |e| e.width(flat));
        let cnn = encoder.as_ref().map_or(0, |e| e.parameters());
        let mlp_parameters = |inputs, widths: &[usize], outputs| cnn.saturating_add(mlp_parameters(inputs, widths, outputs));
        let pairs = obs + action.encoded_dim();
        let mut networks = vec![
            ("policy.hidden", mlp_parameters(obs, &self.policy.hidden, action.encoded_dim())),
            ("policy.value_hidden", mlp_parameters(obs, &self.policy.value_hidden, 1)),
        ];
        match self.online().map(|o| &o.reward) {
            Some(Reward::Gail(gail)) => networks.push(("gail.hidden", mlp_parameters(pairs, &gail.hidden, 1))),
            Some(Reward::Airl(airl)) => {
                networks.push(("airl.reward_hidden", mlp_parameters(pairs, &airl.reward_hidden, 1)));
                networks.push(("airl.potential_hidden", mlp_parameters(obs, &airl.potential_hidden, 1)));
            }
            Some(Reward::Gcl(gcl)) => networks.push(("gcl.hidden", mlp_parameters(pairs, &gcl.hidden, 1))),
            Some(Reward::Env | Reward::Transferred(_)) | None => {}
        }
        if let Some(off) = self.off_policy() {
            networks.push(("sac.critic_hidden", mlp_parameters(pairs, &off.sac.critic_hidden, action.encoded_dim())));
            if let Space::Box { low, high, .. } = action
                && low.iter().chain(high).any(|b| !b.is_finite())
            {
                return Err(SpecError::new(
                    "optimizer",
                    format!("SAC squashes its actions into the action bounds, and {} has infinite ones", self.env.id),
                ));
            }
        }
        for (field, parameters) in networks {
            if parameters > MAX_NETWORK_PARAMETERS {
                return Err(SpecError::new(
                    field,
                    format!("a network of {parameters} parameters; at most {MAX_NETWORK_PARAMETERS} (narrower or fewer layers)"),
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_mlp_counts_weights_and_biases() {
        // 4 -> 3 -> 2: 4*3 + 3 + 3*2 + 2 = 23.
        assert_eq!(mlp_parameters(4, &[3], 2), 23);
        assert_eq!(mlp_parameters(4, &[], 1), 5);
        // Six layers of 4096: about 84M, far past the bound.
        assert!(mlp_parameters(8, &[4096; 6], 4) > 80_000_000);
    }

    #[test]
    fn a_step_counts_four_bytes_a_number() {
        let obs = Space::vector(vec![0.0; 4], vec![1.0; 4]);
        // 4 observation + 2 (discrete action) + log-prob + reward.
        assert_eq!(bytes_per_step(&obs, &Space::Discrete { n: 2 }), 32);
        assert_eq!(bytes_per_step(&obs, &Space::vector(vec![0.0; 3], vec![1.0; 3])), 36);
    }
}
