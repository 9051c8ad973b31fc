//! `[sqil]`: soft Q imitation learning (Reddy et al. 2019); the algorithm
//! is SAC (server/src/algo/sac.rs) on minibatches that mix the
//! demonstrations, rewarded 1, with the replay, rewarded 0
//! (server/src/algo/sqil.rs).

use irl_core::envs::Termination;
use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// SQIL's hyperparameters beyond SAC's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SqilConfig {
    /// The share of each minibatch drawn from the demonstrations (reward
    /// 1); the rest comes from the replay (reward 0). The paper's: 0.5.
    pub demo_fraction: f64,
    /// Whether a terminal step leads to the absorbing state (server's
    /// algo/absorbing.rs), rewarded 1 in the demonstrations' rows and 0 in
    /// the replay's, instead of ending the return there. Without it an end
    /// is worth 0 and every step 1 on the demonstrations' states, so where
    /// episodes end on success the policy is paid to keep away from the
    /// goal. Unsaid, it follows how the environment's episodes end once the
    /// job is parsed ([`SqilConfig::default_absorbing`]); spec.toml shows
    /// the choice.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub absorbing: Option<bool>,
}

impl Default for SqilConfig {
    fn default() -> Self {
        Self { demo_fraction: 0.5, absorbing: None }
    }
}

impl SqilConfig {
    /// Whether the job's episodes end in the absorbing state: the file's
    /// choice, or the environment's default once the job is parsed.
    pub fn absorbing(&self) -> bool {
        self.absorbing.unwrap_or(true)
    }

    /// The absorbing state where an end may be a success (`success`,
    /// `either`) or nothing is known of it; the plain terminal cut where
    /// episodes end only on failure (an end is then rightly worth nothing
    /// more: the expert's demos have none to reward) or never (there is no
    /// terminal step to treat).
    pub fn default_absorbing(termination: Option<Termination>) -> bool {
        !matches!(termination, Some(Termination::Failure | Termination::Never))
    }

    /// Why the choice looks wrong for an environment (`env_id`) whose
    /// episodes end so, if it does: the terminal cut where they end only
    /// on success.
    pub fn absorbing_warning(&self, env_id: &str, termination: Option<Termination>) -> Option<String> {
        (self.absorbing == Some(false) && termination == Some(Termination::Success)).then(|| {
            format!(
                "sqil.absorbing: false ends the return at the goal, and {env_id}'s episodes end only on success: every \
                 step on the demos' states is worth 1 and reaching the goal 0, so it learns to keep away; use true (the \
                 default there)"
            )
        })
    }

    /// Checks that `demo_fraction` is strictly between 0 and 1 (each minibatch
    /// needs rows of both kinds); the error names `sqil.demo_fraction`.
    pub fn validate(&self) -> Result<(), SpecError> {
        let t = Table("sqil");
        t.open_unit_interval(&[("demo_fraction", self.demo_fraction)])
    }

    /// How many of a minibatch of `batch` come from the demonstrations (at
    /// least one of each kind).
    pub fn demo_rows(&self, batch: usize) -> usize {
        demo_share(batch, self.demo_fraction)
    }
}

/// `fraction` of a minibatch of `batch`, rounded, and never all of it or
/// none (SQIL's and online IQ-Learn's demo rows).
pub(crate) fn demo_share(batch: usize, fraction: f64) -> usize {
    ((batch as f64 * fraction).round() as usize).clamp(1, batch.saturating_sub(1).max(1))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_demo_share_of_a_minibatch_is_rounded_and_never_all_or_nothing() {
        let sqil = SqilConfig::default();
        assert_eq!(sqil.demo_rows(256), 128);
        let of = |demo_fraction| SqilConfig { demo_fraction, ..Default::default() };
        assert_eq!(of(0.25).demo_rows(10), 3);
        assert_eq!(of(0.01).demo_rows(10), 1);
        assert_eq!(of(0.99).demo_rows(10), 9);
        assert_eq!(of(1.0).validate().unwrap_err().field, "sqil.demo_fraction");
    }
}
