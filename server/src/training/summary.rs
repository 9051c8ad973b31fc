//! summary.json: a job's final figures, and how the learned reward compares
//! with the true one (Pearson correlation; EPIC distance where the true
//! reward is a function of (s, a)).

use std::collections::BTreeMap;

use irl_core::{Env, Space};
use irl_jobfile::PolicySpec;
use serde::Serialize;

use irl_core::nets::LearnedReward;

use crate::algo::RewardLearner;
use crate::algo::batch::{Batch, to_vec};
use irl_core::epic::{Rows, Transitions};

/// The job's final figures, written to summary.json.
#[derive(Clone, Debug, Default, Serialize)]
pub(crate) struct Summary {
    pub(crate) job_id: String,
    pub(crate) algo: String,
    pub(crate) env_id: String,
    /// Where the networks trained (`cpu`, `cuda:0`): the job's
    /// `[learner] device`, or the server's `--device`, resolved. Empty for
    /// the jobs that always run on the CPU (maxent, dynamics).
    #[serde(skip_serializing_if = "String::is_empty")]
    pub(crate) device: String,
    pub(crate) iterations: u64,
    pub(crate) env_steps: u64,
    pub(crate) wall_seconds: f64,
    pub(crate) train_seconds: f64,
    pub(crate) expert_return: Option<f64>,
    pub(crate) random_return: f64,
    pub(crate) final_return_mean: f64,
    pub(crate) final_return_std: f64,
    pub(crate) final_normalized_return: Option<f64>,
    /// When an evaluation first met the job's stopping target
    /// (`train.stop_at_return` or `train.stop_at_normalized_return`);
    /// None for a job that sets no target or never met it.
    pub(crate) target_reached_env_steps: Option<u64>,
    pub(crate) target_reached_train_seconds: Option<f64>,
    /// With `train.keep_best`: the iteration whose policy was kept.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) kept_best_iteration: Option<u64>,
    /// `[reward] from`: the job whose learned reward this `rl` job trained
    /// on (the correlation and EPIC below are then that reward's, measured
    /// in this job's environment).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) reward_from: Option<String>,
    /// Pearson correlation of the learned reward with the true one, where
    /// it is measured.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) learned_reward_correlation: Option<f64>,
    /// EPIC distance (0 = the same reward up to shaping and scale, 1 =
    /// opposite) of the learned reward to the true one, where the
    /// environment's reward is a function of (s, a).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) epic_distance: Option<f64>,
    /// Why a job with a learned reward has no EPIC distance.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) epic_not_measured: Option<String>,
    /// Training trajectories accepted, and the tasks requeued because a
    /// worker went away.
    pub(crate) trajectories_accepted: u64,
    pub(crate) tasks_reassigned: u64,
    /// The iterations of the checkpoints the job resumed from after server
    /// restarts, in order (empty if it ran uninterrupted).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub(crate) resumed_from_iterations: Vec<u64>,
    /// Off-policy jobs: transitions in the replay log at the end, and what
    /// it held when this server opened it (a resumed job's, from disk).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) replay_transitions: Option<u64>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub(crate) replay_recovered_transitions: Option<u64>,
    /// The environment's per-episode metrics (uav-landing: success rate and
    /// touchdown error), averaged over the final evaluation's episodes, and
    /// over the demonstrations'.
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub(crate) final_episode_metrics: BTreeMap<String, f64>,
    #[serde(skip_serializing_if = "BTreeMap::is_empty")]
    pub(crate) expert_episode_metrics: BTreeMap<String, f64>,
}

/// How the learned reward compares with the true one.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct RewardComparison {
    pub(crate) correlation: Option<f64>,
    pub(crate) epic: Epic,
}

/// The EPIC distance, or why it was not measured.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) enum Epic {
    /// The job learned no reward.
    #[default]
    NoReward,
    Distance(f64),
    NotMeasured(String),
}

/// A learned reward as the summary compares it with the true one.
pub(crate) trait RewardView {
    /// The learned reward of each transition of `batch`.
    fn learned_reward(&self, batch: &Batch) -> Vec<f32>;
    /// The (s, a) reward EPIC compares, equal to the learned one up to
    /// shaping; `batch`'s next states are not set.
    fn epic_reward(&self, batch: &Batch) -> Vec<f32> {
        self.learned_reward(batch)
    }
}

/// An on-policy job's reward learner, compared as it is.
pub(crate) struct Learner<'a>(pub(crate) &'a dyn RewardLearner);

impl RewardView for Learner<'_> {
    fn learned_reward(&self, batch: &Batch) -> Vec<f32> {
        self.0.learned_reward(batch)
    }
}

/// A reward read back from the reward.safetensors a job wrote (the
/// off-policy jobs': DAC's, IQ-Learn's).
pub(crate) struct ExportedReward(pub(crate) LearnedReward);

impl RewardView for ExportedReward {
    fn learned_reward(&self, b: &Batch) -> Vec<f32> {
        to_vec(&self.0.transition_reward(&b.obs, &b.actions, &b.next_obs, &b.dones))
    }

    fn epic_reward(&self, b: &Batch) -> Vec<f32> {
        to_vec(&self.0.epic_reward(&b.obs, &b.actions))
    }
}

/// Correlation and EPIC distance of the learned reward with the true one on
/// `held_out`, transitions no update saw.
pub(crate) fn compare_rewards(
    spec: &PolicySpec,
    seed: u64,
    learner: &dyn RewardView,
    held_out: &Batch,
    action_space: &Space,
) -> Result<RewardComparison, irl_jobfile::SpecError> {
    let learned: Vec<f64> = learner.learned_reward(held_out).into_iter().map(f64::from).collect();
    let truth: Vec<f64> = held_out.env_rewards.iter().map(|r| *r as f64).collect();
    let correlation = Some(irl_core::stats::pearson(&learned, &truth)).filter(|c| c.is_finite());
    // The true reward is the evaluation environment's (the held-out
    // transitions were sampled there); a learned or external one has none
    // on the server.
    let truth_env = spec.eval_env();
    let not_measured = if truth_env.is_learned() {
        Some(format!("{} is a learned model: it has no true reward function", truth_env.id))
    } else if let Some(name) = truth_env.external_name() {
        Some(format!("{name} is an external simulator: its true reward is only known to its workers, as the returns they report"))
    } else if held_out.is_empty() {
        Some("the final evaluation held no transitions".to_string())
    } else {
        None
    };
    if let Some(why) = not_measured {
        return Ok(RewardComparison { correlation, epic: Epic::NotMeasured(why) });
    }
    let env = truth_env.make("eval.env", None)?;
    let epic = match epic_against_truth(env.as_ref(), learner, held_out, action_space, spec.discount(), seed) {
        Some(distance) => Epic::Distance(distance),
        None => Epic::NotMeasured(format!("{}'s reward is not a function of (state, action) alone", truth_env.id)),
    };
    Ok(RewardComparison { correlation, epic })
}

/// EPIC distance of the learned reward to `env`'s true reward on `all`'s
/// transitions ([`irl_core::epic::against_truth`]). None where the true
/// reward is not a function of (s, a).
fn epic_against_truth(env: &dyn Env, learner: &dyn RewardView, all: &Batch, action_space: &Space, gamma: f64, seed: u64) -> Option<f64> {
    let obs_dim = env.observation_space().flat_dim();
    env.reward_function(&vec![0f32; obs_dim], &vec![0f32; action_space.flat_dim()])?;
    let (obs, actions, next_obs, dones) = (to_vec(&all.obs), to_vec(&all.actions), to_vec(&all.next_obs), to_vec(&all.dones));
    let transitions = Transitions { obs: &obs, actions: &actions, next_obs: &next_obs, dones: &dones, obs_dim };
    let mut learned = |r: &Rows| {
        let batch = Batch::from_rows(&r.obs, &r.actions, obs_dim, action_space, all.obs.device());
        learner.epic_reward(&batch).into_iter().map(f64::from).collect()
    };
    let truth = |o: &[f32], a: &[f32]| env.reward_function(o, a).unwrap_or(0.0);
    irl_core::epic::against_truth(&transitions, action_space, &mut learned, &truth, gamma, seed)
}
