//! Demonstration files: expert episodes in safetensors, readable from Python
//! with `safetensors.numpy.load_file` alone. The format is documented in
//! docs/DEMOS.md; in short, per-step arrays concatenated over episodes
//! (`observations`, `actions`, `next_observations`, `rewards`), per-episode
//! `episode_lengths` and `terminated`, and metadata naming the environment and
//! its spaces.

use std::collections::HashMap;
use std::path::Path;

use crate::safetensors_io::{self, Array, Region, RegionReader, TensorFile, TensorFileError};
use crate::space::Space;
use crate::trajectory::Segment;

/// The `format` metadata of the demo files this code writes and reads; a
/// file with any other is refused.
pub const FORMAT: &str = "irl-demos/1";
/// Per-episode metric arrays are named `episode_metric.<name>`.
pub const METRIC_PREFIX: &str = "episode_metric.";

/// Why a demo file cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// The safetensors layer failed: not a safetensors file, an array or
    /// metadata entry missing or of another dtype, or (writing) an array
    /// whose length does not fit its shape.
    #[error("demos: {0}")]
    File(#[from] TensorFileError),
    /// A safetensors file whose contents break the format: another
    /// `format`, unreadable spaces, inconsistent shapes, non-finite numbers,
    /// actions outside the action space, no episode, an empty one, or more
    /// than [`MAX_EPISODES`].
    #[error("demos: {0}")]
    Invalid(String),
    /// Reading or writing the file failed.
    #[error("demos: {path}: {source}")]
    Io {
        /// The file, as given.
        path: String,
        /// What the operating system reported.
        source: std::io::Error,
    },
}

/// Episodes a demo file may hold: each is a segment of its own in memory
/// (a few vectors: about 0.3 KB besides its numbers, measured in docs/DEMOS.md), so two million
/// one-step episodes would cost 0.6 GB for a 100 MB file.
pub const MAX_EPISODES: usize = 100_000;

/// Demonstrations in memory: whole episodes in one environment, with its
/// id and spaces, as a demo file holds them.
#[derive(Clone, Debug, PartialEq)]
pub struct Demos {
    /// The environment the episodes come from (metadata `env_id`), e.g.
    /// `CartPole-v1`; `logs:<file name>` for logs turned into demos
    /// ([`crate::logs::Logs::to_demos`]).
    pub env_id: String,
    /// The space of the episodes' observations (metadata, as JSON).
    pub observation_space: Space,
    /// The space of the episodes' actions (metadata, as JSON); reading
    /// checks every action against it.
    pub action_space: Space,
    /// Whole episodes; `log_probs` are those of the demonstrator when known,
    /// zeros otherwise.
    pub episodes: Vec<Segment>,
}

impl Demos {
    /// Numbers per observation: the observation space's `flat_dim`.
    pub fn obs_dim(&self) -> usize {
        self.observation_space.flat_dim()
    }

    /// Steps over all episodes.
    pub fn num_steps(&self) -> usize {
        self.episodes.iter().map(Segment::len).sum()
    }

    /// Each episode's undiscounted environment return, in episode order.
    pub fn returns(&self) -> Vec<f64> {
        self.episodes.iter().map(Segment::env_return).collect()
    }

    /// The mean of [`Demos::returns`]; 0 when there are no episodes.
    pub fn mean_return(&self) -> f64 {
        let r = self.returns();
        r.iter().sum::<f64>() / r.len().max(1) as f64
    }

    /// The demo file's bytes (docs/DEMOS.md): the per-step arrays
    /// concatenated over episodes (discrete actions as i64 indices),
    /// `episode_lengths` and `terminated` (an episode that did not terminate
    /// reads back as truncated), an `episode_metric.<name>` array for each
    /// metric of the first episode that every episode has, and the env id
    /// and spaces as metadata. Nothing is validated: zero episodes are
    /// written (and refused on reading); arrays that do not fit the spaces'
    /// shapes give [`DemoError::File`].
    pub fn to_bytes(&self) -> Result<Vec<u8>, DemoError> {
        let obs_dim = self.obs_dim();
        let act_dim = self.action_space.flat_dim();
        let n = self.num_steps();
        let mut observations = Vec::with_capacity(n * obs_dim);
        let mut next_observations = Vec::with_capacity(n * obs_dim);
        let mut actions = Vec::with_capacity(n * act_dim);
        let mut rewards = Vec::with_capacity(n);
        let mut log_probs = Vec::with_capacity(n);
        let mut lengths = Vec::with_capacity(self.episodes.len());
        let mut terminated = Vec::with_capacity(self.episodes.len());
        // A framed space's observations are written part by part instead.
        let framed = self.observation_space.has_frames().then(|| framed_observations(&self.observation_space, &self.episodes));
        for ep in &self.episodes {
            if framed.is_none() {
                observations.extend_from_slice(&ep.observations);
                next_observations.extend(ep.next_observations(obs_dim));
            }
            actions.extend_from_slice(&ep.actions);
            rewards.extend_from_slice(&ep.env_rewards);
            log_probs.extend_from_slice(&ep.log_probs);
            lengths.push(ep.len() as i64);
            terminated.push(ep.terminated as u8);
        }
        // Per-episode metrics, as `episode_metric.<name>` arrays, for the
        // names every episode has.
        let first_metrics = self.episodes.first().map_or(&[][..], |ep| ep.episode_metrics.as_slice());
        let metric_values: Vec<(String, Vec<f32>)> = first_metrics
            .iter()
            .filter_map(|(name, _)| {
                let values: Option<Vec<f32>> =
                    self.episodes.iter().map(|ep| ep.episode_metrics.iter().find(|(k, _)| k == name).map(|(_, v)| *v as f32)).collect();
                Some((format!("{METRIC_PREFIX}{name}"), values?))
            })
            .collect();
        let discrete_actions: Vec<i64> = actions.iter().map(|a| *a as i64).collect();
        let action_array = match self.action_space {
            Space::Discrete { .. } => ("actions", vec![n], Array::I64(&discrete_actions)),
            _ => ("actions", vec![n, act_dim], Array::F32(&actions)),
        };
        let mut arrays = match &framed {
            Some(parts) => parts.iter().map(|(name, shape, array)| (name.as_str(), shape.clone(), array.as_array())).collect(),
            None => vec![
                ("observations", vec![n, obs_dim], Array::F32(&observations)),
                ("next_observations", vec![n, obs_dim], Array::F32(&next_observations)),
            ],
        };
        arrays.extend([
            action_array,
            ("rewards", vec![n], Array::F32(&rewards)),
            ("log_probs", vec![n], Array::F32(&log_probs)),
            ("episode_lengths", vec![lengths.len()], Array::I64(&lengths)),
            ("terminated", vec![terminated.len()], Array::U8(&terminated)),
        ]);
        for (name, values) in &metric_values {
            arrays.push((name.as_str(), vec![values.len()], Array::F32(values)));
        }
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("env_id".to_string(), self.env_id.clone());
        meta.insert("observation_space".to_string(), serde_json::to_string(&self.observation_space).expect("space serializes"));
        meta.insert("action_space".to_string(), serde_json::to_string(&self.action_space).expect("space serializes"));
        Ok(safetensors_io::encode(&arrays, meta)?)
    }

    /// Parses and fully validates a demo file: shapes consistent, every
    /// number finite, every action inside the action space, at least one
    /// episode, no empty episode.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, DemoError> {
        Self::from_file(&TensorFile::parse(bytes)?)
    }

    fn from_file(file: &TensorFile<'_>) -> Result<Self, DemoError> {
        let (env_id, observation_space, action_space) = read_metadata(file)?;
        let (lengths, terminated) = read_episode_table(file)?;
        let n = total_steps(&lengths)?;
        let mut steps = Steps::read(file, (n, lengths.len()), &observation_space, &action_space)?;
        let metrics = read_metrics(file, lengths.len())?;
        let obs_dim = observation_space.flat_dim();
        // In bounds: the lengths sum to n, the arrays' first dimension.
        let mut spans = Vec::with_capacity(lengths.len());
        let mut start = 0usize;
        for len in &lengths {
            spans.push((start, start + len));
            start += len;
        }
        // Column by column, so that each column's vectors lie together in
        // the heap: a job that copies one into its tensors and frees it
        // gives those pages back whole (server/src/algo/batch.rs).
        let column = |c: &mut Column<'_>| spans.iter().map(|&(start, end)| c.rows(start, end)).collect::<Result<Vec<_>, _>>();
        let columns =
            [column(&mut steps.observations)?, column(&mut steps.actions)?, column(&mut steps.log_probs)?, column(&mut steps.rewards)?];
        // A framed file holds each episode's final observation; the other
        // layout, every step's next one.
        let framed = observation_space.has_frames();
        let finals = spans
            .iter()
            .enumerate()
            .map(|(i, &(_, end))| if framed { steps.next_observations.rows(i, i + 1) } else { steps.next_observations.rows(end - 1, end) })
            .collect::<Result<Vec<_>, _>>()?;
        let [observations, actions, log_probs, rewards] = columns.map(Vec::into_iter);
        let mut episodes = Vec::with_capacity(lengths.len());
        let per_episode = observations.zip(actions).zip(log_probs).zip(rewards).zip(finals);
        for (i, ((((observations, actions), log_probs), env_rewards), final_observation)) in per_episode.enumerate() {
            let episode = Segment {
                env_index: 0,
                observations,
                actions,
                log_probs,
                env_rewards,
                final_observation,
                terminated: terminated[i] != 0,
                truncated: terminated[i] == 0,
                starts_episode: true,
                episode_metrics: metrics.iter().map(|(name, values)| (name.clone(), values[i] as f64)).collect(),
            };
            episode.validate(obs_dim, &action_space).map_err(|e| DemoError::Invalid(format!("episode {i}: {e}")))?;
            episodes.push(episode);
        }
        Ok(Self { env_id, observation_space, action_space, episodes })
    }

    /// Reads the demo file at `path` and validates it as
    /// [`Demos::from_bytes`] does; [`DemoError::Io`] if it cannot be read.
    /// The file is read array by array, a window at a time, into the
    /// episodes: it is never held whole besides them (the server parses
    /// uploads this way).
    pub fn load(path: &Path) -> Result<Self, DemoError> {
        let io = |source| DemoError::Io { path: path.display().to_string(), source };
        let file = TensorFile::open(std::fs::File::open(path).map_err(io)?)?;
        Self::from_file(&file)
    }

    /// Writes atomically: a temporary file beside `path`, then a rename, so a
    /// crash never leaves half a demo file.
    pub fn save(&self, path: &Path) -> Result<(), DemoError> {
        let bytes = self.to_bytes()?;
        crate::write_atomically(path, &bytes).map_err(|source| DemoError::Io { path: path.display().to_string(), source })
    }
}

/// The steps' ([`STEPS`]) or the episodes' final ([`FINALS`]) observations
/// of one part of a framed space: `<prefix>.<key>`, or `<prefix>` for a
/// space that is one box.
fn part_name(prefix: &str, key: &str) -> String {
    if key.is_empty() { prefix.to_string() } else { format!("{prefix}.{key}") }
}

/// A framed file's arrays of the steps' observations, part by part.
const STEPS: &str = "observations";
/// A framed file's arrays of each episode's last observation.
const FINALS: &str = "final_observations";

/// An array to write, owned.
enum Owned {
    F32(Vec<f32>),
    U8(Vec<u8>),
}

impl Owned {
    fn as_array(&self) -> Array<'_> {
        match self {
            Owned::F32(v) => Array::F32(v),
            Owned::U8(v) => Array::U8(v),
        }
    }
}

/// A framed space's observations, part by part (a dict's keys, or the box
/// alone), in each part's dtype and shape: the steps' `observations.<key>`
/// and the episodes' `final_observations.<key>` (a step's next observation
/// is the following step's, so only each episode's last is written). A
/// 64x64x3 frame is 12 KB a step, not the 96 KB of two f32 copies.
fn framed_observations(space: &Space, episodes: &[Segment]) -> Vec<(String, Vec<usize>, Owned)> {
    let obs_dim = space.flat_dim();
    let steps: usize = episodes.iter().map(Segment::len).sum();
    let mut offset = 0;
    let mut arrays = Vec::new();
    for (key, part) in space.parts() {
        let (width, shape, bytes) = match part {
            Space::Box { shape, dtype, .. } => (part.flat_dim(), shape.clone(), *dtype == crate::space::Dtype::Uint8),
            other => (other.flat_dim(), vec![other.flat_dim()], false),
        };
        let rows = |flat: &[f32]| {
            flat.chunks_exact(obs_dim).flat_map(move |row| row[offset..offset + width].iter().copied()).collect::<Vec<f32>>()
        };
        let stepped: Vec<f32> = episodes.iter().flat_map(|ep| rows(&ep.observations)).collect();
        let finals: Vec<f32> = episodes.iter().flat_map(|ep| rows(&ep.final_observation)).collect();
        let owned = |values: Vec<f32>| {
            if bytes { Owned::U8(values.iter().map(|v| v.round().clamp(0.0, 255.0) as u8).collect()) } else { Owned::F32(values) }
        };
        arrays.push((part_name(STEPS, key), [vec![steps], shape.clone()].concat(), owned(stepped)));
        arrays.push((part_name(FINALS, key), [vec![episodes.len()], shape].concat(), owned(finals)));
        offset += width;
    }
    arrays
}

/// The file's format check, then its environment id and spaces.
fn read_metadata(file: &TensorFile<'_>) -> Result<(String, Space, Space), DemoError> {
    let format = file.metadata("format")?;
    if format != FORMAT {
        return Err(DemoError::Invalid(format!("format '{format}' is not {FORMAT}")));
    }
    let parse_space = |key: &str| -> Result<Space, DemoError> {
        let space: Space = serde_json::from_str(file.metadata(key)?).map_err(|e| DemoError::Invalid(format!("metadata '{key}': {e}")))?;
        let checked = match key {
            "action_space" => space.validate_action(crate::space::MAX_SPACE_ELEMENTS),
            _ => space.validate(crate::space::MAX_SPACE_ELEMENTS),
        };
        checked.map_err(|e| DemoError::Invalid(format!("metadata '{key}': {e}")))?;
        Ok(space)
    };
    Ok((file.metadata("env_id")?.to_string(), parse_space("observation_space")?, parse_space("action_space")?))
}

/// `episode_lengths` (each at least 1) and `terminated`, one per episode.
fn read_episode_table(file: &TensorFile<'_>) -> Result<(Vec<usize>, Vec<u8>), DemoError> {
    let (_, lengths) = file.i64("episode_lengths")?;
    let (_, terminated) = file.u8("terminated")?;
    if lengths.is_empty() {
        return Err(DemoError::Invalid("the file holds zero episodes".into()));
    }
    if terminated.len() != lengths.len() {
        return Err(DemoError::Invalid(format!("terminated has {} entries for {} episodes", terminated.len(), lengths.len())));
    }
    if lengths.len() > MAX_EPISODES {
        return Err(DemoError::Invalid(format!(
            "the file holds {} episodes; at most {MAX_EPISODES} (each costs the server about 0.3 KB beyond its numbers: join short ones)",
            lengths.len()
        )));
    }
    let lengths = lengths
        .iter()
        .enumerate()
        .map(|(i, &l)| match usize::try_from(l) {
            Ok(l) if l > 0 => Ok(l),
            _ => Err(DemoError::Invalid(format!("episode_lengths[{i}]: {l} (an episode has at least one step)"))),
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok((lengths, terminated))
}

/// The steps of all episodes together; refused if they overflow (a
/// crafted file's lengths could wrap around to match small arrays).
fn total_steps(lengths: &[usize]) -> Result<usize, DemoError> {
    lengths.iter().try_fold(0usize, |sum, &l| sum.checked_add(l)).ok_or_else(|| {
        DemoError::Invalid(format!("episode_lengths: the {} episodes' lengths add up to more than {} steps", lengths.len(), usize::MAX))
    })
}

/// A per-step array of the file, read episode by episode from its bytes
/// (the whole array is never copied out: the episodes are the one copy).
enum Column<'a> {
    F32 {
        bytes: RegionReader<'a>,
        width: usize,
    },
    /// Discrete actions, stored as i64 indices.
    I64(RegionReader<'a>),
    /// Frames, stored as bytes, `width` a row.
    U8 {
        bytes: RegionReader<'a>,
        width: usize,
    },
    /// A framed observation's parts, side by side in each row.
    Parts(Vec<(Column<'a>, usize)>),
    /// An optional array the file leaves out (`log_probs`).
    Zeros,
}

impl Column<'_> {
    /// Rows `start..end`, as f32.
    fn rows(&mut self, start: usize, end: usize) -> Result<Vec<f32>, TensorFileError> {
        Ok(match self {
            Column::F32 { bytes, width } => {
                let w = *width * 4;
                bytes.bytes(start * w..end * w)?.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect()
            }
            Column::I64(bytes) => bytes
                .bytes(start * 8..end * 8)?
                .chunks_exact(8)
                .map(|c| i64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
                .collect(),
            Column::U8 { bytes, width } => bytes.bytes(start * *width..end * *width)?.iter().map(|b| f32::from(*b)).collect(),
            Column::Parts(parts) => {
                let blocks = parts.iter_mut().map(|(c, w)| Ok((c.rows(start, end)?, *w))).collect::<Result<Vec<_>, TensorFileError>>()?;
                let mut rows = Vec::with_capacity(blocks.iter().map(|(b, _)| b.len()).sum());
                for r in 0..end - start {
                    for (block, w) in &blocks {
                        rows.extend_from_slice(&block[r * w..(r + 1) * w]);
                    }
                }
                rows
            }
            Column::Zeros => vec![0.0; end - start],
        })
    }
}

/// The per-step arrays, each checked to hold `n` steps.
struct Steps<'a> {
    observations: Column<'a>,
    actions: Column<'a>,
    next_observations: Column<'a>,
    rewards: Column<'a>,
    log_probs: Column<'a>,
}

impl<'a> Steps<'a> {
    fn read(file: &'a TensorFile<'_>, (n, episodes): (usize, usize), space: &Space, action_space: &Space) -> Result<Self, DemoError> {
        let obs_dim = space.flat_dim();
        let column = |region: Region<'a>, width: usize| Column::F32 { bytes: RegionReader::new(region), width };
        let (observations, next_observations) = match space.has_frames() {
            true => (framed_column(file, space, STEPS, n)?, framed_column(file, space, FINALS, episodes)?),
            false => {
                let (obs_shape, observations) = file.f32_region("observations")?;
                if obs_shape != [n, obs_dim] {
                    return Err(DemoError::Invalid(format!(
                        "observations have shape {obs_shape:?}, expected [{n}, {obs_dim}] ({n} steps of the {obs_dim}-dim observation space)"
                    )));
                }
                let (shape, next_observations) = file.f32_region("next_observations")?;
                expect_shape("next_observations", &shape, &[n, obs_dim])?;
                (column(observations, obs_dim), column(next_observations, obs_dim))
            }
        };
        let actions = match action_space {
            Space::Discrete { .. } => {
                let (shape, a) = file.i64_region("actions")?;
                expect_shape("actions", &shape, &[n])?;
                Column::I64(RegionReader::new(a))
            }
            _ => {
                let (shape, a) = file.f32_region("actions")?;
                expect_shape("actions", &shape, &[n, action_space.flat_dim()])?;
                column(a, action_space.flat_dim())
            }
        };
        let (shape, rewards) = file.f32_region("rewards")?;
        expect_shape("rewards", &shape, &[n])?;
        let log_probs = match file.f32_region("log_probs") {
            Ok((shape, lp)) => {
                expect_shape("log_probs", &shape, &[n])?;
                column(lp, 1)
            }
            Err(_) => Column::Zeros,
        };
        Ok(Self { observations, actions, next_observations, rewards: column(rewards, 1), log_probs })
    }
}

/// The column of a framed space's `<prefix>.<key>` arrays
/// or its `final_observations.<key>` ones (1), `rows` each, every part
/// checked to have its space's shape and dtype.
fn framed_column<'a>(file: &'a TensorFile<'_>, space: &Space, prefix: &str, rows: usize) -> Result<Column<'a>, DemoError> {
    let mut parts = Vec::new();
    for (key, part) in space.parts() {
        let name = part_name(prefix, key);
        let Space::Box { shape, dtype, .. } = part else {
            return Err(DemoError::Invalid(format!("observation_space: part '{key}' is {}, not a box", part.describe())));
        };
        let width = part.flat_dim();
        let (found, region) = match dtype {
            crate::space::Dtype::Uint8 => file.u8_region(&name)?,
            crate::space::Dtype::Float32 => file.f32_region(&name)?,
        };
        expect_shape(&name, &found, &[vec![rows], shape.clone()].concat())?;
        let bytes = RegionReader::new(region);
        let column = match dtype {
            crate::space::Dtype::Uint8 => Column::U8 { bytes, width },
            crate::space::Dtype::Float32 => Column::F32 { bytes, width },
        };
        parts.push((column, width));
    }
    Ok(Column::Parts(parts))
}

fn expect_shape(name: &str, shape: &[usize], want: &[usize]) -> Result<(), DemoError> {
    if shape != want {
        return Err(DemoError::Invalid(format!("{name} have shape {shape:?}, expected {want:?}")));
    }
    Ok(())
}

/// The `episode_metric.<name>` arrays, one value per episode, by name.
fn read_metrics(file: &TensorFile<'_>, episodes: usize) -> Result<Vec<(String, Vec<f32>)>, DemoError> {
    let mut metrics: Vec<(String, Vec<f32>)> = Vec::new();
    for name in file.names().into_iter().filter(|n| n.starts_with(METRIC_PREFIX)) {
        let (shape, values) = file.f32(&name)?;
        expect_shape(&name, &shape, &[episodes])?;
        metrics.push((name[METRIC_PREFIX.len()..].to_string(), values));
    }
    metrics.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(metrics)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn demos() -> Demos {
        let ep = |len: usize, offset: f32| Segment {
            env_index: 0,
            observations: (0..len * 2).map(|i| i as f32 + offset).collect(),
            actions: (0..len).map(|i| (i % 2) as f32).collect(),
            log_probs: vec![-0.1; len],
            env_rewards: vec![1.0; len],
            final_observation: vec![99.0, 98.0],
            terminated: offset == 0.0,
            truncated: offset != 0.0,
            starts_episode: true,
            episode_metrics: vec![("success".into(), (offset == 0.0) as u8 as f64), ("touchdown_error".into(), 0.25 + offset as f64)],
        };
        Demos {
            env_id: "Test-v0".into(),
            observation_space: Space::uniform_box(2, -1e3, 1e3),
            action_space: Space::Discrete { n: 2 },
            episodes: vec![ep(3, 0.0), ep(2, 0.5)],
        }
    }

    #[test]
    fn round_trip_keeps_everything() {
        let d = demos();
        let back = Demos::from_bytes(&d.to_bytes().unwrap()).unwrap();
        assert_eq!(back, d);
        assert_eq!(back.mean_return(), 2.5);
    }

    /// Two episodes of a camera (2x2 RGB frames) beside a 2-number state.
    fn camera_demos() -> Demos {
        let frame = Space::image(2, 2, 3);
        let space = Space::Dict { spaces: [("camera".to_string(), frame), ("state".to_string(), Space::uniform_box(2, -1.0, 1.0))].into() };
        let step = |t: usize| [(0..12).map(|p| ((t * 12 + p) % 256) as f32).collect::<Vec<f32>>(), vec![t as f32 * 0.1, -0.5]].concat();
        let episode = |from: usize, len: usize, terminated: bool| Segment {
            observations: (from..from + len).flat_map(step).collect(),
            actions: (0..len).map(|t| (t % 2) as f32).collect(),
            log_probs: vec![-0.7; len],
            env_rewards: vec![1.0; len],
            final_observation: step(from + len),
            terminated,
            truncated: !terminated,
            starts_episode: true,
            ..Default::default()
        };
        Demos {
            env_id: "uav-landing".into(),
            observation_space: space,
            action_space: Space::Discrete { n: 2 },
            episodes: vec![episode(0, 3, true), episode(7, 2, false)],
        }
    }

    #[test]
    fn frames_are_stored_as_bytes_part_by_part_and_read_back_whole() {
        let d = camera_demos();
        let bytes = d.to_bytes().unwrap();
        assert_eq!(Demos::from_bytes(&bytes).unwrap(), d);
        let file = TensorFile::parse(&bytes).unwrap();
        let (shape, pixels) = file.u8("observations.camera").unwrap();
        assert_eq!((shape, &pixels[..3], pixels[12]), (vec![5, 2, 2, 3], &[0, 1, 2][..], 12));
        assert_eq!(file.u8("final_observations.camera").unwrap().0, [2, 2, 2, 3], "one final frame an episode");
        assert_eq!(file.f32("observations.state").unwrap(), (vec![5, 2], vec![0.0, -0.5, 0.1, -0.5, 0.2, -0.5, 0.7, -0.5, 0.8, -0.5]));
        assert!(file.f32("observations").is_err() && file.f32("next_observations").is_err());
        // The same arrays under a space of wider frames: refused, naming the array.
        let mut meta = HashMap::new();
        meta.insert("format".into(), FORMAT.into());
        meta.insert("env_id".into(), "uav-landing".into());
        let wider = Space::Dict {
            spaces: [("camera".to_string(), Space::image(2, 3, 3)), ("state".to_string(), Space::uniform_box(2, -1.0, 1.0))].into(),
        };
        meta.insert("observation_space".into(), serde_json::to_string(&wider).unwrap());
        meta.insert("action_space".into(), serde_json::to_string(&Space::Discrete { n: 2 }).unwrap());
        let relabelled = safetensors_io::encode(
            &[
                ("observations.camera", vec![5, 2, 2, 3], Array::U8(&pixels)),
                ("final_observations.camera", vec![2, 2, 2, 3], Array::U8(&file.u8("final_observations.camera").unwrap().1)),
                ("observations.state", vec![5, 2], Array::F32(&file.f32("observations.state").unwrap().1)),
                ("final_observations.state", vec![2, 2], Array::F32(&file.f32("final_observations.state").unwrap().1)),
                ("actions", vec![5], Array::I64(&[0, 1, 0, 0, 1])),
                ("rewards", vec![5], Array::F32(&[1.0; 5])),
                ("episode_lengths", vec![2], Array::I64(&[3, 2])),
                ("terminated", vec![2], Array::U8(&[1, 0])),
            ],
            meta,
        )
        .unwrap();
        let err = Demos::from_bytes(&relabelled).unwrap_err().to_string();
        assert!(err.contains("observations.camera") && err.contains("[5, 2, 3, 3]"), "{err}");
    }

    #[test]
    fn rejects_empty_and_non_finite() {
        let mut d = demos();
        d.episodes.clear();
        assert!(Demos::from_bytes(&d.to_bytes().unwrap()).unwrap_err().to_string().contains("zero episodes"));
        let mut d = demos();
        d.episodes[1].observations[0] = f32::NAN;
        let err = Demos::from_bytes(&d.to_bytes().unwrap()).unwrap_err().to_string();
        assert!(err.contains("episode 1") && err.contains("observations[0]"), "{err}");
        assert!(Demos::from_bytes(b"\x08\0\0\0\0\0\0\0{}garbage").is_err());
    }

    #[test]
    fn a_file_of_more_episodes_than_the_bound_is_refused_naming_the_count() {
        let mut d = demos();
        let one_step = Segment {
            observations: vec![0.0; 2],
            actions: vec![0.0],
            log_probs: vec![0.0],
            env_rewards: vec![1.0],
            ..d.episodes[0].clone()
        };
        d.episodes = vec![one_step; MAX_EPISODES + 1];
        let err = Demos::from_bytes(&d.to_bytes().unwrap()).unwrap_err().to_string();
        assert!(err.contains(&format!("holds {} episodes; at most {MAX_EPISODES}", MAX_EPISODES + 1)), "{err}");
    }

    /// A file whose lengths wrap around to the steps its arrays hold
    /// (4 x 2^62 + 1 = 1 modulo 2^64) and whose arrays hold one step.
    pub(crate) fn overflowing_lengths_file() -> Vec<u8> {
        let big = 1i64 << 62;
        let lengths = [big, big, big, big + 1];
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("env_id".to_string(), "CartPole-v1".to_string());
        meta.insert("observation_space".to_string(), serde_json::to_string(&Space::uniform_box(2, -1e3, 1e3)).unwrap());
        meta.insert("action_space".to_string(), serde_json::to_string(&Space::Discrete { n: 2 }).unwrap());
        let arrays = [
            ("observations", vec![1, 2], Array::F32(&[0.0, 0.0])),
            ("actions", vec![1], Array::I64(&[0])),
            ("next_observations", vec![1, 2], Array::F32(&[0.0, 0.0])),
            ("rewards", vec![1], Array::F32(&[1.0])),
            ("episode_lengths", vec![4], Array::I64(&lengths)),
            ("terminated", vec![4], Array::U8(&[0, 0, 0, 1])),
        ];
        safetensors_io::encode(&arrays, meta).unwrap()
    }

    #[test]
    fn episode_lengths_that_overflow_are_refused_naming_the_field() {
        let err = Demos::from_bytes(&overflowing_lengths_file()).unwrap_err().to_string();
        assert!(err.contains("episode_lengths") && err.contains("add up to more than"), "{err}");
    }

    #[test]
    fn the_overflow_regression_seed_is_the_file_the_test_builds() {
        let seed = concat!(env!("CARGO_MANIFEST_DIR"), "/../tests/fuzz/regressions/demo_file/episode-lengths-overflow.safetensors");
        let bytes = std::fs::read(seed).unwrap_or_default();
        assert!(Demos::from_bytes(&bytes).unwrap_err().to_string().contains("episode_lengths"), "{seed}");
    }

    #[test]
    fn a_negative_or_zero_episode_length_is_refused_naming_its_index() {
        let mut d = demos();
        d.episodes[1].observations.clear();
        d.episodes[1].actions.clear();
        d.episodes[1].log_probs.clear();
        d.episodes[1].env_rewards.clear();
        d.episodes[1].final_observation.clear();
        let err = Demos::from_bytes(&d.to_bytes().unwrap()).unwrap_err().to_string();
        assert!(err.contains("episode_lengths[1]: 0"), "{err}");
    }

    fn load_bytes(bytes: &[u8]) -> Result<Demos, DemoError> {
        static NEXT: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let path = std::env::temp_dir().join(format!("irl-demos-load-{}-{n}.safetensors", std::process::id()));
        std::fs::write(&path, bytes).unwrap();
        let loaded = Demos::load(&path);
        let _ = std::fs::remove_file(&path);
        loaded
    }

    #[test]
    fn load_reads_from_disk_what_from_bytes_reads_from_memory() {
        // Long enough (2 x 200,000 steps of 2 floats) that every column
        // spans several of the reader's 1 MB windows.
        let mut d = demos();
        let long = |offset: f32| Segment {
            observations: (0..400_000).map(|i| (i % 1000) as f32 + offset).collect(),
            actions: (0..200_000).map(|i| (i % 2) as f32).collect(),
            log_probs: vec![-0.1; 200_000],
            env_rewards: vec![1.0; 200_000],
            ..d.episodes[0].clone()
        };
        d.episodes = vec![long(0.0), d.episodes[1].clone(), long(0.5)];
        let bytes = d.to_bytes().unwrap();
        assert_eq!(load_bytes(&bytes).unwrap(), d);
        assert_eq!(Demos::from_bytes(&bytes).unwrap(), d);
    }

    #[test]
    fn load_refuses_what_from_bytes_refuses_with_the_same_words() {
        let mut nan = demos();
        nan.episodes[1].observations[0] = f32::NAN;
        let valid = demos().to_bytes().unwrap();
        let files = [
            nan.to_bytes().unwrap(),
            overflowing_lengths_file(),
            b"\x08\0\0\0\0\0\0\0{}garbage".to_vec(),
            valid[..valid.len() - 3].to_vec(),
            valid[..5].to_vec(),
            [&(u64::MAX).to_le_bytes()[..], &valid[8..]].concat(),
        ];
        for bytes in files {
            let (memory, disk) = (Demos::from_bytes(&bytes).unwrap_err().to_string(), load_bytes(&bytes).unwrap_err().to_string());
            assert_eq!(memory, disk);
        }
    }
}
