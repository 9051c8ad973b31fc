//! What the server knows about a job, in its own types: the record the job
//! manager keeps and the store persists, and the progress the training loop
//! reports and checkpoints. The wire messages (irl_proto) are made from
//! these at the gRPC edge only, so a change to the protocol never changes a
//! store or a checkpoint.

use irl_proto::v1 as pb;
use serde::{Deserialize, Serialize};

/// A job's lifecycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub(crate) enum JobState {
    Queued,
    Running,
    Succeeded,
    Failed,
    Cancelled,
}

impl JobState {
    pub(crate) fn is_final(self) -> bool {
        matches!(self, Self::Succeeded | Self::Failed | Self::Cancelled)
    }

    /// The protobuf enum's number, which is also what the store keeps.
    pub(crate) fn to_wire(self) -> i32 {
        (match self {
            Self::Queued => pb::JobState::Queued,
            Self::Running => pb::JobState::Running,
            Self::Succeeded => pb::JobState::Succeeded,
            Self::Failed => pb::JobState::Failed,
            Self::Cancelled => pb::JobState::Cancelled,
        }) as i32
    }

    pub(crate) fn from_wire(state: i32) -> Option<Self> {
        Some(match pb::JobState::try_from(state).ok()? {
            pb::JobState::Queued => Self::Queued,
            pb::JobState::Running => Self::Running,
            pb::JobState::Succeeded => Self::Succeeded,
            pb::JobState::Failed => Self::Failed,
            pb::JobState::Cancelled => Self::Cancelled,
            pb::JobState::Unspecified => return None,
        })
    }
}

/// Where a job is: iterations, env steps, its latest evaluation and losses.
/// Serialized (as JSON) in the store and in checkpoints under these names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub(crate) struct JobProgress {
    pub(crate) iteration: u64,
    pub(crate) max_iterations: u64,
    /// Environment steps of training rollouts (evaluation excluded).
    pub(crate) env_steps: u64,
    pub(crate) max_env_steps: u64,
    /// False until the first evaluation.
    pub(crate) has_eval: bool,
    pub(crate) eval_return_mean: f64,
    pub(crate) eval_return_std: f64,
    /// (eval_return_mean - random_return) / (expert_return - random_return).
    pub(crate) normalized_return: f64,
    pub(crate) expert_return: f64,
    pub(crate) random_return: f64,
    /// The learned reward's loss and accuracy at its last update (0 for RL).
    pub(crate) reward_loss: f64,
    pub(crate) reward_accuracy: f64,
    pub(crate) policy_loss: f64,
    pub(crate) value_loss: f64,
    pub(crate) entropy: f64,
    /// Seconds since training started, and the part not spent evaluating.
    pub(crate) wall_seconds: f64,
    pub(crate) train_seconds: f64,
    /// When the target was first reached (0 if not yet).
    pub(crate) target_reached_env_steps: u64,
    pub(crate) target_reached_train_seconds: f64,
    /// There is an expert return to normalize by.
    pub(crate) has_normalized_return: bool,
    /// Intervention steps among the expert data the job learns from now.
    pub(crate) intervention_steps: u64,
    /// The evaluation fields hold the final evaluation (summary.json's, of
    /// the policy the job kept), not the last periodic one.
    pub(crate) eval_is_final: bool,
    /// Where the last iteration's time went.
    pub(crate) phases: PhaseSeconds,
}

/// Seconds of one iteration by phase (metrics.csv's `*_seconds` columns,
/// `Progress`'s fields of the same names; docs/ALGORITHMS.md says what each
/// one counts).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub(crate) struct PhaseSeconds {
    pub(crate) collect: f64,
    pub(crate) reward_update: f64,
    pub(crate) policy_update: f64,
    pub(crate) evaluation: f64,
    pub(crate) checkpoint: f64,
    pub(crate) waiting_for_workers: f64,
}

impl JobProgress {
    pub(crate) fn to_wire(self) -> pb::Progress {
        pb::Progress {
            iteration: self.iteration,
            max_iterations: self.max_iterations,
            env_steps: self.env_steps,
            max_env_steps: self.max_env_steps,
            has_eval: self.has_eval,
            eval_return_mean: self.eval_return_mean,
            eval_return_std: self.eval_return_std,
            normalized_return: self.normalized_return,
            expert_return: self.expert_return,
            random_return: self.random_return,
            reward_loss: self.reward_loss,
            reward_accuracy: self.reward_accuracy,
            policy_loss: self.policy_loss,
            value_loss: self.value_loss,
            entropy: self.entropy,
            wall_seconds: self.wall_seconds,
            train_seconds: self.train_seconds,
            target_reached_env_steps: self.target_reached_env_steps,
            target_reached_train_seconds: self.target_reached_train_seconds,
            has_normalized_return: self.has_normalized_return,
            intervention_steps: self.intervention_steps,
            collect_seconds: self.phases.collect,
            reward_update_seconds: self.phases.reward_update,
            policy_update_seconds: self.phases.policy_update,
            evaluation_seconds: self.phases.evaluation,
            checkpoint_seconds: self.phases.checkpoint,
            waiting_for_workers_seconds: self.phases.waiting_for_workers,
            eval_is_final: self.eval_is_final,
        }
    }

    /// The progress with the job's final evaluation, from its summary.json,
    /// in place of the last periodic one: what every view shows once the
    /// job has one. A summary without one (a dynamics fit's) changes nothing.
    pub(crate) fn with_final_evaluation(mut self, summary: &serde_json::Value) -> Self {
        let Some(mean) = summary["final_return_mean"].as_f64() else { return self };
        self.has_eval = true;
        self.eval_is_final = true;
        self.eval_return_mean = mean;
        self.eval_return_std = summary["final_return_std"].as_f64().unwrap_or(0.0);
        if let Some(normalized) = summary["final_normalized_return"].as_f64() {
            self.normalized_return = normalized;
            self.has_normalized_return = true;
        }
        self
    }
}

/// A job as the job manager keeps it and the store persists it.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct JobRecord {
    pub(crate) job_id: String,
    pub(crate) name: String,
    pub(crate) algo: String,
    pub(crate) env_id: String,
    pub(crate) state: JobState,
    /// Why the job failed; empty otherwise.
    pub(crate) error: String,
    /// The job file with every default filled in.
    pub(crate) spec_toml: String,
    pub(crate) progress: JobProgress,
    pub(crate) created_unix_ms: i64,
}

impl JobRecord {
    /// summary.json of a job that ended without writing one (cancelled, or
    /// failed): what is known of it, its last periodic evaluation named as
    /// such (it is not a final evaluation on unseen seeds).
    pub(crate) fn ended_summary(&self) -> serde_json::Value {
        let p = &self.progress;
        let mut summary = serde_json::json!({
            "job_id": self.job_id, "algo": self.algo, "env_id": self.env_id, "state": self.state,
            "iterations": p.iteration, "env_steps": p.env_steps, "wall_seconds": p.wall_seconds, "train_seconds": p.train_seconds,
        });
        if !self.error.is_empty() {
            summary["error"] = self.error.clone().into();
        }
        if p.has_eval {
            summary["last_eval_return_mean"] = p.eval_return_mean.into();
            summary["last_eval_return_std"] = p.eval_return_std.into();
            summary["random_return"] = p.random_return.into();
        }
        if p.has_eval && p.has_normalized_return {
            summary["last_eval_normalized_return"] = p.normalized_return.into();
            summary["expert_return"] = p.expert_return.into();
        }
        summary
    }

    pub(crate) fn to_wire(&self) -> pb::JobInfo {
        pb::JobInfo {
            job_id: self.job_id.clone(),
            name: self.name.clone(),
            algo: self.algo.clone(),
            env_id: self.env_id.clone(),
            state: self.state.to_wire(),
            error: self.error.clone(),
            spec_toml: self.spec_toml.clone(),
            progress: Some(self.progress.to_wire()),
            created_unix_ms: self.created_unix_ms,
            waiting_for: String::new(),
            workers: 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn states_keep_their_wire_numbers() {
        for state in [JobState::Queued, JobState::Running, JobState::Succeeded, JobState::Failed, JobState::Cancelled] {
            assert_eq!(JobState::from_wire(state.to_wire()), Some(state));
        }
        assert_eq!(JobState::Succeeded.to_wire(), 3, "the store holds these numbers");
        assert_eq!(JobState::from_wire(0), None);
    }

    #[test]
    fn progress_reads_what_earlier_servers_stored() {
        // A store row written by irl 0.1 (pb::Progress's serde form).
        let old = r#"{"iteration":12,"max_iterations":150,"env_steps":24576,"has_eval":true,"eval_return_mean":487.5}"#;
        let p: JobProgress = serde_json::from_str(old).unwrap();
        assert_eq!((p.iteration, p.env_steps, p.has_eval, p.eval_return_mean), (12, 24576, true, 487.5));
        assert_eq!(p.to_wire().max_iterations, 150);
    }

    #[test]
    fn the_final_evaluation_replaces_the_last_periodic_one_and_says_so() {
        let periodic = JobProgress {
            has_eval: true,
            eval_return_mean: -0.5,
            normalized_return: -0.001,
            has_normalized_return: true,
            ..Default::default()
        };
        let summary = serde_json::json!({"final_return_mean": 450.0, "final_return_std": 3.0, "final_normalized_return": 0.882});
        let last = periodic.with_final_evaluation(&summary);
        assert!(last.eval_is_final && last.to_wire().eval_is_final);
        assert_eq!((last.eval_return_mean, last.eval_return_std, last.normalized_return), (450.0, 3.0, 0.882));
        // BC has no periodic evaluation; its final one shows all the same.
        let bc =
            JobProgress::default().with_final_evaluation(&serde_json::json!({"final_return_mean": 500.0, "final_normalized_return": null}));
        assert!(bc.has_eval && bc.eval_is_final && !bc.has_normalized_return);
        // A dynamics fit's summary has no evaluation: nothing changes.
        assert_eq!(periodic.with_final_evaluation(&serde_json::json!({"held_out_mse": 0.1})), periodic);
    }

    #[test]
    fn an_ended_jobs_summary_says_its_state_and_its_last_evaluation_as_such() {
        let record = JobRecord {
            job_id: "job-000004".into(),
            name: "n".into(),
            algo: "sqil".into(),
            env_id: "CartPole-v1".into(),
            state: JobState::Cancelled,
            error: String::new(),
            spec_toml: String::new(),
            progress: JobProgress { iteration: 7, has_eval: true, eval_return_mean: 120.0, ..Default::default() },
            created_unix_ms: 0,
        };
        let summary = record.ended_summary();
        assert_eq!(summary["state"], "cancelled");
        assert_eq!(summary["iterations"], 7);
        assert_eq!(summary["last_eval_return_mean"], 120.0);
        assert!(summary.get("final_return_mean").is_none() && summary.get("error").is_none(), "{summary}");
    }
}
