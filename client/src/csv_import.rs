//! Pilot logs flown elsewhere, as CSV, into a demo file: one row per step
//! with an `episode` id column, the 15 observation columns and the 2 action
//! columns of uav-landing, named as `irl_core::envs::uav_landing` names them
//! (a header row is required; other columns are ignored, order is free).
//!
//! Everything is checked before anything is written: a missing column, a
//! cell that is not a number, a NaN or infinity, an episode that resumes
//! after another began, or a one-row episode is refused with its row (1 is
//! the first row after the header) and column; the demo file is then written
//! atomically, so a bad log never leaves half a file.
//!
//! A log has no rewards or outcomes. Each step's reward is the environment's
//! distance term, minus the horizontal distance to the pad times the step's
//! length, computed from the observation; the landing bonus or crash penalty
//! cannot be known and is left out. The last row of an episode is its final
//! observation (its action columns are read but unused), and every episode
//! counts as terminated (a flight that ended on the ground).

use std::path::Path;

use anyhow::{bail, Context};
use irl_core::demos::Demos;
use irl_core::envs::uav_landing::{self, ACTION_NAMES, ACTION_SECONDS, OBSERVATION_NAMES, OBS_DIM};
use irl_core::Segment;

/// Reads and validates `csv_path`; returns the demos (nothing is written).
pub fn read_uav_log(csv_path: &Path) -> anyhow::Result<Demos> {
    let shown = csv_path.display();
    let mut reader = csv::ReaderBuilder::new().trim(csv::Trim::All).from_path(csv_path).with_context(|| format!("cannot read {shown}"))?;
    let header = reader.headers().with_context(|| format!("{shown}: cannot read the header row"))?.clone();
    let find = |name: &str| header.iter().position(|h| h == name);
    let wanted: Vec<&str> = std::iter::once("episode").chain(OBSERVATION_NAMES).chain(ACTION_NAMES).collect();
    let missing: Vec<&str> = wanted.iter().copied().filter(|name| find(name).is_none()).collect();
    if !missing.is_empty() {
        bail!("{shown}: missing columns: {} (a header row must name them all: {})", missing.join(", "), wanted.join(", "));
    }
    let columns: Vec<usize> = wanted.iter().map(|name| find(name).expect("checked above")).collect();

    let mut episodes: Vec<(String, Vec<[f32; OBS_DIM + 2]>)> = Vec::new();
    for (index, record) in reader.records().enumerate() {
        let row = index + 1;
        let record = record.with_context(|| format!("{shown}: row {row}: not a CSV row"))?;
        let cell = |k: usize| record.get(columns[k]).unwrap_or("");
        let id = cell(0).to_string();
        if id.is_empty() {
            bail!("{shown}: row {row}, column 'episode': empty");
        }
        let mut values = [0f32; OBS_DIM + 2];
        for (k, value) in values.iter_mut().enumerate() {
            let name = wanted[k + 1];
            let text = cell(k + 1);
            let parsed: f64 = text.parse().map_err(|_| anyhow::anyhow!("{shown}: row {row}, column '{name}': '{text}' is not a number"))?;
            if !parsed.is_finite() {
                bail!("{shown}: row {row}, column '{name}': {text} is not a finite number");
            }
            *value = parsed as f32;
        }
        match episodes.last_mut() {
            Some((last, rows)) if *last == id => rows.push(values),
            _ => {
                if episodes.iter().any(|(seen, _)| *seen == id) {
                    bail!("{shown}: row {row}, column 'episode': episode '{id}' resumes after another one began (rows of an episode must be contiguous)");
                }
                episodes.push((id, vec![values]));
            }
        }
    }
    if episodes.is_empty() {
        bail!("{shown}: no rows after the header");
    }

    let probe = irl_core::envs::make(uav_landing::ID, &Default::default())?;
    let mut demos = Demos { env_id: uav_landing::ID.into(), observation_space: probe.observation_space().clone(), action_space: probe.action_space().clone(), episodes: vec![] };
    for (id, rows) in episodes {
        if rows.len() < 2 {
            bail!("{shown}: episode '{id}' has one row; an episode needs a step and its final observation");
        }
        let (steps, last) = rows.split_at(rows.len() - 1);
        let mut episode = Segment { starts_episode: true, terminated: true, ..Default::default() };
        for values in steps {
            let distance = (values[12] as f64).hypot(values[13] as f64);
            episode.push_step(&values[..OBS_DIM], &values[OBS_DIM..], 0.0, -distance * ACTION_SECONDS);
        }
        episode.final_observation = last[0][..OBS_DIM].to_vec();
        episode.validate(OBS_DIM, &demos.action_space).map_err(|e| anyhow::anyhow!("{shown}: episode '{id}': {e}"))?;
        demos.episodes.push(episode);
    }
    Ok(demos)
}
