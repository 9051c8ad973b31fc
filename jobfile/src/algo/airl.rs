//! `[airl]`: adversarial inverse reinforcement learning (Fu, Luo & Levine
//! 2018); the algorithm is server/src/algo/airl.rs.

use irl_core::arch::Activation;
use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// AIRL hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AirlConfig {
    /// Adam step size of g and h.
    pub learning_rate: f64,
    /// Discriminator gradient steps per iteration.
    pub updates_per_iteration: usize,
    /// Expert transitions and policy transitions per step (each).
    pub batch_size: usize,
    /// The reward g depends on the state only (else on state and action):
    /// the paper's form for rewards that transfer across dynamics.
    pub state_only: bool,
    /// γ of the shaping term γ h(s') - h(s). It must be the policy
    /// optimizer's (the shaping cancels only then), so it defaults to that
    /// and a different value is refused.
    pub gamma: Option<f64>,
    /// Hidden-layer widths of the reward network g (default [64, 64]).
    pub reward_hidden: Vec<usize>,
    /// Hidden-layer widths of the shaping term's potential h (default
    /// [64, 64]).
    pub potential_hidden: Vec<usize>,
    /// Activation of the hidden layers of g and h (default relu).
    pub activation: Activation,
    /// L2 penalty on g and h (Adam weight decay).
    pub weight_decay: f64,
    /// A terminal step leads to an absorbing state s_a whose reward g(s_a)
    /// is learned like any other (Kostrikov et al. 2019; as `[gcl]` and DAC
    /// do): its steps join the demo and policy sets as often as their
    /// episodes terminate, and a terminal step's reward adds the value of
    /// staying there, γ / (1 - γ) g(s_a) with `absorbing_gamma`. Without it
    /// an end is worth 0 whatever the demos did, and a g that is negative on
    /// their steps pays a policy trained on it afresh to end early
    /// (docs/RESULTS.md, "Reward transfer"). Off by default.
    pub absorbing: bool,
    /// γ of the absorbing state's value (weight γ / (1 - γ): 99 steps at
    /// 0.99), in [0, 1). Not the optimizer's 0.999 by default, for
    /// `[gcl] gamma`'s reason: one learned number that weighs 999 steps
    /// swamps the rest of the reward.
    pub absorbing_gamma: f64,
}

impl Default for AirlConfig {
    fn default() -> Self {
        Self {
            learning_rate: 3e-4,
            updates_per_iteration: 4,
            batch_size: 256,
            state_only: false,
            gamma: None,
            reward_hidden: vec![64, 64],
            potential_hidden: vec![64, 64],
            activation: Activation::Relu,
            weight_decay: 0.0,
            absorbing: false,
            absorbing_gamma: 0.99,
        }
    }
}

impl AirlConfig {
    /// Checks the ranges: `learning_rate` positive, `batch_size` from 1 to
    /// 1,000,000, `updates_per_iteration` at most 100,000, `gamma` in [0, 1] if
    /// set, the widths of g and h, `absorbing_gamma` in [0, 1),
    /// `weight_decay` non-negative. That `gamma` is
    /// the optimizer's is checked with the optimizer's table, by
    /// [`crate::PolicySpec::validate`].
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("airl");
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.at_least_one(&[("batch_size", self.batch_size as u64)])?;
        t.at_most(&[
            ("batch_size", self.batch_size as u64, 1_000_000),
            ("updates_per_iteration", self.updates_per_iteration as u64, 100_000),
        ])?;
        if let Some(gamma) = self.gamma {
            t.unit_interval(&[("gamma", gamma)])?;
        }
        t.widths(&[("reward_hidden", &self.reward_hidden), ("potential_hidden", &self.potential_hidden)])?;
        if !(0.0..1.0).contains(&self.absorbing_gamma) {
            return Err(t.error("absorbing_gamma", format!("must be in [0, 1), got {}", self.absorbing_gamma)));
        }
        t.non_negative(&[("weight_decay", self.weight_decay)])
    }

    /// The shaping γ: the optimizer's unless set (and then checked to be it).
    pub fn discount(&self, optimizer_gamma: f64) -> f64 {
        self.gamma.unwrap_or(optimizer_gamma)
    }
}
