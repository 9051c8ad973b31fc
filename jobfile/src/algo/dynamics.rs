//! `[dynamics]`: an ensemble of dynamics models fitted on logged data; the
//! algorithm is server/src/algo/dynamics.rs.

use irl_core::arch::Activation;
use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// Dynamics-fitting hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DynamicsConfig {
    /// Members of the ensemble (their spread is the model's uncertainty).
    pub ensemble: usize,
    /// Hidden-layer widths of each member's MLP (default [128, 128]; at least
    /// one layer).
    pub hidden: Vec<usize>,
    /// Activation of the members' hidden layers (default tanh).
    pub activation: Activation,
    /// Previous state changes the model sees besides the state, for logs
    /// whose state is not Markov (a hidden cause shows in how the state
    /// has been moving). 0: the state alone.
    pub history: usize,
    /// Adam step size of the ensemble, in (0, 1) (default 1e-3).
    pub learning_rate: f64,
    /// Transitions per minibatch step, for each member from its own bootstrap
    /// resample (default 256; capped at the number of training transitions).
    pub batch_size: usize,
    /// Passes over the training transitions at most.
    pub epochs: usize,
    /// Stop after this many epochs without a better held-out error, keeping
    /// the best weights.
    pub patience: usize,
    /// Fraction of the logged episodes held out (whole episodes, so that
    /// the held-out error is that of unseen episodes, not unseen steps).
    pub validation_fraction: f64,
    /// Steps of the open-loop rollout error.
    pub rollout_horizon: usize,
    /// Held-out episodes whose logged and predicted states are written to
    /// dynamics_rollouts.csv (`irl plot dynamics` draws them).
    pub plot_episodes: usize,
}

impl Default for DynamicsConfig {
    fn default() -> Self {
        Self {
            ensemble: 5,
            hidden: vec![128, 128],
            activation: Activation::Tanh,
            history: 0,
            learning_rate: 1e-3,
            batch_size: 256,
            epochs: 200,
            patience: 15,
            validation_fraction: 0.2,
            rollout_horizon: 50,
            plot_episodes: 4,
        }
    }
}

impl DynamicsConfig {
    /// Checks the ranges: `ensemble` from 1 to 64, at least one hidden layer
    /// and valid widths, `learning_rate` and `validation_fraction` in (0, 1),
    /// `batch_size`, `epochs`, `patience` and `rollout_horizon` at least 1, and
    /// the counts at most what one server holds. The error names the first
    /// field out of range (`dynamics.ensemble`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("dynamics");
        if !(1..=64).contains(&self.ensemble) {
            return Err(t.error("ensemble", format!("{} members; from 1 to 64", self.ensemble)));
        }
        if self.hidden.is_empty() {
            return Err(t.error("hidden", "at least one hidden layer"));
        }
        t.widths(&[("hidden", &self.hidden)])?;
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0 && self.learning_rate < 1.0) {
            return Err(t.error("learning_rate", format!("must be in (0, 1), got {}", self.learning_rate)));
        }
        t.at_most(&[
            ("history", self.history as u64, 64),
            ("batch_size", self.batch_size as u64, 1_000_000),
            ("epochs", self.epochs as u64, 1_000_000),
            ("rollout_horizon", self.rollout_horizon as u64, 100_000),
            ("plot_episodes", self.plot_episodes as u64, 1_000),
        ])?;
        t.at_least_one(&[
            ("batch_size", self.batch_size as u64),
            ("epochs", self.epochs as u64),
            ("patience", self.patience as u64),
            ("rollout_horizon", self.rollout_horizon as u64),
        ])?;
        if !(self.validation_fraction > 0.0 && self.validation_fraction < 1.0) {
            return Err(t.error("validation_fraction", format!("must be in (0, 1), got {}", self.validation_fraction)));
        }
        Ok(())
    }
}
