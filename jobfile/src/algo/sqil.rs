//! `[sqil]`: soft Q imitation learning (Reddy et al. 2019); the algorithm
//! is SAC (server/src/algo/sac.rs) on minibatches that mix the
//! demonstrations, rewarded 1, with the replay, rewarded 0
//! (server/src/training/off_policy.rs).

use serde::{Deserialize, Serialize};

use crate::SpecError;
use crate::check::Table;

/// SQIL's one hyperparameter beyond SAC's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SqilConfig {
    /// The share of each minibatch drawn from the demonstrations (reward
    /// 1); the rest comes from the replay (reward 0). The paper's: 0.5.
    pub demo_fraction: f64,
}

impl Default for SqilConfig {
    fn default() -> Self {
        Self { demo_fraction: 0.5 }
    }
}

impl SqilConfig {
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
        assert_eq!(SqilConfig { demo_fraction: 0.25 }.demo_rows(10), 3);
        assert_eq!(SqilConfig { demo_fraction: 0.01 }.demo_rows(10), 1);
        assert_eq!(SqilConfig { demo_fraction: 0.99 }.demo_rows(10), 9);
        assert_eq!(SqilConfig { demo_fraction: 1.0 }.validate().unwrap_err().field, "sqil.demo_fraction");
    }
}
