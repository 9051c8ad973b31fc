//! Maximum-entropy IRL with known dynamics (Ziebart et al. 2008), exactly,
//! on a tabular MDP (GridWorld-v0).
//!
//! The reward is linear in one-hot state features, r_θ(s) = θ_s. Under the
//! maximum-entropy model the demonstrator's policy over a horizon T is the
//! soft-optimal one: a backward pass of soft value iteration
//!     Q_t(s, a) = r(s) + γ Σ_s' P(s'|s, a) V_{t+1}(s'),   V_t(s) = log Σ_a exp Q_t(s, a),
//! gives π_t(a|s) = exp(Q_t(s, a) - V_t(s)); a forward pass from the start
//! distribution gives the expected state visitation counts μ_θ(s). The
//! demonstrations' log-likelihood has gradient μ_demo - μ_θ, which gradient
//! ascent follows (with a small L2 term keeping θ's unvisited entries at 0).
//!
//! The job generates its own demonstrations from the soft-optimal expert of
//! the true reward (the point is to check recovery against the truth), and
//! reports the Pearson correlation between θ and the true reward, and the
//! exact expected true return of the soft-optimal policy for θ against the
//! expert's and a uniformly random policy's.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::Serialize;

use irl_core::stats::pearson;
use irl_jobfile::MaxEntConfig;

/// A tabular MDP: `p[s][a][s']`, a state reward, a start distribution.
pub(crate) struct Mdp<'a> {
    pub p: &'a [Vec<Vec<f64>>],
    pub start: &'a [f64],
}

fn logsumexp(xs: &[f64]) -> f64 {
    let m = xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    m + xs.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Soft value iteration over `horizon` steps (backward from V_T = 0):
/// returns the time-indexed soft-optimal policy `pi[t][s][a]` and V_0.
pub(crate) fn soft_value_iteration(p: &[Vec<Vec<f64>>], reward: &[f64], gamma: f64, horizon: usize) -> (Vec<Vec<Vec<f64>>>, Vec<f64>) {
    let (ns, na) = (p.len(), p[0].len());
    let mut v = vec![0.0; ns];
    let mut policies = vec![vec![vec![0.0; na]; ns]; horizon];
    for t in (0..horizon).rev() {
        let mut next_v = vec![0.0; ns];
        for s in 0..ns {
            let q: Vec<f64> = (0..na).map(|a| reward[s] + gamma * p[s][a].iter().zip(&v).map(|(pr, vv)| pr * vv).sum::<f64>()).collect();
            next_v[s] = logsumexp(&q);
            for a in 0..na {
                policies[t][s][a] = (q[a] - next_v[s]).exp();
            }
        }
        v = next_v;
    }
    (policies, v)
}

/// Expected visitation counts Σ_t D_t(s) of a time-indexed policy.
pub(crate) fn state_visitation(mdp: &Mdp, policies: &[Vec<Vec<f64>>]) -> Vec<f64> {
    let ns = mdp.p.len();
    let mut d = mdp.start.to_vec();
    let mut total = vec![0.0; ns];
    for pi in policies {
        let mut next = vec![0.0; ns];
        for s in 0..ns {
            total[s] += d[s];
            for (a, pa) in pi[s].iter().enumerate() {
                let mass = d[s] * pa;
                if mass != 0.0 {
                    for (s2, pr) in mdp.p[s][a].iter().enumerate() {
                        next[s2] += mass * pr;
                    }
                }
            }
        }
        d = next;
    }
    total
}

/// What a MaxEnt run recovered.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct MaxEntResult {
    pub learned_reward: Vec<f64>,
    pub true_reward: Vec<f64>,
    pub correlation: f64,
    /// Exact expected true return (per episode) of the soft-optimal policy
    /// of the learned reward, of the expert, and of a uniform policy.
    pub learned_policy_return: f64,
    pub expert_return: f64,
    pub random_return: f64,
    pub demo_steps: usize,
}

/// Samples one episode's visited states under a time-indexed policy.
fn sample_states(mdp: &Mdp, policies: &[Vec<Vec<f64>>], rng: &mut Pcg64) -> Vec<usize> {
    let pick = |probs: &[f64], rng: &mut Pcg64| {
        let mut u: f64 = rng.random();
        for (i, p) in probs.iter().enumerate() {
            if u < *p {
                return i;
            }
            u -= p;
        }
        probs.len() - 1
    };
    let mut s = pick(mdp.start, rng);
    let mut states = Vec::with_capacity(policies.len());
    for pi in policies {
        states.push(s);
        let a = pick(&pi[s], rng);
        s = pick(&mdp.p[s][a], rng);
    }
    states
}

fn expected_return(visitation: &[f64], reward: &[f64]) -> f64 {
    visitation.iter().zip(reward).map(|(d, r)| d * r).sum()
}

/// Runs MaxEnt IRL on a tabular MDP whose true reward is `true_reward`;
/// `None` if `stop` said so (it is asked before every gradient step).
pub(crate) fn run(
    config: &MaxEntConfig,
    p: &[Vec<Vec<f64>>],
    true_reward: &[f64],
    horizon: usize,
    seed: u64,
    stop: &dyn Fn() -> bool,
) -> Option<MaxEntResult> {
    let (ns, na) = (p.len(), p[0].len());
    let start = vec![1.0 / ns as f64; ns];
    let mdp = Mdp { p, start: &start };
    let (expert, _) = soft_value_iteration(p, true_reward, config.gamma, horizon);
    let mut rng = Pcg64::seed_from_u64(seed);
    let mut demo_visits = vec![0.0; ns];
    for _ in 0..config.demo_episodes {
        for s in sample_states(&mdp, &expert, &mut rng) {
            demo_visits[s] += 1.0;
        }
    }
    for v in demo_visits.iter_mut() {
        *v /= config.demo_episodes as f64;
    }

    let mut theta = vec![0.0; ns];
    for _ in 0..config.iterations {
        if stop() {
            return None;
        }
        let (policies, _) = soft_value_iteration(p, &theta, config.gamma, horizon);
        let visits = state_visitation(&mdp, &policies);
        for s in 0..ns {
            theta[s] += config.learning_rate * (demo_visits[s] - visits[s] - config.l2 * theta[s]);
        }
    }

    let (learned, _) = soft_value_iteration(p, &theta, config.gamma, horizon);
    let uniform = vec![vec![vec![1.0 / na as f64; na]; ns]; horizon];
    Some(MaxEntResult {
        correlation: pearson(&theta, true_reward),
        learned_policy_return: expected_return(&state_visitation(&mdp, &learned), true_reward),
        expert_return: expected_return(&state_visitation(&mdp, &expert), true_reward),
        random_return: expected_return(&state_visitation(&mdp, &uniform), true_reward),
        learned_reward: theta,
        true_reward: true_reward.to_vec(),
        demo_steps: config.demo_episodes * horizon,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use irl_core::stats::pearson;

    #[test]
    fn soft_value_iteration_on_a_two_state_mdp() {
        // Two states, actions "stay" and "switch", deterministic; r = (0, 1),
        // γ = 0.5. Both states see the same W = log(e^{γV0} + e^{γV1}), so
        // V1 - V0 = 1 and W = γW + log(1 + e^γ): V0 = 2 ln(1 + √e), V1 = V0 + 1.
        let p = vec![vec![vec![1.0, 0.0], vec![0.0, 1.0]], vec![vec![0.0, 1.0], vec![1.0, 0.0]]];
        let (policies, v) = soft_value_iteration(&p, &[0.0, 1.0], 0.5, 200);
        let v0 = 2.0 * (1.0 + 0.5f64.exp()).ln();
        assert!((v[0] - v0).abs() < 1e-12 && (v[1] - (v0 + 1.0)).abs() < 1e-12, "{v:?}");
        // π(switch | 0) = e^{γV1} / (e^{γV0} + e^{γV1}) = σ(γ).
        let sigma = 1.0 / (1.0 + (-0.5f64).exp());
        assert!((policies[0][0][1] - sigma).abs() < 1e-12);
        assert!((policies[0][1][0] - sigma).abs() < 1e-12);
    }

    #[test]
    fn visitation_counts_sum_to_the_horizon() {
        let p = vec![vec![vec![1.0, 0.0], vec![0.0, 1.0]], vec![vec![0.0, 1.0], vec![1.0, 0.0]]];
        let (policies, _) = soft_value_iteration(&p, &[0.0, 1.0], 1.0, 7);
        let mu = state_visitation(&Mdp { p: &p, start: &[1.0, 0.0] }, &policies);
        assert!((mu.iter().sum::<f64>() - 7.0).abs() < 1e-12);
        assert_eq!(mu[0], mu[0].max(1.0)); // the start state is visited at t = 0
    }

    #[test]
    fn pearson_of_affine_copies_is_one() {
        assert!((pearson(&[1.0, 2.0, 4.0], &[3.0, 5.0, 9.0]) - 1.0).abs() < 1e-12);
        assert!((pearson(&[1.0, 2.0, 4.0], &[-1.0, -2.0, -4.0]) + 1.0).abs() < 1e-12);
        assert!(pearson(&[1.0, 2.0], &[1.0, 1.0]).is_nan());
    }

    #[test]
    fn a_stop_ends_the_fit_before_its_next_gradient_step() {
        let p = vec![vec![vec![1.0, 0.0], vec![0.0, 1.0]], vec![vec![0.0, 1.0], vec![1.0, 0.0]]];
        let config = MaxEntConfig { iterations: 1000, ..Default::default() };
        let asked = std::cell::Cell::new(0);
        let stop = || {
            asked.set(asked.get() + 1);
            asked.get() > 3
        };
        assert!(run(&config, &p, &[0.0, 1.0], 5, 0, &stop).is_none());
        assert_eq!(asked.get(), 4, "asked before each of the 3 steps taken and the one not taken");
        assert!(run(&config, &p, &[0.0, 1.0], 5, 0, &|| false).is_some());
    }
}
