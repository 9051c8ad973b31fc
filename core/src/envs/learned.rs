//! `learned:<model>`: an environment stepped by a fitted dynamics ensemble
//! instead of a simulator (model-based offline RL's setting: MBPO, MOPO).
//!
//! An episode starts from the first state of a logged episode drawn at
//! random and is truncated at that episode's logged length, so learned
//! episodes cover what the logs covered. Each step moves by one ensemble
//! member drawn at random (`member = "random"`, as MBPO does, which keeps
//! the members' spread as stochasticity) or by their mean; the next state is
//! clamped to the logged range (beyond it the model knows nothing, and
//! extrapolating MLPs run away: Pendulum's angular velocity past its limit
//! of 8). The environment
//! has no reward of its own: its reward is minus `disagreement_penalty`
//! times the members' disagreement (the largest, over state numbers, of the
//! members' standard deviation in units of that number's logged step
//! change), MOPO's penalty for going where the model is unsure; IRL adds it
//! to the learned reward. Episode metric: `model_disagreement`, the mean
//! disagreement per step.

use std::sync::Arc;

use crate::dynamics::{DynamicsModel, Scratch};
use crate::env::{Env, EnvError, StepOutcome};
use crate::np_random::NpRandom;
use crate::space::Space;

/// Ids of learned environments start with this; the rest is the path of the
/// dynamics model that steps them (a dynamics job's dynamics.safetensors).
pub const PREFIX: &str = "learned:";

/// Which of the ensemble's predictions a step moves to: the `member` option.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MemberChoice {
    /// A member drawn uniformly at each step (`"random"`, the default, as MBPO
    /// does): the members' spread becomes the environment's stochasticity.
    Random,
    /// The members' mean (`"mean"`): deterministic, unless `residual_noise`
    /// adds noise.
    Mean,
}

/// `[env]` options of a `learned:<model>` environment.
#[derive(Clone, Debug, PartialEq)]
pub struct LearnedOptions {
    /// The reward per step is minus this times the members' disagreement (MOPO's
    /// penalty for going where the model is unsure); at least 0, default 1.
    pub disagreement_penalty: f64,
    /// Which prediction each step moves to (default `Random`).
    pub member: MemberChoice,
    /// Add Gaussian noise of the held-out one-step error to each state (the
    /// sensor noise and unobserved causes the model averaged away).
    pub residual_noise: bool,
}

impl Default for LearnedOptions {
    fn default() -> Self {
        // On Pendulum through a model of 50 logged episodes, GAIL reached
        // 1.01 of the expert with 1.0 and 0.53 with none (docs/RESULTS.md).
        Self { disagreement_penalty: 1.0, member: MemberChoice::Random, residual_noise: false }
    }
}

/// An environment stepped by a fitted dynamics model (see the module doc),
/// with the model's spaces. It truncates each episode at the drawn logged
/// episode's length itself; `make` adds a TimeLimit, by default at the longest.
pub struct LearnedEnv {
    id: String,
    model: Arc<DynamicsModel>,
    options: LearnedOptions,
    action_space: Space,
    low: Vec<f32>,
    high: Vec<f32>,
    rng: NpRandom,
    state: Vec<f32>,
    /// The model's `history` previous state changes, most recent first.
    history: Vec<f32>,
    previous: Vec<f32>,
    clipped_action: Vec<f32>,
    horizon: u32,
    steps: u32,
    disagreement_sum: f64,
    scratch: Scratch,
    predictions: Vec<f32>,
}

impl LearnedEnv {
    /// An environment reporting `id` (`learned:<path>`), stepped by `model` with
    /// `options`. Call `reset` before stepping: it draws the start state and the
    /// horizon. Panics on a model whose state space is Discrete, which model
    /// validation rules out.
    pub fn new(id: &str, model: Arc<DynamicsModel>, options: LearnedOptions) -> Self {
        let (low, high) = model.observation_space.flat_bounds().expect("a model's state space is a box (checked when it was parsed)");
        Self {
            id: id.to_string(),
            action_space: model.action_space.clone(),
            state: vec![0.0; model.state_dim()],
            history: vec![0.0; model.state_dim() * model.history],
            previous: vec![0.0; model.state_dim()],
            clipped_action: Vec::new(),
            model,
            options,
            low,
            high,
            rng: NpRandom::new(0),
            horizon: 1,
            steps: 0,
            disagreement_sum: 0.0,
            scratch: Scratch::default(),
            predictions: Vec::new(),
        }
    }

    /// The longest logged episode: the time limit learned episodes run under.
    pub fn longest_horizon(&self) -> u32 {
        self.model.horizons.iter().copied().max().unwrap_or(1)
    }
}

impl Env for LearnedEnv {
    fn id(&self) -> &str {
        &self.id
    }
    fn observation_space(&self) -> &Space {
        &self.model.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) {
        if let Some(seed) = seed {
            self.rng = NpRandom::new(seed);
        }
        let episodes = self.model.horizons.len();
        let k = self.rng.integers(0, episodes as i64) as usize;
        let sd = self.model.state_dim();
        self.state.copy_from_slice(&self.model.start_states[k * sd..(k + 1) * sd]);
        self.horizon = self.model.horizons[k];
        self.history.iter_mut().for_each(|h| *h = 0.0);
        self.steps = 0;
        self.disagreement_sum = 0.0;
        obs.copy_from_slice(&self.state);
    }

    fn step(&mut self, action: &[f32], obs: &mut [f32]) -> Result<StepOutcome, EnvError> {
        if self.steps >= self.horizon {
            return Err(EnvError::NeedsReset { env: self.id.clone() });
        }
        self.action_space.check_action(action).map_err(|e| EnvError::InvalidAction { env: self.id.clone(), message: e.0 })?;
        let action: &[f32] = match &self.action_space {
            Space::Box { low, high, .. } => {
                self.clipped_action.clear();
                self.clipped_action.extend(action.iter().zip(low.iter().zip(high)).map(|(a, (l, h))| a.clamp(*l, *h)));
                &self.clipped_action
            }
            // A model's actions are Discrete or a vector (checked when it was parsed).
            Space::Discrete { .. } | Space::Dict { .. } => action,
        };
        let model = &self.model;
        let sd = model.state_dim();
        let members = model.num_members();
        model.predict(&self.state, &self.history, action, &mut self.scratch, &mut self.predictions);
        self.previous.copy_from_slice(&self.state);

        let mut disagreement = 0f64;
        for k in 0..sd {
            let (mean, std) = model.member_stats(&self.predictions, k);
            disagreement = disagreement.max(std / model.delta_std[k] as f64);
            self.state[k] = mean as f32;
        }
        if self.options.member == MemberChoice::Random {
            let m = self.rng.integers(0, members as i64) as usize;
            self.state.copy_from_slice(&self.predictions[m * sd..(m + 1) * sd]);
        }
        for k in 0..sd {
            if self.options.residual_noise {
                self.state[k] += (model.residual_std[k] as f64 * self.rng.box_muller_normal()) as f32;
            }
            self.state[k] = self.state[k].clamp(self.low[k], self.high[k]);
        }
        if !self.history.is_empty() {
            self.history.rotate_right(sd);
            for k in 0..sd {
                self.history[k] = self.state[k] - self.previous[k];
            }
        }
        self.steps += 1;
        self.disagreement_sum += disagreement;
        obs.copy_from_slice(&self.state);
        let reward = -self.options.disagreement_penalty * disagreement;
        Ok(StepOutcome { reward, terminated: false, truncated: self.steps >= self.horizon })
    }

    fn episode_metrics(&self) -> Vec<(&'static str, f64)> {
        vec![("model_disagreement", self.disagreement_sum / self.steps.max(1) as f64)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arch::Activation;
    use crate::dynamics::Dense;

    /// Two members on one state: next = s + a - 0.5 and next = s + a + 0.5
    /// (a one-layer net of zero weight and bias -0.25 / +0.25, delta_std 2).
    fn two_members() -> Arc<DynamicsModel> {
        let member = |bias: f32| vec![Dense { inputs: 2, outputs: 1, weight: vec![0.0, 0.5], bias: vec![bias] }];
        Arc::new(DynamicsModel {
            state_names: vec!["x".into()],
            observation_space: Space::vector(vec![0.0], vec![10.0]),
            action_space: Space::uniform_box(1, -1.0, 1.0),
            activation: Activation::Relu,
            history: 0,
            input_mean: vec![0.0, 0.0],
            input_std: vec![1.0, 1.0],
            delta_mean: vec![0.0],
            delta_std: vec![2.0],
            members: vec![member(-0.25), member(0.25)],
            start_states: vec![5.0],
            horizons: vec![3],
            residual_std: vec![0.0],
            source: "test".into(),
        })
    }

    #[test]
    fn mean_member_steps_penalty_and_horizon() {
        let options = LearnedOptions { disagreement_penalty: 2.0, member: MemberChoice::Mean, residual_noise: false };
        let mut env = LearnedEnv::new("learned:test", two_members(), options);
        let mut obs = [0f32];
        env.reset(Some(1), &mut obs);
        assert_eq!(obs, [5.0]);
        // Members at 5 + 1 -+ 0.5: mean 6, std 0.5, in delta_std units 0.25.
        let out = env.step(&[1.0], &mut obs).unwrap();
        assert_eq!(obs, [6.0]);
        assert!((out.reward + 0.5).abs() < 1e-6, "{out:?}");
        assert!(!out.truncated);
        // Actions are clipped to the logged range [-1, 1].
        env.step(&[3.0], &mut obs).unwrap();
        assert_eq!(obs, [7.0]);
        assert!(env.step(&[0.0], &mut obs).unwrap().truncated, "the logged horizon is 3");
        assert!(env.step(&[0.0], &mut obs).is_err());
        assert!((env.episode_metrics()[0].1 - 0.25).abs() < 1e-6);
    }

    #[test]
    fn random_member_lands_on_one_member_and_clamps() {
        let mut env = LearnedEnv::new("learned:test", two_members(), LearnedOptions::default());
        let mut obs = [0f32];
        env.reset(Some(2), &mut obs);
        env.step(&[1.0], &mut obs).unwrap();
        assert!(obs == [5.5] || obs == [6.5], "{obs:?}");
        // Clamped at the logged maximum, 10.
        for _ in 0..2 {
            env.step(&[1.0], &mut obs).unwrap();
        }
        env.reset(None, &mut obs);
        let mut high = two_members().as_ref().clone();
        high.start_states = vec![9.8];
        let mut env = LearnedEnv::new("learned:test", Arc::new(high), LearnedOptions::default());
        env.reset(Some(0), &mut obs);
        env.step(&[1.0], &mut obs).unwrap();
        assert_eq!(obs, [10.0]);
    }
}
