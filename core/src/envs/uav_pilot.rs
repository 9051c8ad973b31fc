//! A scripted pilot for uav-landing with a person's imperfections, to make
//! demonstration sets where no person is at hand.
//!
//! It flies as a person with a stick would: look at where the pad is, want
//! to drift toward it (faster when far), lean the craft to get that drift,
//! and command roll and pitch rates to reach that lean. The imperfections,
//! drawn per episode or per step from the pilot's own seeded stream:
//! - reaction delay: it acts on what it saw 1-3 steps (0.1-0.3 s) ago;
//! - noisy corrections: Gaussian noise on every command;
//! - saturating corrections: commands never beyond ±`max_command`, and
//!   small ones are not made at all (a dead zone, as a thumb on a stick);
//! - occasional overshoot: in some episodes it is over-eager, with a higher
//!   drift gain for the whole approach.

use std::collections::VecDeque;

use crate::env::{Env, EnvError};
use crate::np_random::NpRandom;
use crate::trajectory::Segment;

use super::uav_landing::{GRAVITY, MAX_RATE, OBS_DIM};

/// The pilot's habits.
#[derive(Clone, Debug, PartialEq)]
pub struct PilotParams {
    /// Reaction delay, in steps, drawn uniformly per episode (inclusive).
    pub min_delay_steps: usize,
    /// The longest reaction delay, steps (default 3; at least `min_delay_steps`).
    pub max_delay_steps: usize,
    /// Wanted drift speed per metre to the pad (1/s), and its cap (m/s).
    pub drift_gain: f64,
    /// The fastest drift toward the pad it wants, m/s (default 1).
    pub max_drift_speed: f64,
    /// Lean per m/s² of wanted acceleration is 1/g; this many 1/s of
    /// acceleration per m/s of drift error.
    pub velocity_gain: f64,
    /// Largest lean the pilot asks for, rad.
    pub max_lean: f64,
    /// Rate command (rad/s) per rad of lean error.
    pub lean_gain: f64,
    /// Standard deviation of the noise on each command (in [-1, 1] units).
    pub command_noise: f64,
    /// Commands saturate here, and are dropped below the dead zone.
    pub max_command: f64,
    /// Commands smaller in magnitude than this, noise included, are dropped to 0 (default 0.05).
    pub dead_zone: f64,
    /// Chance that an episode is flown over-eagerly, and the drift gain's
    /// factor when it is.
    pub overshoot_chance: f64,
    /// The drift gain's factor in an over-eager episode (default 2).
    pub overshoot_factor: f64,
}

impl Default for PilotParams {
    fn default() -> Self {
        Self {
            min_delay_steps: 1,
            max_delay_steps: 3,
            drift_gain: 0.5,
            max_drift_speed: 1.0,
            velocity_gain: 1.0,
            max_lean: 0.3,
            lean_gain: 3.0,
            command_noise: 0.1,
            max_command: 0.8,
            dead_zone: 0.05,
            overshoot_chance: 0.25,
            overshoot_factor: 2.0,
        }
    }
}

/// A scripted pilot with its own seeded stream (see the module doc): call
/// `start_episode` at each reset, then `act` on every observation.
pub struct ScriptedPilot {
    /// Its habits; the per-episode delay and temperament are drawn from them at `start_episode`.
    pub params: PilotParams,
    rng: NpRandom,
    seen: VecDeque<[f32; OBS_DIM]>,
    delay: usize,
    drift_gain: f64,
}

impl ScriptedPilot {
    /// A pilot with `params`, drawing its imperfections from a stream seeded with
    /// `seed`. Call `start_episode` before its first `act`: until then it reacts
    /// with no delay and the plain drift gain.
    pub fn new(params: PilotParams, seed: u64) -> Self {
        Self { drift_gain: params.drift_gain, params, rng: NpRandom::new(seed), seen: VecDeque::new(), delay: 0 }
    }

    /// A new episode: a fresh delay and temperament.
    pub fn start_episode(&mut self) {
        let p = &self.params;
        self.delay = self.rng.integers(p.min_delay_steps as i64, p.max_delay_steps as i64 + 1) as usize;
        let eager = self.rng.random() < p.overshoot_chance;
        self.drift_gain = if eager { p.drift_gain * p.overshoot_factor } else { p.drift_gain };
        self.seen.clear();
    }

    fn command(&mut self, lean_wanted: f64, lean: f64) -> f32 {
        let p = &self.params;
        let rate = p.lean_gain * (lean_wanted - lean);
        let mut command = rate / MAX_RATE + p.command_noise * self.rng.box_muller_normal();
        if command.abs() < p.dead_zone {
            command = 0.0;
        }
        command.clamp(-p.max_command, p.max_command) as f32
    }

    /// The (roll, pitch) command for the newest observation `obs`.
    pub fn act(&mut self, obs: &[f32]) -> [f32; 2] {
        let mut frame = [0f32; OBS_DIM];
        frame.copy_from_slice(&obs[..OBS_DIM]);
        self.seen.push_back(frame);
        while self.seen.len() > self.delay + 1 {
            self.seen.pop_front();
        }
        // What it reacts to: the oldest frame it still holds (at the start,
        // before `delay` frames have passed, the first one).
        let o = self.seen[0];
        let (to_pad_x, to_pad_y) = (o[12] as f64, o[13] as f64);
        let (vx, vy) = (o[3] as f64, o[4] as f64);
        let (roll, pitch) = (o[6] as f64, o[7] as f64);
        let p = &self.params;
        let mut drift = [self.drift_gain * to_pad_x, self.drift_gain * to_pad_y];
        let speed = (drift[0] * drift[0] + drift[1] * drift[1]).sqrt();
        if speed > p.max_drift_speed {
            drift = drift.map(|d| d * p.max_drift_speed / speed);
        }
        let accel_x = p.velocity_gain * (drift[0] - vx);
        let accel_y = p.velocity_gain * (drift[1] - vy);
        // Pitch nose-down accelerates to +x; roll right-down to -y.
        let pitch_wanted = (accel_x / GRAVITY).atan().clamp(-p.max_lean, p.max_lean);
        let roll_wanted = (-accel_y / GRAVITY).atan().clamp(-p.max_lean, p.max_lean);
        [self.command(roll_wanted, roll), self.command(pitch_wanted, pitch)]
    }
}

/// Flies one whole episode of `env` (reset with `seed`) and returns it as a
/// demonstration segment (log-probabilities 0: the pilot has none).
pub fn fly_episode(env: &mut dyn Env, pilot: &mut ScriptedPilot, seed: u64) -> Result<Segment, EnvError> {
    fly(env, None, pilot, seed)
}

/// [`fly_episode`] on `env`'s true state, recording what `camera_env` (the
/// same options with a camera: the same flight, its camera's observations)
/// observed instead. The two are stepped with the same actions and stay in
/// step, as a camera changes only what is observed.
pub fn fly_camera_episode(env: &mut dyn Env, camera_env: &mut dyn Env, pilot: &mut ScriptedPilot, seed: u64) -> Result<Segment, EnvError> {
    fly(env, Some(camera_env), pilot, seed)
}

fn fly(env: &mut dyn Env, mut camera_env: Option<&mut dyn Env>, pilot: &mut ScriptedPilot, seed: u64) -> Result<Segment, EnvError> {
    let mut obs = vec![0f32; env.observation_space().flat_dim()];
    env.reset(Some(seed), &mut obs);
    let mut seen = match camera_env.as_deref_mut() {
        Some(camera) => {
            let mut frame = vec![0f32; camera.observation_space().flat_dim()];
            camera.reset(Some(seed), &mut frame);
            frame
        }
        None => obs.clone(),
    };
    pilot.start_episode();
    let mut episode = Segment { starts_episode: true, ..Default::default() };
    loop {
        let action = pilot.act(&obs);
        let before = seen.clone();
        let out = env.step(&action, &mut obs)?;
        match camera_env.as_deref_mut() {
            Some(camera) => {
                camera.step(&action, &mut seen)?;
            }
            None => seen.copy_from_slice(&obs),
        }
        episode.push_step(&before, &action, 0.0, out.reward);
        if out.done() {
            episode.end_episode(&seen, &out, camera_env.map_or(env, |c| c));
            return Ok(episode);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::trajectory::mean_episode_metrics;

    #[test]
    fn the_pilot_lands_often_but_not_always() {
        let mut options = serde_json::Map::new();
        options.insert("clock_speed".into(), 0.0.into());
        let mut env = crate::envs::make(super::super::uav_landing::ID, &options).unwrap();
        let mut pilot = ScriptedPilot::new(PilotParams::default(), 7);
        let episodes: Vec<Segment> = (0..100).map(|i| fly_episode(env.as_mut(), &mut pilot, 1000 + i).unwrap()).collect();
        let metrics = mean_episode_metrics(&episodes);
        let success = metrics["success"];
        let error = metrics["touchdown_error"];
        eprintln!("scripted pilot: success {success}, touchdown error {error}");
        assert!((0.5..0.95).contains(&success), "success rate {success}");
        assert!((0.1..1.0).contains(&error), "touchdown error {error}");
    }

    #[test]
    fn camera_demos_are_the_same_flights_seen_through_the_camera() {
        let options = |camera: bool| {
            let mut options = serde_json::Map::new();
            options.insert("clock_speed".into(), 0.0.into());
            if camera {
                options.insert("camera".into(), serde_json::json!({ "width": 16, "height": 16 }));
            }
            crate::envs::make(super::super::uav_landing::ID, &options).unwrap()
        };
        let (mut state, mut camera) = (options(false), options(true));
        let plain = fly_episode(state.as_mut(), &mut ScriptedPilot::new(PilotParams::default(), 3), 40).unwrap();
        let seen = fly_camera_episode(state.as_mut(), camera.as_mut(), &mut ScriptedPilot::new(PilotParams::default(), 3), 40).unwrap();
        assert_eq!((&seen.actions, &seen.env_rewards, &seen.episode_metrics), (&plain.actions, &plain.env_rewards, &plain.episode_metrics));
        let frame = 16 * 16 * 3;
        assert_eq!(seen.observations.len(), plain.len() * (frame + 10));
        // Row by row: the frame's pixels, then the state without position and pad.
        for (t, row) in seen.observations.chunks(frame + 10).enumerate() {
            assert!(row[..frame].iter().all(|p| p.fract() == 0.0 && (0.0..=255.0).contains(p)));
            assert_eq!(row[frame], plain.observations[t * 15 + 2], "step {t}: the height");
        }
    }
}

/// When a watching pilot takes the controls of uav-landing and gives them
/// back (mixed-initiative training): it takes over when the craft has
/// drifted more than `take_over_at` metres from the pad track (the
/// straight line, seen from above, from where the episode started to the
/// pad), and hands back once it is within `hand_back_at` again.
#[derive(Clone, Debug, PartialEq)]
pub struct Intervener {
    /// Distance from the track, m, beyond which it takes the controls.
    pub take_over_at: f64,
    /// Distance from the track, m, within which it gives them back (meant to be
    /// below `take_over_at`: the gap between them is the hysteresis).
    pub hand_back_at: f64,
    start: Option<(f64, f64)>,
    holding: bool,
}

impl Intervener {
    /// A watcher with these thresholds, in metres, not holding the controls; its
    /// first observation sets the track.
    pub fn new(take_over_at: f64, hand_back_at: f64) -> Self {
        Self { take_over_at, hand_back_at, start: None, holding: false }
    }

    /// A new episode: its first observation sets the track.
    pub fn start_episode(&mut self) {
        self.start = None;
        self.holding = false;
    }

    /// The horizontal distance (m) from the craft to the pad track.
    pub fn track_error(&mut self, obs: &[f32]) -> f64 {
        let (x, y) = (obs[0] as f64, obs[1] as f64);
        let (pad_x, pad_y) = (x + obs[12] as f64, y + obs[13] as f64);
        let (sx, sy) = *self.start.get_or_insert((x, y));
        let (tx, ty) = (pad_x - sx, pad_y - sy);
        let length2 = tx * tx + ty * ty;
        // The nearest point of the segment start -> pad.
        let along = if length2 > 1e-12 { (((x - sx) * tx + (y - sy) * ty) / length2).clamp(0.0, 1.0) } else { 1.0 };
        let (nx, ny) = (sx + along * tx, sy + along * ty);
        ((x - nx).powi(2) + (y - ny).powi(2)).sqrt()
    }

    /// Whether the pilot holds the controls at the step of `obs`.
    pub fn holds(&mut self, obs: &[f32]) -> bool {
        let error = self.track_error(obs);
        self.holding = if self.holding { error > self.hand_back_at } else { error > self.take_over_at };
        self.holding
    }
}

#[cfg(test)]
mod intervener_tests {
    use super::*;

    /// An observation of a craft at (x, y) with the pad at (pad_x, pad_y).
    fn at(x: f32, y: f32, pad: (f32, f32)) -> Vec<f32> {
        let mut obs = vec![0f32; OBS_DIM];
        (obs[0], obs[1], obs[12], obs[13]) = (x, y, pad.0 - x, pad.1 - y);
        obs
    }

    #[test]
    fn the_pilot_takes_over_off_the_track_and_hands_back_on_it() {
        let pad = (0.0, 0.0);
        let mut pilot = Intervener::new(1.0, 0.3);
        pilot.start_episode();
        // The track runs from (4, 0) to the pad along the x axis.
        assert!(!pilot.holds(&at(4.0, 0.0, pad)));
        assert!((pilot.track_error(&at(2.0, 0.5, pad)) - 0.5).abs() < 1e-9);
        assert!(!pilot.holds(&at(2.0, 0.9, pad)));
        assert!(pilot.holds(&at(2.0, 1.2, pad)), "1.2 m off the track");
        // Between the two thresholds it keeps the controls (hysteresis).
        assert!(pilot.holds(&at(1.5, 0.5, pad)));
        assert!(!pilot.holds(&at(1.0, 0.2, pad)), "back within 0.3 m");
        // Past the pad the track ends: the distance is to the pad itself.
        assert!((pilot.track_error(&at(-3.0, 4.0, pad)) - 5.0).abs() < 1e-9);
        // Behind the start likewise, to the start.
        assert!((pilot.track_error(&at(7.0, 4.0, pad)) - 5.0).abs() < 1e-9);
        // A new episode sets a new track.
        pilot.start_episode();
        assert!(!pilot.holds(&at(0.0, 4.0, pad)));
        assert!((pilot.track_error(&at(0.0, 2.0, pad))).abs() < 1e-9);
    }
}
