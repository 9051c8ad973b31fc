//! Pilot logs flown elsewhere, as CSV, into a demo file: one row per step
//! with an `episode` id column, the 15 observation columns and the 2 action
//! columns of uav-landing, named as `irl_core::envs::uav_landing` names them
//! (a header row is required; other columns are ignored, order is free).
//!
//! Everything is checked before anything is written: a missing column, a
//! cell that is not a number, a NaN or infinity, an episode that resumes
//! after another began, or a one-row episode is refused with its row (1 is
//! the first row after the header) and column; the demo file is then written
//! atomically, so a bad log never leaves half a file. The reading is
//! irl_core::logs' (the product logs of dynamics jobs), with the
//! uav-landing column names as the schema.
//!
//! A log has no rewards or outcomes. Each step's reward is the environment's
//! distance term, minus the horizontal distance to the pad times the step's
//! length, computed from the observation; the landing bonus or crash penalty
//! cannot be known and is left out. The last row of an episode is its final
//! observation (its action columns are read but unused), and every episode
//! counts as terminated (a flight that ended on the ground).

use std::path::Path;

use irl_core::demos::Demos;
use irl_core::envs::uav_landing::{self, ACTION_NAMES, ACTION_SECONDS, OBS_DIM, OBSERVATION_NAMES};
use irl_core::logs::{LogFormat, LogSchema};

/// Reads and validates `csv_path`; returns the demos (nothing is written).
pub(crate) fn read_uav_log(csv_path: &Path) -> anyhow::Result<Demos> {
    let schema = LogSchema {
        path: csv_path.display().to_string(),
        episode: "episode".into(),
        states: OBSERVATION_NAMES.iter().map(|s| s.to_string()).collect(),
        actions: ACTION_NAMES.iter().map(|s| s.to_string()).collect(),
        timestamp: None,
        discrete_actions: None,
    };
    let logs = schema.read_as(csv_path, LogFormat::Csv)?;
    let probe = irl_core::envs::make(uav_landing::ID, &Default::default())?;
    let mut demos = Demos {
        env_id: uav_landing::ID.into(),
        observation_space: probe.observation_space().clone(),
        action_space: probe.action_space().clone(),
        episodes: vec![],
    };
    for (k, mut episode) in logs.episodes.into_iter().enumerate() {
        for (t, reward) in episode.env_rewards.iter_mut().enumerate() {
            let obs = &episode.observations[t * OBS_DIM..(t + 1) * OBS_DIM];
            *reward = (-(obs[12] as f64).hypot(obs[13] as f64) * ACTION_SECONDS) as f32;
        }
        (episode.terminated, episode.truncated) = (true, false);
        episode.validate(OBS_DIM, &demos.action_space).map_err(|e| anyhow::anyhow!("{}: episode {}: {e}", csv_path.display(), k + 1))?;
        demos.episodes.push(episode);
    }
    Ok(demos)
}
