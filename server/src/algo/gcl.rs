//! Guided Cost Learning (Finn, Levine & Abbeel 2016).
//!
//! A cost network c(s, a) defines the maximum-entropy trajectory density
//! p(τ) ∝ exp(-C(τ)), C(τ) = Σ_t c(s_t, a_t). Its partition function Z is
//! estimated by importance sampling from the trajectories at hand, so the
//! negative log-likelihood of the demonstrations is
//!     L = mean_demos C(τ) + log( (1/M) Σ_j exp(-C(τ_j)) / q(τ_j) ),
//! computed in log space (logsumexp of -C(τ_j) - log q(τ_j)), since q(τ) of
//! a long trajectory underflows any float.
//!
//! The sample set is the paper's mixture: this iteration's policy samples and
//! the demonstrations together, each weighted against the mixture density
//! q(τ) = ½ π(τ) + ½ π_demo(τ). π(τ) is the behaviour probability recorded
//! when the sample was drawn (for demos, the current policy's); π_demo is a
//! density model of the demonstrations, a policy cloned from them once at the
//! start. The environment's dynamics appear in every q(τ) and p(τ) alike and
//! cancel in the normalized weights, so only action probabilities enter.
//!
//! `loss = "discriminator"` fits the same cost as GAN-GCL (Finn, Christiano,
//! Abbeel & Levine 2016) does: cross-entropy of D = exp(-C) / (exp(-C) + q)
//! over the same samples and q, demos labelled 1 and policy samples 0, whose
//! optimum is the same cost with log Z folded in. Bounded where the
//! log-sum-exp estimate is not, it is what learned Pendulum and the
//! continuous lander (docs/ALGORITHMS.md).
//!
//! Weights: `trajectory` uses whole trajectories (the paper; needs
//! `rollout.episodes_per_env`); `per_step` treats every (s, a) as its own
//! sample with q = ½ π(a|s) + ½ π_demo(a|s), far lower variance on long
//! episodes. Regularization: weight decay, and the paper's two trajectory
//! terms on the cost sequence c_1..c_T of demos and samples — monotonic,
//! Σ max(0, c_t - c_{t-1} - 1)², and local constant rate,
//! Σ ((c_{t+1} - c_t) - (c_t - c_{t-1}))². The policy's reward is -c(s, a),
//! and it takes one (lazy) policy step per cost update.
//!
//! Episodes that end early would bias a per-step cost (with c > 0 on average
//! the policy learns to die young; CartPole showed exactly that). So, as in
//! the absorbing-state treatment of Kostrikov et al. (2019), a terminal step
//! leads into an absorbing state with a learned cost c_abs (the cost network
//! with its absorbing flag set): absorbing steps join the demo and sample sets
//! as often as episodes terminate there, and the policy's reward on a
//! terminal step adds the discounted cost of staying there forever,
//! -c_abs γ / (1 - γ).

use crate::checkpoint::State;
use crate::optim::{Adam, AdamConfig};
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use tch::{Kind, Tensor, nn};

use super::absorbing::absorbing_steps;
use super::batch::{Batch, SegmentSpan, to_vec};
use super::bc::clone_demos;
use super::gail::discriminator_loss;
use super::{AlgoError, RewardLearner, RewardStats, check_finite, check_rewards_finite, sample_rows};
use irl_core::Space;
use irl_core::nets::{self, Activation, CostNet, PolicyArch, PolicyNet, RewardArch};
use irl_jobfile::{BcConfig, CostLoss, GclConfig, ImportanceWeights};

/// log(½ p + ½ p') from log p and log p', without leaving log space.
pub(crate) fn mixture_log_density(log_p: &Tensor, log_p_other: &Tensor) -> Tensor {
    Tensor::stack(&[log_p, log_p_other], 0).logsumexp([0], false) - std::f64::consts::LN_2
}

/// The GCL loss: mean demo cost plus the log of the importance-sampled
/// partition function, log (1/M) Σ_j exp(-C_j - log q_j).
pub(crate) fn gcl_loss(demo_costs: &Tensor, sample_costs: &Tensor, sample_log_q: &Tensor) -> Tensor {
    let m = sample_costs.size()[0] as f64;
    demo_costs.mean(demo_costs.kind()) + (-sample_costs - sample_log_q).logsumexp([0], false) - m.ln()
}

/// The GAN-GCL loss: cross-entropy of D = exp(-c) / (exp(-c) + q), i.e.
/// logit D = -c - log q, with demos labelled 1 and policy samples 0.
pub(crate) fn gan_gcl_loss(demo_costs: &Tensor, demo_log_q: &Tensor, policy_costs: &Tensor, policy_log_q: &Tensor) -> Tensor {
    discriminator_loss(&(-demo_costs - demo_log_q), &(-policy_costs - policy_log_q))
}

/// The normalized importance weights w_j ∝ exp(-C_j) / q_j of the samples:
/// what `gcl_loss`'s gradient weighs each sample by (checked in the tests).
#[cfg(test)]
pub(crate) fn importance_weights(sample_costs: &Tensor, sample_log_q: &Tensor) -> Tensor {
    (-sample_costs - sample_log_q).softmax(0, sample_costs.kind())
}

/// The paper's regularizers over one trajectory's costs c_1..c_T: returns
/// (monotonic, local constant rate).
pub(crate) fn trajectory_regularizers(costs: &Tensor) -> (Tensor, Tensor) {
    let n = costs.size()[0];
    let zero = costs.zeros_like().sum(costs.kind());
    if n < 2 {
        return (zero.shallow_clone(), zero);
    }
    let diff = costs.narrow(0, 1, n - 1) - costs.narrow(0, 0, n - 1);
    let monotonic = (&diff - 1.0).relu().square().sum(costs.kind());
    let lcr = if n < 3 { zero } else { (diff.narrow(0, 1, n - 2) - diff.narrow(0, 0, n - 2)).square().sum(costs.kind()) };
    (monotonic, lcr)
}

pub(crate) struct Gcl {
    config: GclConfig,
    arch: RewardArch,
    vs: nn::VarStore,
    cost_net: CostNet,
    optimizer: Adam,
    /// π_demo: its network is created (initialized) with the others, so that
    /// the job's seed fixes it; it is cloned from the demos on the first update.
    demo_density_vs: nn::VarStore,
    demo_density: PolicyNet,
    demo_density_fitted: bool,
    rng: Pcg64,
    seed: u64,
}

impl Gcl {
    pub(crate) fn new(config: GclConfig, vs: nn::VarStore, obs_dim: usize, action_space: &Space, init: &mut Pcg64, seed: u64) -> Self {
        let cost_net = CostNet::new(&vs.root(), obs_dim, action_space, &config.hidden, config.activation, init);
        let arch = RewardArch::Gcl {
            obs_dim,
            action_space: action_space.clone(),
            hidden: config.hidden.clone(),
            activation: config.activation,
            absorbing_gamma: Some(config.gamma),
        };
        let optimizer =
            Adam::with_config(&vs, config.learning_rate, AdamConfig { weight_decay: config.weight_decay, ..Default::default() });
        let demo_density_vs = nn::VarStore::new(vs.device());
        let density_arch = PolicyArch {
            obs_dim,
            action_space: action_space.clone(),
            hidden: vec![64, 64],
            activation: Activation::Tanh,
            state_dependent_std: false,
            init_log_std: 0.0,
            normalize_observations: false,
            squash: false,
            encoder: None,
        };
        let demo_density = PolicyNet::new(&demo_density_vs.root(), &density_arch, init);
        Self {
            config,
            arch,
            vs,
            cost_net,
            optimizer,
            demo_density_vs,
            demo_density,
            demo_density_fitted: false,
            rng: Pcg64::seed_from_u64(seed),
            seed,
        }
    }

    /// c(s, a) per row, `[n]`.
    fn cost(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        self.cost_net.cost(obs, actions)
    }

    /// c_abs, the cost of one step in the absorbing state, `[count]` copies.
    fn absorbing_cost(&self, count: i64, device: tch::Device) -> Tensor {
        self.cost_net.absorbing_cost(count, device)
    }

    fn ensure_demo_density(&mut self, expert: &Batch) -> Result<(), AlgoError> {
        if !self.demo_density_fitted {
            let bc = BcConfig { gradient_steps: self.config.demo_density_steps, ..Default::default() };
            clone_demos(&bc, &self.demo_density, &self.demo_density_vs, expert, self.seed ^ 0xD3E0)?;
            self.demo_density_fitted = true;
        }
        Ok(())
    }

    /// log π_demo(a|s) per row.
    fn demo_log_prob(&self, obs: &Tensor, actions: &Tensor) -> Tensor {
        tch::no_grad(|| self.demo_density.dist(obs).log_prob(actions))
    }

    /// The cost loss from the demos' and the policy samples' costs and log q.
    fn fit_loss(&self, demo_costs: &Tensor, demo_log_q: &Tensor, policy_costs: &Tensor, policy_log_q: &Tensor) -> Tensor {
        match self.config.loss {
            // The sample set is the mixture: the policy's samples and the demos.
            CostLoss::ImportanceSampling => {
                gcl_loss(demo_costs, &Tensor::cat(&[policy_costs, demo_costs], 0), &Tensor::cat(&[policy_log_q, demo_log_q], 0))
            }
            CostLoss::Discriminator => gan_gcl_loss(demo_costs, demo_log_q, policy_costs, policy_log_q),
        }
    }

    /// One cost step with per-step weights.
    fn per_step_loss(&mut self, expert: &Batch, samples: &Batch, policy: &PolicyNet) -> Tensor {
        let device = samples.obs.device();
        let k = self.config.batch_size;
        let e = sample_rows(&mut self.rng, expert.len(), k, device);
        let p = sample_rows(&mut self.rng, samples.len(), k, device);
        let (e_obs, e_act) = (expert.obs.index_select(0, &e), expert.actions.index_select(0, &e));
        let (p_obs, p_act) = (samples.obs.index_select(0, &p), samples.actions.index_select(0, &p));
        let (e_abs, p_abs) = (absorbing_steps(expert, k, &mut self.rng), absorbing_steps(samples, k, &mut self.rng));
        let demo_costs = Tensor::cat(&[self.cost(&e_obs, &e_act), self.absorbing_cost(e_abs, device)], 0);
        let policy_costs = Tensor::cat(&[self.cost(&p_obs, &p_act), self.absorbing_cost(p_abs, device)], 0);
        // Entering the absorbing state is the dynamics' doing, not an action: log q = 0.
        let e_log_pi = tch::no_grad(|| policy.dist(&e_obs).log_prob(&e_act));
        let demo_log_q = Tensor::cat(
            &[mixture_log_density(&e_log_pi, &self.demo_log_prob(&e_obs, &e_act)), Tensor::zeros([e_abs], (Kind::Float, device))],
            0,
        );
        let policy_log_q = Tensor::cat(
            &[
                mixture_log_density(&samples.old_log_probs.index_select(0, &p), &self.demo_log_prob(&p_obs, &p_act)),
                Tensor::zeros([p_abs], (Kind::Float, device)),
            ],
            0,
        );
        self.fit_loss(&demo_costs, &demo_log_q, &policy_costs, &policy_log_q)
    }

    /// C(τ), log π_behaviour(τ) and log π_demo(τ) for whole trajectories,
    /// plus the regularizer sums; `log_pi` holds each row's behaviour
    /// log-probability.
    fn trajectories(&self, data: &Batch, spans: &[SegmentSpan], log_pi: &Tensor) -> (Tensor, Tensor, Tensor, Tensor) {
        let costs = self.cost(&data.obs, &data.actions);
        let log_demo = self.demo_log_prob(&data.obs, &data.actions);
        let (mut c, mut lp, mut ld, mut reg) = (vec![], vec![], vec![], vec![]);
        for span in spans {
            let (start, len) = (span.start as i64, span.len as i64);
            let traj = costs.narrow(0, start, len);
            c.push(traj.sum(Kind::Float));
            lp.push(log_pi.narrow(0, start, len).sum(Kind::Float));
            ld.push(log_demo.narrow(0, start, len).sum(Kind::Float));
            let (mono, lcr) = trajectory_regularizers(&traj);
            if span.terminated {
                // One absorbing step closes a terminated trajectory.
                c.pop();
                c.push(traj.sum(Kind::Float) + self.absorbing_cost(1, data.obs.device()).squeeze());
            }
            reg.push(mono * self.config.monotonic_coef + lcr * self.config.lcr_coef);
        }
        (Tensor::stack(&c, 0), Tensor::stack(&lp, 0), Tensor::stack(&ld, 0), Tensor::stack(&reg, 0).sum(Kind::Float))
    }

    /// One cost step with trajectory weights, over whole episodes only.
    fn trajectory_loss(&mut self, expert: &Batch, samples: &Batch, policy: &PolicyNet) -> Result<Tensor, AlgoError> {
        let whole: Vec<SegmentSpan> = samples.spans.iter().copied().filter(|s| s.complete).collect();
        if whole.is_empty() {
            return Err(AlgoError::NoData("gcl: trajectory weights need whole episodes; set rollout.episodes_per_env".into()));
        }
        let pick = |rng: &mut Pcg64, spans: &[SegmentSpan], k: usize| -> Vec<SegmentSpan> {
            (0..k.min(spans.len()).max(1)).map(|_| spans[rng.random_range(0..spans.len())]).collect()
        };
        let demo_spans = pick(&mut self.rng, &expert.spans, self.config.batch_size);
        let sample_spans = pick(&mut self.rng, &whole, self.config.batch_size);
        let e_log_pi = tch::no_grad(|| policy.dist(&expert.obs).log_prob(&expert.actions));
        let (demo_c, demo_lp, demo_ld, demo_reg) = self.trajectories(expert, &demo_spans, &e_log_pi);
        let (samp_c, samp_lp, samp_ld, samp_reg) = self.trajectories(samples, &sample_spans, &samples.old_log_probs);
        let fit = self.fit_loss(&demo_c, &mixture_log_density(&demo_lp, &demo_ld), &samp_c, &mixture_log_density(&samp_lp, &samp_ld));
        Ok(fit + (demo_reg + samp_reg) / (demo_spans.len() + sample_spans.len()) as f64)
    }
}

impl RewardLearner for Gcl {
    fn update(&mut self, expert: &Batch, samples: &Batch, policy: &PolicyNet) -> Result<(Vec<f32>, RewardStats), AlgoError> {
        self.ensure_demo_density(expert)?;
        self.cost_net.obs_norm.update(&Tensor::cat(&[&expert.obs, &samples.obs], 0));
        let mut stats = RewardStats::default();
        for _ in 0..self.config.updates_per_iteration {
            super::stop::check()?;
            let loss = match self.config.importance {
                ImportanceWeights::PerStep => self.per_step_loss(expert, samples, policy),
                ImportanceWeights::Trajectory => self.trajectory_loss(expert, samples, policy)?,
            };
            stats.loss = check_finite("gcl cost loss", loss.double_value(&[]))?;
            self.optimizer.zero_grad();
            loss.backward();
            self.optimizer.step();
        }
        // "Accuracy": how often a demo step costs less than a policy step.
        stats.accuracy = tch::no_grad(|| {
            let n = self.config.batch_size.min(expert.len()).min(samples.len());
            let device = samples.obs.device();
            let e = sample_rows(&mut self.rng, expert.len(), n, device);
            let p = sample_rows(&mut self.rng, samples.len(), n, device);
            let ce = self.cost(&expert.obs.index_select(0, &e), &expert.actions.index_select(0, &e));
            let cp = self.cost(&samples.obs.index_select(0, &p), &samples.actions.index_select(0, &p));
            ce.lt_tensor(&cp).to_kind(Kind::Float).mean(Kind::Float).double_value(&[])
        });
        let gamma = self.config.gamma;
        let rewards = tch::no_grad(|| {
            let absorbing = self.absorbing_cost(1, samples.obs.device()) * (gamma / (1.0 - gamma));
            let entropy_bonus = &samples.old_log_probs * -self.config.entropy_weight;
            to_vec(&(-self.cost(&samples.obs, &samples.actions) - &samples.dones * absorbing + entropy_bonus))
        });
        check_rewards_finite("gcl cost", &rewards)?;
        Ok((rewards, stats))
    }

    fn learned_reward(&self, batch: &Batch) -> Vec<f32> {
        tch::no_grad(|| to_vec(&-self.cost(&batch.obs, &batch.actions)))
    }

    fn save(&self) -> Result<Vec<u8>, AlgoError> {
        Ok(nets::save_vars(&self.vs, nets::reward_metadata(&self.arch))?)
    }

    fn save_state(&self, state: &mut State) {
        state.put_vars("gcl.", &self.vs);
        self.optimizer.save_state("gcl.adam.", state);
        state.put("gcl.rng", &self.rng);
        state.put("gcl.demo_density_fitted", &self.demo_density_fitted);
        if self.demo_density_fitted {
            state.put_vars("gcl.demo_density.", &self.demo_density_vs);
        }
    }

    fn load_state(&mut self, state: &State) -> Result<(), AlgoError> {
        state.load_vars("gcl.", &self.vs)?;
        self.optimizer.load_state("gcl.adam.", state)?;
        self.rng = state.get("gcl.rng")?;
        self.demo_density_fitted = state.get("gcl.demo_density_fitted")?;
        if self.demo_density_fitted {
            state.load_vars("gcl.demo_density.", &self.demo_density_vs)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn t(v: &[f64]) -> Tensor {
        Tensor::from_slice(v)
    }

    #[test]
    fn loss_and_weights_on_two_trajectories() {
        // Demo cost 1. Samples: C = (1, 3), q = (0.5, 0.25).
        // Z estimate = ½ (e^-1 / 0.5 + e^-3 / 0.25) = e^-1 + 2 e^-3.
        // L = 1 + ln(e^-1 + 2 e^-3); weights ∝ (2 e^-1, 4 e^-3).
        let (c, log_q) = (t(&[1.0, 3.0]), t(&[0.5f64.ln(), 0.25f64.ln()]));
        let loss = gcl_loss(&t(&[1.0]), &c, &log_q).double_value(&[]);
        let e = std::f64::consts::E;
        let want = 1.0 + (1.0 / e + 2.0 / e.powi(3)).ln();
        assert!((loss - want).abs() < 1e-12, "{loss} vs {want}");
        let w: Vec<f64> = Vec::try_from(importance_weights(&c, &log_q)).unwrap();
        let (a, b) = (2.0 / e, 4.0 / e.powi(3));
        assert!((w[0] - a / (a + b)).abs() < 1e-12 && (w[1] - b / (a + b)).abs() < 1e-12, "{w:?}");
    }

    #[test]
    fn gan_form_is_cross_entropy_of_the_cost_discriminator() {
        // Demo: c = 1, q = 0.5 -> D = e^-1 / (e^-1 + 0.5). Policy sample:
        // c = 3, q = 0.25 -> D = e^-3 / (e^-3 + 0.25).
        // L = -½ (ln D_demo + ln(1 - D_sample)).
        let e = std::f64::consts::E;
        let d_demo = (1.0 / e) / (1.0 / e + 0.5);
        let d_sample = e.powi(-3) / (e.powi(-3) + 0.25);
        let want = -0.5 * (d_demo.ln() + (1.0 - d_sample).ln());
        let loss = gan_gcl_loss(&t(&[1.0]), &t(&[0.5f64.ln()]), &t(&[3.0]), &t(&[0.25f64.ln()])).double_value(&[]);
        assert!((loss - want).abs() < 1e-12, "{loss} vs {want}");
    }

    #[test]
    fn log_space_survives_vanishing_trajectory_probabilities() {
        // log q of -2000 (a 500-step trajectory at log π = -4 a step) is 0 in
        // any float; in log space the loss is exact: with C = (1000, 1010) and
        // log q = (-2000, -2000): -C - log q = (1000, 990).
        // L = 0 + logsumexp(1000, 990) - ln 2 = 1000 + ln(1 + e^-10) - ln 2.
        let loss = gcl_loss(&t(&[0.0]), &t(&[1000.0, 1010.0]), &t(&[-2000.0, -2000.0])).double_value(&[]);
        let want = 1000.0 + (1.0 + (-10f64).exp()).ln() - 2f64.ln();
        assert!((loss - want).abs() < 1e-9, "{loss} vs {want}");
        let w: Vec<f64> = Vec::try_from(importance_weights(&t(&[1000.0, 1010.0]), &t(&[-2000.0, -2000.0]))).unwrap();
        assert!((w[0] - 1.0 / (1.0 + (-10f64).exp())).abs() < 1e-12 && w.iter().all(|x| x.is_finite()));
    }

    #[test]
    fn mixture_density_in_log_space() {
        // ½ 0.2 + ½ 0.6 = 0.4, and for vanishing densities ½ e^-1000 + ½ e^-1001.
        let got = mixture_log_density(&t(&[0.2f64.ln(), -1000.0]), &t(&[0.6f64.ln(), -1001.0]));
        let got: Vec<f64> = Vec::try_from(got).unwrap();
        assert!((got[0] - 0.4f64.ln()).abs() < 1e-12);
        assert!((got[1] - (-1000.0 + (1.0 + (-1f64).exp()).ln() - 2f64.ln())).abs() < 1e-9);
    }

    #[test]
    fn regularizers_on_a_hand_computed_cost_sequence() {
        // c = (0, 2, 3, 3): differences (2, 1, 0).
        // Monotonic: max(0, d - 1)² = (1, 0, 0) -> 1. LCR: (1-2)² + (0-1)² = 2.
        let (mono, lcr) = trajectory_regularizers(&t(&[0.0, 2.0, 3.0, 3.0]));
        assert!((mono.double_value(&[]) - 1.0).abs() < 1e-12);
        assert!((lcr.double_value(&[]) - 2.0).abs() < 1e-12);
    }
}
