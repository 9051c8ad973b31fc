//! `[dac]`: Discriminator-Actor-Critic (Kostrikov et al. 2019), GAIL's
//! discriminator trained off-policy with a gradient penalty, SAC as the
//! policy step; the algorithm is server/src/algo/dac.rs.

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// The discriminator's hyperparameters (SAC's are `[sac]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DacConfig {
    /// Adam step size of the discriminator.
    pub learning_rate: f64,
    /// Hidden layers of D(s, a) (tanh).
    pub hidden: Vec<usize>,
    /// Weight λ of the gradient penalty (‖∇D‖ - 1)² on interpolates of
    /// demo and replay inputs (the paper's: 10).
    pub gradient_penalty: f64,
    /// One discriminator step every this many SAC updates.
    pub update_every: u64,
}

impl Default for DacConfig {
    fn default() -> Self {
        Self { learning_rate: 3e-4, hidden: vec![64, 64], gradient_penalty: 10.0, update_every: 1 }
    }
}

impl DacConfig {
    /// Checks the ranges: `learning_rate` positive, `gradient_penalty`
    /// non-negative, `update_every` from 1 to 1,000,000, the `hidden` widths.
    /// The error names the first field out of range (`dac.update_every`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("dac");
        t.positive(&[("learning_rate", self.learning_rate)])?;
        t.non_negative(&[("gradient_penalty", self.gradient_penalty)])?;
        t.at_least_one(&[("update_every", self.update_every)])?;
        t.at_most(&[("update_every", self.update_every, 1_000_000)])?;
        t.widths(&[("hidden", &self.hidden)])
    }
}
