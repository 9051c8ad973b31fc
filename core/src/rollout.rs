//! Stepping a set of environments with one policy, batched: at every step the
//! observations of all environments still running go through the policy in
//! one call. Used by workers for rollout tasks and by the CLI to record demos.

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;

use crate::env::{Env, EnvError};
use crate::space::Space;
use crate::trajectory::Segment;

/// Something that picks actions for a batch of observations.
pub trait ActionSource {
    /// `observations` holds `n` rows of obs_dim; write `n` rows of the action
    /// space's flat dim into `actions`, and log pi(a|s) into `log_probs`.
    fn act(&mut self, observations: &[f32], n: usize, actions: &mut [f32], log_probs: &mut [f32]);
}

/// How much experience a rollout collects from each environment.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Budget {
    /// Exactly this many steps; an episode still running at the end is sent
    /// as a cut segment (neither terminated nor truncated).
    StepsPerEnv(u32),
    /// Exactly this many whole episodes; an environment that has finished
    /// its episodes stops stepping while the others go on.
    EpisodesPerEnv(u32),
}

/// Runs `envs` under `policy` until `budget` is spent, handing every finished
/// segment to `sink`. Environment i is first reset with `seed + i`; later
/// resets continue its random stream. Returns the number of env steps taken.
pub fn run(
    envs: &mut [Box<dyn Env>],
    seed: u64,
    budget: Budget,
    policy: &mut dyn ActionSource,
    sink: &mut dyn FnMut(Segment),
) -> Result<u64, EnvError> {
    run_until(envs, seed, budget, policy, sink, &|| false).map(|steps| steps.unwrap_or_default())
}

/// Longest sleep between two looks at `stop` while a real-time environment
/// waits for its next step: a stopped task on a slow clock lets go within it.
const STOP_POLL: std::time::Duration = std::time::Duration::from_millis(50);

/// [`run`] that looks at `stop` before every batch step (and while waiting
/// for a real-time step) and returns `Ok(None)` as soon as it is true:
/// a worker's task that the server took back.
pub fn run_until(
    envs: &mut [Box<dyn Env>],
    seed: u64,
    budget: Budget,
    policy: &mut dyn ActionSource,
    sink: &mut dyn FnMut(Segment),
    stop: &dyn Fn() -> bool,
) -> Result<Option<u64>, EnvError> {
    let mut cursor = EnvCursor::reset(envs, seed);
    continue_until(envs, &mut cursor, budget, policy, sink, stop)
}

/// Where a set of environments stands between two calls of
/// [`continue_until`]: each one's observation now, whether its next step
/// begins an episode, and whether it must be reset first (it ended its last
/// episode of an episodes budget, and was left as it was).
pub struct EnvCursor {
    obs: Vec<f32>,
    starts_episode: Vec<bool>,
    needs_reset: Vec<bool>,
}

impl EnvCursor {
    /// Resets environment i with `seed + i`.
    pub fn reset(envs: &mut [Box<dyn Env>], seed: u64) -> Self {
        let obs_dim = envs.first().map_or(0, |e| e.observation_space().flat_dim());
        let mut obs = vec![0f32; envs.len() * obs_dim];
        for (i, env) in envs.iter_mut().enumerate() {
            env.reset(Some(seed.wrapping_add(i as u64)), &mut obs[i * obs_dim..(i + 1) * obs_dim]);
        }
        Self { obs, starts_episode: vec![true; envs.len()], needs_reset: vec![false; envs.len()] }
    }
}

/// [`run_until`] from where `cursor` left the environments, without
/// resetting them: an actor's next stretch of steps continues its episodes
/// (their first segments then have `starts_episode` false).
pub fn continue_until(
    envs: &mut [Box<dyn Env>],
    cursor: &mut EnvCursor,
    budget: Budget,
    policy: &mut dyn ActionSource,
    sink: &mut dyn FnMut(Segment),
    stop: &dyn Fn() -> bool,
) -> Result<Option<u64>, EnvError> {
    let Some(first) = envs.first() else { return Ok(Some(0)) };
    let obs_dim = first.observation_space().flat_dim();
    let act_dim = first.action_space().flat_dim();
    let mut pacer = Pacer::new(first.real_time_step());
    let n = envs.len();
    let mut segments = open_segments(envs, cursor, obs_dim);
    let obs = &mut cursor.obs;
    let quota = match budget {
        Budget::StepsPerEnv(s) => s,
        Budget::EpisodesPerEnv(e) => e,
    };
    let mut left = vec![quota; n];
    let mut active: Vec<usize> = if quota == 0 { vec![] } else { (0..n).collect() };
    let mut batch_obs = Vec::with_capacity(n * obs_dim);
    let mut batch_actions = vec![0f32; n * act_dim];
    let mut batch_log_probs = vec![0f32; n];
    let mut steps = 0u64;

    while !active.is_empty() {
        pacer.wait(stop);
        if stop() {
            return Ok(None);
        }
        batch_obs.clear();
        for &i in &active {
            batch_obs.extend_from_slice(&obs[i * obs_dim..(i + 1) * obs_dim]);
        }
        let k = active.len();
        policy.act(&batch_obs, k, &mut batch_actions[..k * act_dim], &mut batch_log_probs[..k]);

        let mut still_active = Vec::with_capacity(k);
        for (j, &i) in active.iter().enumerate() {
            let action = &batch_actions[j * act_dim..(j + 1) * act_dim];
            let env_obs = &mut obs[i * obs_dim..(i + 1) * obs_dim];
            let segment = &mut segments[i];
            segment.observations.extend_from_slice(env_obs);
            segment.actions.extend_from_slice(action);
            segment.log_probs.push(batch_log_probs[j]);
            let out = envs[i].step(action, env_obs)?;
            segment.env_rewards.push(out.reward as f32);
            steps += 1;

            let mut keep_going = true;
            if out.done() {
                let episodes_left = matches!(budget, Budget::EpisodesPerEnv(_)).then_some(&mut left[i]);
                keep_going = finish_episode(envs[i].as_mut(), segment, env_obs, &out, episodes_left, sink);
                cursor.needs_reset[i] = !keep_going;
                cursor.starts_episode[i] = true;
            }
            if let Budget::StepsPerEnv(_) = budget {
                left[i] -= 1;
                if left[i] == 0 {
                    keep_going = false;
                    if !segments[i].is_empty() {
                        segments[i].final_observation = env_obs.to_vec();
                        sink(std::mem::take(&mut segments[i]));
                        cursor.starts_episode[i] = false;
                    }
                }
            }
            if keep_going {
                still_active.push(i);
            }
        }
        active = still_active;
    }
    Ok(Some(steps))
}

/// A fresh segment per environment, resetting first those `cursor` says
/// must be.
fn open_segments(envs: &mut [Box<dyn Env>], cursor: &mut EnvCursor, obs_dim: usize) -> Vec<Segment> {
    let mut segments = Vec::with_capacity(envs.len());
    for (i, env) in envs.iter_mut().enumerate() {
        if std::mem::take(&mut cursor.needs_reset[i]) {
            env.reset(None, &mut cursor.obs[i * obs_dim..(i + 1) * obs_dim]);
            cursor.starts_episode[i] = true;
        }
        segments.push(Segment { env_index: i as u32, starts_episode: cursor.starts_episode[i], ..Default::default() });
    }
    segments
}

/// Closes the episode an environment has just ended and hands it to
/// `sink`; with an episodes budget (`episodes_left`), counts it. Resets the
/// environment if it steps on; whether it does.
fn finish_episode(
    env: &mut dyn Env,
    segment: &mut Segment,
    env_obs: &mut [f32],
    out: &crate::env::StepOutcome,
    episodes_left: Option<&mut u32>,
    sink: &mut dyn FnMut(Segment),
) -> bool {
    segment.end_episode(env_obs, out, env);
    let fresh = Segment { env_index: segment.env_index, starts_episode: true, ..Default::default() };
    sink(std::mem::replace(segment, fresh));
    let keep_going = match episodes_left {
        Some(left) => {
            *left -= 1;
            *left > 0
        }
        None => true,
    };
    if keep_going {
        env.reset(None, env_obs);
    }
    keep_going
}

/// Real-time simulators: every batch step is due `pace` after the last.
struct Pacer {
    pace: Option<std::time::Duration>,
    started: std::time::Instant,
    ticks: u32,
}

impl Pacer {
    fn new(pace: Option<std::time::Duration>) -> Self {
        Self { pace, started: std::time::Instant::now(), ticks: 0 }
    }

    /// Sleeps until the next step is due, or until `stop`.
    fn wait(&mut self, stop: &dyn Fn() -> bool) {
        let Some(pace) = self.pace else { return };
        let due = self.started + pace * self.ticks;
        loop {
            let now = std::time::Instant::now();
            if due <= now || stop() {
                break;
            }
            std::thread::sleep((due - now).min(STOP_POLL));
        }
        self.ticks += 1;
    }
}

/// Uniformly random actions: the baseline of normalized returns.
pub struct RandomPolicy {
    space: Space,
    rng: Pcg64,
    /// The (constant) log-probability of every action: computed once, since
    /// benchmarks call `act` once per step.
    log_prob: f32,
}

impl RandomPolicy {
    /// Actions uniform over `space`, from a generator seeded with `seed`:
    /// indices 0..n of a discrete space; numbers within a box's bounds, or
    /// within [-1, 1] in a dimension with an infinite bound.
    pub fn new(space: Space, seed: u64) -> Self {
        // A dict is sampled as its flat box.
        let space = match space.flat_bounds() {
            Some((low, high)) => Space::vector(low, high),
            None => space,
        };
        let log_prob = match &space {
            Space::Discrete { n } => -(*n as f32).ln(),
            // Unbounded dimensions are sampled from the stand-in range
            // [-1, 1]; their density is then not well defined, so only
            // bounded dimensions enter the log-probability.
            Space::Box { low, high, .. } => {
                low.iter().zip(high).filter(|(l, h)| l.is_finite() && h.is_finite()).map(|(l, h)| -(h - l).ln()).sum()
            }
            Space::Dict { .. } => 0.0,
        };
        Self { space, rng: Pcg64::seed_from_u64(seed), log_prob }
    }
}

impl ActionSource for RandomPolicy {
    fn act(&mut self, _observations: &[f32], n: usize, actions: &mut [f32], log_probs: &mut [f32]) {
        log_probs[..n].fill(self.log_prob);
        match &self.space {
            Space::Discrete { n: choices } => {
                for a in &mut actions[..n] {
                    *a = self.rng.random_range(0..*choices) as f32;
                }
            }
            Space::Box { low, high, .. } => {
                let dim = low.len();
                for t in 0..n {
                    for d in 0..dim {
                        let (lo, hi) = if low[d].is_finite() && high[d].is_finite() { (low[d], high[d]) } else { (-1.0, 1.0) };
                        actions[t * dim + d] = self.rng.random_range(lo..=hi);
                    }
                }
            }
            Space::Dict { .. } => unreachable!("RandomPolicy::new flattens a dict"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::envs;

    fn cartpoles(n: usize) -> Vec<Box<dyn Env>> {
        (0..n).map(|_| envs::make("CartPole-v1", &Default::default()).unwrap()).collect()
    }

    #[test]
    fn steps_budget_gives_exact_steps_and_cut_segments() {
        let mut envs = cartpoles(3);
        let mut policy = RandomPolicy::new(Space::Discrete { n: 2 }, 0);
        let mut segments = vec![];
        let steps = run(&mut envs, 7, Budget::StepsPerEnv(50), &mut policy, &mut |s| segments.push(s)).unwrap();
        assert_eq!(steps, 150);
        assert_eq!(segments.iter().map(|s| s.len()).sum::<usize>(), 150);
        for env in 0..3 {
            let mine: Vec<_> = segments.iter().filter(|s| s.env_index == env).collect();
            assert_eq!(mine.iter().map(|s| s.len()).sum::<usize>(), 50);
            // Random CartPole episodes are short: some end inside 50 steps,
            // and the last piece is cut unless an episode ended exactly at 50.
            let last = mine.last().unwrap();
            assert!(last.terminated || !last.truncated);
            for s in &mine {
                assert!(s.validate(4, &Space::Discrete { n: 2 }).is_ok());
                assert_eq!(s.final_observation.len(), 4);
            }
            assert!(mine[0].starts_episode);
        }
    }

    #[test]
    fn continuing_in_stretches_is_one_long_run_cut_where_the_stretches_end() {
        let per_env = |segments: &[Segment], env: u32| -> Vec<f32> {
            segments.iter().filter(|s| s.env_index == env).flat_map(|s| s.observations.clone()).collect()
        };
        let mut long = vec![];
        let mut policy = RandomPolicy::new(Space::Discrete { n: 2 }, 3);
        run(&mut cartpoles(2), 7, Budget::StepsPerEnv(60), &mut policy, &mut |s| long.push(s)).unwrap();

        let mut envs = cartpoles(2);
        let mut cursor = EnvCursor::reset(&mut envs, 7);
        let mut policy = RandomPolicy::new(Space::Discrete { n: 2 }, 3);
        let mut stretches = vec![];
        for _ in 0..3 {
            let mut stretch = vec![];
            let steps = continue_until(&mut envs, &mut cursor, Budget::StepsPerEnv(20), &mut policy, &mut |s| stretch.push(s), &|| false);
            assert_eq!(steps.unwrap(), Some(40));
            stretches.push(stretch);
        }
        let joined: Vec<Segment> = stretches.concat();
        for env in 0..2 {
            assert_eq!(per_env(&joined, env), per_env(&long, env), "env {env}");
        }
        // A stretch's first segment of an env continues the episode the last
        // stretch cut, unless that one ended exactly at the cut.
        for (before, after) in stretches.iter().zip(&stretches[1..]) {
            for env in 0..2 {
                let last = before.iter().rfind(|s| s.env_index == env).unwrap();
                let next = after.iter().find(|s| s.env_index == env).unwrap();
                assert_eq!(next.starts_episode, last.terminated || last.truncated);
                if !next.starts_episode {
                    assert_eq!(next.observations[..4], last.final_observation[..]);
                }
            }
        }
    }

    #[test]
    fn episodes_budget_gives_whole_episodes_and_is_deterministic() {
        let collect = || {
            let mut envs = cartpoles(2);
            let mut policy = RandomPolicy::new(Space::Discrete { n: 2 }, 1);
            let mut segments = vec![];
            run(&mut envs, 11, Budget::EpisodesPerEnv(3), &mut policy, &mut |s| segments.push(s)).unwrap();
            segments
        };
        let a = collect();
        assert_eq!(a.len(), 6);
        assert!(a.iter().all(|s| s.is_complete_episode() && s.terminated));
        assert_eq!(a, collect());
    }

    #[test]
    fn truncated_lunar_lander_episodes_keep_their_final_observation() {
        let mut options = serde_json::Map::new();
        options.insert("continuous".into(), true.into());
        options.insert("max_episode_steps".into(), 10.into());
        let mut envs: Vec<Box<dyn Env>> = (0..2).map(|_| envs::make("LunarLander-v3", &options).unwrap()).collect();
        let space = envs[0].action_space().clone();
        let mut policy = RandomPolicy::new(space.clone(), 3);
        let mut segments = vec![];
        let steps = run(&mut envs, 5, Budget::StepsPerEnv(25), &mut policy, &mut |s| segments.push(s)).unwrap();
        assert_eq!(steps, 50);
        // 25 steps per env at a 10-step limit: two truncated episodes, then a cut piece.
        let truncated: Vec<_> = segments.iter().filter(|s| s.truncated).collect();
        assert_eq!(truncated.len(), 4);
        for s in &segments {
            assert!(s.validate(8, &space).is_ok());
        }
        for env in 0..2 {
            let mine: Vec<_> = segments.iter().filter(|s| s.env_index == env).collect();
            assert_eq!(mine.iter().map(|s| s.truncated).collect::<Vec<_>>(), [true, true, false]);
            for pair in mine.windows(2) {
                // The next episode starts from a fresh reset, not from the final observation.
                assert_eq!(pair[0].final_observation.len(), 8);
                assert_ne!(pair[0].final_observation[..], pair[1].observations[..8]);
                assert!(pair[1].starts_episode);
            }
        }
    }

    #[test]
    fn real_time_environments_are_paced_together_not_one_by_one() {
        // clock_speed 20: a 99 ms step is due every 4.95 ms of wall time.
        let mut options = serde_json::Map::new();
        options.insert("clock_speed".into(), 20.0.into());
        let timed = |n: usize| {
            let mut envs: Vec<Box<dyn Env>> = (0..n).map(|_| envs::make("uav-landing", &options).unwrap()).collect();
            let mut policy = RandomPolicy::new(envs[0].action_space().clone(), 1);
            let started = std::time::Instant::now();
            let mut episodes = vec![];
            run(&mut envs, 0, Budget::StepsPerEnv(40), &mut policy, &mut |s| episodes.push(s)).unwrap();
            assert!(episodes.iter().filter(|s| s.terminated).all(|s| s.episode_metrics.iter().any(|(k, _)| k == "success")));
            started.elapsed().as_secs_f64()
        };
        let one = timed(1);
        let many = timed(32);
        let due = 39.0 * 0.099 / 20.0;
        assert!(one >= due, "1 env: {one} s, steps due over {due} s");
        // 32 simulators on the same thread take about the time of one.
        assert!(many >= due && many < 1.5 * one.max(due), "32 envs: {many} s against {one} s for 1");
    }

    #[test]
    fn a_stopped_rollout_on_a_slow_clock_lets_go_within_a_poll() {
        // clock_speed 0.01: one step is due every 9.9 s of wall time, and
        // the task is stopped 100 ms in, while it waits for its second step.
        let mut options = serde_json::Map::new();
        options.insert("clock_speed".into(), 0.01.into());
        let mut envs: Vec<Box<dyn Env>> = vec![envs::make("uav-landing", &options).unwrap()];
        let mut policy = RandomPolicy::new(envs[0].action_space().clone(), 1);
        let started = std::time::Instant::now();
        let stop = || started.elapsed() > std::time::Duration::from_millis(100);
        let steps = run_until(&mut envs, 0, Budget::StepsPerEnv(10), &mut policy, &mut |_| {}, &stop).unwrap();
        assert_eq!(steps, None);
        let took = started.elapsed().as_secs_f64();
        assert!(took < 0.1 + 2.0 * STOP_POLL.as_secs_f64(), "stopped after {took} s");
    }
}
