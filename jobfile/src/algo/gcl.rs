//! `[gcl]`: guided cost learning (Finn, Levine & Abbeel 2016); the algorithm
//! is server/src/algo/gcl.rs.

use irl_core::arch::Activation;
use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// How samples are weighted in the importance-sampled estimate of log Z.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ImportanceWeights {
    /// One weight per whole trajectory, as in the paper (needs
    /// `rollout.episodes_per_env`).
    Trajectory,
    /// One weight per (s, a) step, with q = ½ π(a|s) + ½ π_demo(a|s).
    PerStep,
}

/// How the cost is fitted to the sample set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CostLoss {
    /// The paper's importance-sampled negative log-likelihood of the demos.
    ImportanceSampling,
    /// GAN-GCL (Finn, Christiano, Abbeel & Levine 2016): the same model as a
    /// discriminator D = exp(-c) / (exp(-c) + q), fitted by cross-entropy
    /// with demos labelled 1 and policy samples 0. Its optimum is the same
    /// cost with the partition function learned into it; the cross-entropy
    /// is bounded, so no single sample's weight dominates a step.
    Discriminator,
}

/// GCL hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GclConfig {
    /// Adam step size of the cost network.
    pub learning_rate: f64,
    /// Cost gradient steps per iteration.
    pub updates_per_iteration: usize,
    /// Per-step weights: demo steps and sample steps per cost step (each).
    /// Trajectory weights: demo and sample trajectories per cost step (each).
    pub batch_size: usize,
    /// How samples are weighted in the estimate of log Z (default `per_step`;
    /// `trajectory` needs `rollout.episodes_per_env`).
    pub importance: ImportanceWeights,
    /// How the cost is fitted (default `importance_sampling`; `discriminator`
    /// is GAN-GCL).
    pub loss: CostLoss,
    /// Hidden-layer widths of the cost network c(s, a) (default [64, 64]).
    pub hidden: Vec<usize>,
    /// Activation of the cost network's hidden layers (default relu).
    pub activation: Activation,
    /// L2 penalty on the cost network (Adam weight decay): without it the
    /// cost runs away on the states the policy has not visited yet.
    pub weight_decay: f64,
    /// Weight of the monotonic regularizer.
    pub monotonic_coef: f64,
    /// Weight of the local-constant-rate regularizer.
    pub lcr_coef: f64,
    /// Cloning steps (as `[bc] gradient_steps`) for the demonstrations'
    /// density model π_demo.
    pub demo_density_steps: usize,
    /// γ of the absorbing state's cost, which the terminal step carries as
    /// c_abs γ / (1 - γ). Not necessarily the optimizer's: a terminal step
    /// that weighs 999 steps lets an error in the one c_abs shared by
    /// landings and crashes swamp the approach (docs/RESULTS.md, "Defaults
    /// and why").
    pub gamma: f64,
    /// α of the policy's reward -c(s, a) - α log π(a|s): the paper's policy
    /// step minimizes E_q[c] - H(q), a maximum-entropy objective; without
    /// the entropy term the policy can collapse onto the cost's minimum.
    pub entropy_weight: f64,
}

impl Default for GclConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            updates_per_iteration: 4,
            batch_size: 256,
            importance: ImportanceWeights::PerStep,
            loss: CostLoss::ImportanceSampling,
            hidden: vec![64, 64],
            activation: Activation::Relu,
            weight_decay: 1e-4,
            monotonic_coef: 0.0,
            lcr_coef: 0.0,
            demo_density_steps: 10_000,
            gamma: 0.99,
            entropy_weight: 0.0,
        }
    }
}

impl GclConfig {
    /// Checks the ranges: `learning_rate` positive, `batch_size`,
    /// `updates_per_iteration` and `demo_density_steps` at least 1 and at most
    /// what one server holds, the `hidden` widths, `weight_decay`,
    /// `monotonic_coef`, `lcr_coef` and `entropy_weight` non-negative, `gamma`
    /// in [0, 1). That trajectory weights get whole episodes is checked with
    /// `[rollout]`, by [`crate::PolicySpec::validate`].
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("gcl");
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.at_least_one(&[
            ("batch_size", self.batch_size as u64),
            ("updates_per_iteration", self.updates_per_iteration as u64),
            ("demo_density_steps", self.demo_density_steps as u64),
        ])?;
        t.at_most(&[
            ("batch_size", self.batch_size as u64, 1_000_000),
            ("updates_per_iteration", self.updates_per_iteration as u64, 100_000),
            ("demo_density_steps", self.demo_density_steps as u64, 10_000_000),
        ])?;
        t.widths(&[("hidden", &self.hidden)])?;
        t.non_negative(&[
            ("weight_decay", self.weight_decay),
            ("monotonic_coef", self.monotonic_coef),
            ("lcr_coef", self.lcr_coef),
            ("entropy_weight", self.entropy_weight),
        ])?;
        if !(0.0..1.0).contains(&self.gamma) {
            // The absorbing state's cost is discounted to c γ / (1 - γ).
            return Err(t.error("gamma", format!("must be in [0, 1), got {}", self.gamma)));
        }
        Ok(())
    }
}
