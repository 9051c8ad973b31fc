//! `[maxent]`: MaxEnt IRL with known dynamics (Ziebart et al. 2008), solved
//! exactly on a tabular MDP; the algorithm is server/src/algo/maxent.rs.

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// MaxEnt IRL hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MaxEntConfig {
    /// Demonstrations sampled from the soft-optimal expert.
    pub demo_episodes: usize,
    /// Gradient-ascent steps on θ.
    pub iterations: usize,
    /// Step size of the gradient ascent on θ, the reward of each state (default
    /// 0.1).
    pub learning_rate: f64,
    /// L2 penalty on θ.
    pub l2: f64,
    /// Discount inside the horizon (1: undiscounted, as in Ziebart et al.).
    pub gamma: f64,
}

impl Default for MaxEntConfig {
    fn default() -> Self {
        Self { demo_episodes: 1000, iterations: 300, learning_rate: 0.1, l2: 1e-3, gamma: 1.0 }
    }
}

impl MaxEntConfig {
    /// Checks the ranges: `demo_episodes` and `iterations` from 1 to 1,000,000,
    /// `learning_rate` positive, `l2` non-negative, `gamma` in [0, 1]. The
    /// error names the first field out of range (`maxent.gamma`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("maxent");
        t.at_least_one(&[("demo_episodes", self.demo_episodes as u64), ("iterations", self.iterations as u64)])?;
        t.at_most(&[("demo_episodes", self.demo_episodes as u64, 1_000_000), ("iterations", self.iterations as u64, 1_000_000)])?;
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.non_negative(&[("l2", self.l2)])?;
        t.unit_interval(&[("gamma", self.gamma)])
    }
}
