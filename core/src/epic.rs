//! The EPIC distance between two rewards (Gleave et al. 2020): the Pearson
//! distance between their canonicalized forms. Canonicalization removes
//! potential shaping, so a learned reward that differs from the truth only by
//! shaping (as AIRL's f does by design) is at distance 0, and so is a
//! positively scaled copy.
//!
//! With coverage distributions D_S over states and D_A over actions, and S,
//! S' ~ D_S, A ~ D_A independent:
//!     C(R)(s, a, s') = R(s, a, s') + E[γ R(s', A, S') - R(s, A, S') - γ R(S, A, S')]
//! (the s' expectation vanishes after a terminal step), and
//!     EPIC(R1, R2) = sqrt((1 - ρ(C(R1), C(R2))) / 2) ∈ [0, 1],
//! ρ the Pearson correlation over the held-out transitions. Using the same
//! state sample for S and S' makes the estimate blind to shaping exactly.

use rand::{Rng, SeedableRng};

use crate::seed::SeedStream;
use crate::space::Space;

/// Rows of (s, a, s') the reward is evaluated on, flattened.
#[derive(Default)]
pub struct Rows {
    /// Observations, `[n, obs_dim]` flattened.
    pub obs: Vec<f32>,
    /// Flat actions, `[n, act_dim]` flattened.
    pub actions: Vec<f32>,
    /// Next observations, `[n, obs_dim]` flattened.
    pub next_obs: Vec<f32>,
}

/// Held-out transitions and the coverage samples of the expectations.
pub struct Coverage<'a> {
    /// The held-out transitions' observations, `[n, obs_dim]` flattened.
    pub obs: &'a [f32],
    /// Their flat actions, `[n, act_dim]` flattened.
    pub actions: &'a [f32],
    /// Their next observations, `[n, obs_dim]` flattened.
    pub next_obs: &'a [f32],
    /// 1 where the transition ended the episode in a terminal state.
    pub dones: &'a [f32],
    /// D_S: states, `[k, obs_dim]` flattened.
    pub states: &'a [f32],
    /// D_A: actions, `[m, act_dim]` flattened.
    pub action_samples: &'a [f32],
    /// Width of an observation.
    pub obs_dim: usize,
    /// Width of a flat action.
    pub act_dim: usize,
}

/// The canonicalized reward of every held-out transition; `reward` evaluates
/// R on rows.
pub fn canonicalize(reward: &mut dyn FnMut(&Rows) -> Vec<f64>, cov: &Coverage, gamma: f64) -> Vec<f64> {
    let (od, ad) = (cov.obs_dim, cov.act_dim);
    let n = cov.dones.len();
    let k = cov.states.len() / od;
    let m = cov.action_samples.len() / ad;
    // E_{A,S'}[R(x, A, S')] for each x in `xs`.
    let mut expected_from = |xs: &[f32]| -> Vec<f64> {
        let mut rows = Rows::default();
        for x in xs.chunks(od) {
            for a in cov.action_samples.chunks(ad) {
                for s2 in cov.states.chunks(od) {
                    rows.obs.extend_from_slice(x);
                    rows.actions.extend_from_slice(a);
                    rows.next_obs.extend_from_slice(s2);
                }
            }
        }
        reward(&rows).chunks(m * k).map(|c| c.iter().sum::<f64>() / c.len() as f64).collect()
    };
    let from_s = expected_from(cov.obs);
    let from_next = expected_from(cov.next_obs);
    let overall = {
        let from_coverage = expected_from(cov.states);
        from_coverage.iter().sum::<f64>() / from_coverage.len().max(1) as f64
    };
    let direct = reward(&Rows { obs: cov.obs.to_vec(), actions: cov.actions.to_vec(), next_obs: cov.next_obs.to_vec() });
    (0..n).map(|i| direct[i] + gamma * (1.0 - cov.dones[i] as f64) * from_next[i] - from_s[i] - gamma * overall).collect()
}

/// EPIC distance between two canonicalized rewards; None where one is
/// constant (a constant reward carries no preference to compare).
pub fn epic_from_canonical(a: &[f64], b: &[f64]) -> Option<f64> {
    let rho = crate::stats::pearson(a, b);
    rho.is_finite().then(|| ((1.0 - rho) / 2.0).max(0.0).sqrt())
}

/// Transitions a reward is compared on: `[n, obs_dim]`, `[n, act_dim]`,
/// `[n, obs_dim]` and `[n]`, flattened.
pub struct Transitions<'a> {
    /// Observations.
    pub obs: &'a [f32],
    /// Flat actions (a discrete action as its index).
    pub actions: &'a [f32],
    /// Next observations.
    pub next_obs: &'a [f32],
    /// 1 where the transition ended the episode in a terminal state.
    pub dones: &'a [f32],
    /// Width of an observation.
    pub obs_dim: usize,
}

/// EPIC distance of `learned` to the true reward `truth(s, a)` on at most
/// 500 of `all`'s transitions (evenly spaced), with D_S 16 of their states
/// and D_A every discrete action or 8 uniform continuous ones drawn from
/// `seed`. None where a reward is constant on them.
pub fn against_truth(
    all: &Transitions<'_>,
    action_space: &Space,
    learned: &mut dyn FnMut(&Rows) -> Vec<f64>,
    truth: &dyn Fn(&[f32], &[f32]) -> f64,
    gamma: f64,
    seed: u64,
) -> Option<f64> {
    let (obs_dim, act_dim) = (all.obs_dim, action_space.flat_dim());
    let len = all.dones.len();
    let n = len.min(500);
    let stride = (len / n.max(1)).max(1);
    let rows: Vec<usize> = (0..n).map(|i| i * stride).collect();
    let pick = |data: &[f32], width: usize, idx: &[usize]| {
        idx.iter().flat_map(|&i| data[i * width..(i + 1) * width].to_vec()).collect::<Vec<f32>>()
    };
    let (obs, actions, next_obs) = (pick(all.obs, obs_dim, &rows), pick(all.actions, act_dim, &rows), pick(all.next_obs, obs_dim, &rows));
    let dones: Vec<f32> = rows.iter().map(|&i| all.dones[i]).collect();
    let coverage_rows: Vec<usize> = (0..16.min(n)).map(|i| rows[i * n / 16.min(n)]).collect();
    let states = pick(all.obs, obs_dim, &coverage_rows);
    let action_samples: Vec<f32> = match (action_space, action_space.flat_bounds()) {
        (Space::Discrete { n }, _) => (0..*n).map(|a| a as f32).collect(),
        (_, bounds) => {
            let (low, high) = bounds.unwrap_or_default();
            let mut rng = rand_pcg::Pcg64::seed_from_u64(SeedStream::EpicActions.of(seed));
            (0..8).flat_map(|_| low.iter().zip(&high).map(|(l, h)| rng.random_range(*l..=*h)).collect::<Vec<_>>()).collect()
        }
    };
    let cov = Coverage {
        obs: &obs,
        actions: &actions,
        next_obs: &next_obs,
        dones: &dones,
        states: &states,
        action_samples: &action_samples,
        obs_dim,
        act_dim,
    };
    let mut true_rows = |r: &Rows| r.obs.chunks(obs_dim).zip(r.actions.chunks(act_dim)).map(|(o, a)| truth(o, a)).collect();
    epic_from_canonical(&canonicalize(learned, &cov, gamma), &canonicalize(&mut true_rows, &cov, gamma))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn coverage<'a>(obs: &'a [f32], next: &'a [f32], actions: &'a [f32], dones: &'a [f32], samples: &'a [f32]) -> Coverage<'a> {
        Coverage { obs, actions, next_obs: next, dones, states: obs, action_samples: samples, obs_dim: 1, act_dim: 1 }
    }

    #[test]
    fn shaping_and_scale_are_invisible_and_other_rewards_are_not() {
        let gamma = 0.9;
        let obs = [0.0f32, 1.0, 2.0, -1.0, 0.5];
        let next = [1.0f32, 2.0, -1.0, 0.5, 0.0];
        let actions = [1.0f32, -1.0, 0.5, 0.0, 2.0];
        let dones = [0.0f32; 5];
        let samples = [-1.0f32, 0.0, 1.0];
        let cov = coverage(&obs, &next, &actions, &dones, &samples);
        // R(s, a) = s a + a²; shaped: R + γ Φ(s') - Φ(s) with Φ(s) = 3 s² + s.
        let base = |r: &Rows| r.obs.iter().zip(&r.actions).map(|(s, a)| (s * a + a * a) as f64).collect::<Vec<f64>>();
        let phi = |s: f32| 3.0 * (s as f64).powi(2) + s as f64;
        let c_base = canonicalize(&mut |r| base(r), &cov, gamma);
        let c_shaped = canonicalize(
            &mut |r| base(r).iter().zip(r.obs.iter().zip(&r.next_obs)).map(|(v, (s, s2))| v + gamma * phi(*s2) - phi(*s)).collect(),
            &cov,
            gamma,
        );
        for (x, y) in c_base.iter().zip(&c_shaped) {
            assert!((x - y).abs() < 1e-9, "{c_base:?} vs {c_shaped:?}");
        }
        assert!(epic_from_canonical(&c_base, &c_shaped).unwrap() < 1e-6);
        let c_scaled = canonicalize(&mut |r| base(r).into_iter().map(|v| 5.0 * v).collect(), &cov, gamma);
        assert!(epic_from_canonical(&c_scaled, &c_base).unwrap() < 1e-6);
        // The negated reward is at the maximum distance, 1.
        let c_neg = canonicalize(&mut |r| base(r).into_iter().map(|v| -v).collect(), &cov, gamma);
        assert!((epic_from_canonical(&c_neg, &c_base).unwrap() - 1.0).abs() < 1e-9);
        // Raw Pearson, by contrast, is fooled by the shaping.
        let raw_shaped: Vec<f64> =
            (0..5).map(|i| (obs[i] * actions[i] + actions[i] * actions[i]) as f64 + gamma * phi(next[i]) - phi(obs[i])).collect();
        let raw: Vec<f64> = (0..5).map(|i| (obs[i] * actions[i] + actions[i] * actions[i]) as f64).collect();
        assert!(crate::stats::pearson(&raw, &raw_shaped) < 0.9);
    }
}
