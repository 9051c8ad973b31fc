//! `[iq_learn]`: inverse soft-Q learning (Garg et al. 2021): one soft Q
//! function whose implied reward r(s, a) = Q(s, a) - γ V(s') explains the
//! demonstrations, no adversary. The algorithm is server/src/algo/iq_learn.rs
//! (its loss) with SAC's actor, critics and temperature (`[sac]`).

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// Whether the job also learns from its own steps.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum IqMode {
    /// Actors stream the policy's steps into a replay buffer; each batch
    /// mixes them with demonstration rows (the paper's online IQ-Learn).
    Online,
    /// The demonstrations alone: no actor runs; each iteration takes
    /// `offline_updates` updates and the workers only evaluate.
    Offline,
}

/// IQ-Learn's hyperparameters beyond SAC's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IqLearnConfig {
    /// `online` (the default): actors' steps fill a replay buffer that each
    /// minibatch mixes with the demonstrations; `offline`: the
    /// demonstrations alone, no actors.
    pub mode: IqMode,
    /// The share of each minibatch drawn from the demonstrations (online);
    /// the rest comes from the replay. The paper's: 0.5.
    pub demo_fraction: f64,
    /// The χ² divergence's α: the loss adds 1/(4α) E[r²] over the batch
    /// (online: demo and replay rows; offline: demo rows), which keeps the
    /// implied reward bounded. The paper's: 0.5; 0 turns it off.
    pub chi2_alpha: f64,
    /// Offline: updates per iteration (an iteration is the unit of its
    /// evaluations and checkpoints).
    pub offline_updates: u64,
}

impl Default for IqLearnConfig {
    fn default() -> Self {
        Self { mode: IqMode::Online, demo_fraction: 0.5, chi2_alpha: 0.5, offline_updates: 1000 }
    }
}

impl IqLearnConfig {
    /// Checks the ranges: `demo_fraction` strictly between 0 and 1,
    /// `chi2_alpha` non-negative, `offline_updates` from 1 to 1,000,000 (in
    /// either mode). The error names the first field out of range
    /// (`iq_learn.demo_fraction`).
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("iq_learn");
        t.open_unit_interval(&[("demo_fraction", self.demo_fraction)])?;
        t.non_negative(&[("chi2_alpha", self.chi2_alpha)])?;
        t.at_least_one(&[("offline_updates", self.offline_updates)])?;
        t.at_most(&[("offline_updates", self.offline_updates, 1_000_000)])
    }

    /// How many of a minibatch of `batch` come from the demonstrations:
    /// all of it offline, else the share (at least one of each kind).
    pub fn demo_rows(&self, batch: usize) -> usize {
        match self.mode {
            IqMode::Offline => batch,
            IqMode::Online => super::sqil::demo_share(batch, self.demo_fraction),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offline_batches_are_all_demonstrations_online_ones_a_share() {
        let online = IqLearnConfig::default();
        assert_eq!(online.demo_rows(256), 128);
        let offline = IqLearnConfig { mode: IqMode::Offline, ..Default::default() };
        assert_eq!(offline.demo_rows(256), 256);
        assert_eq!(IqLearnConfig { chi2_alpha: -1.0, ..Default::default() }.validate().unwrap_err().field, "iq_learn.chi2_alpha");
        assert_eq!(IqLearnConfig { demo_fraction: 0.0, ..Default::default() }.validate().unwrap_err().field, "iq_learn.demo_fraction");
    }
}
