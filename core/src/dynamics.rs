//! A fitted dynamics model: an ensemble of MLPs mapping (state, action) to
//! the change of state, with what a learned environment needs besides (the
//! logged start states and horizons, the state bounds). The server fits it
//! with libtorch (`irl_server::algo::dynamics`); stepping it is plain Rust
//! here, so workers run learned environments with no tensors per step.
//!
//! Logged states may not be Markov (air-purifier's emission is hidden): with
//! `history` h > 0 the model also sees the h previous state changes, which
//! carry what the state alone does not (how fast the VOC has been rising).
//!
//! Stored as safetensors: `member<i>.layer<j>.weight` ([out, in], as torch's
//! Linear) and `.bias`, the input and output normalizers, `start_states`
//! ([episodes, state_dim]) and `horizons`, with names and spaces as metadata.

use std::collections::HashMap;

use crate::arch::Activation;
use crate::safetensors_io::{self, Array, TensorFile, TensorFileError};
use crate::space::Space;

/// The `format` metadata of the model files this code writes and reads; a
/// file with any other is refused.
pub const FORMAT: &str = "irl-dynamics-v1";

/// Why a dynamics model cannot be read or written.
#[derive(Debug, thiserror::Error)]
pub enum ModelError {
    /// The safetensors layer failed: not a safetensors file, an array or
    /// metadata entry missing or of another dtype, or (writing) an array
    /// whose length does not fit its shape.
    #[error("dynamics model: {0}")]
    File(#[from] TensorFileError),
    /// A file or model that breaks the format: another `format`, bad
    /// metadata, sizes that do not chain, non-finite numbers, horizons that
    /// are not positive. [`DynamicsModel::load`] reports every parse error
    /// as this, prefixed with the path.
    #[error("dynamics model: {0}")]
    Invalid(String),
    /// Reading the file failed.
    #[error("dynamics model {path}: {source}")]
    Io {
        /// The file, as given.
        path: String,
        /// What the operating system reported.
        source: std::io::Error,
    },
}

/// One linear layer, `weight` row-major [outputs, inputs].
#[derive(Clone, Debug, PartialEq)]
pub struct Dense {
    /// Width of the layer's input.
    pub inputs: usize,
    /// Width of the layer's output: the rows of `weight`.
    pub outputs: usize,
    /// `outputs * inputs` numbers; row o holds the weights into output o.
    pub weight: Vec<f32>,
    /// `outputs` numbers, added to the product.
    pub bias: Vec<f32>,
}

impl Dense {
    fn forward(&self, x: &[f32], y: &mut Vec<f32>) {
        y.clear();
        for (row, b) in self.weight.chunks_exact(self.inputs).zip(&self.bias) {
            y.push(dot(row, x) + b);
        }
    }
}

/// A dot product over eight independent partial sums, which the compiler
/// turns into SIMD (a single running sum must be added in order, so it
/// cannot): 1.6x the steps per second of learned environments, whose time
/// then goes mostly to tanh (docs/BENCHMARKS.md).
fn dot(a: &[f32], b: &[f32]) -> f32 {
    const LANES: usize = 8;
    let mut sums = [0f32; LANES];
    let (a_chunks, b_chunks) = (a.chunks_exact(LANES), b.chunks_exact(LANES));
    let tail: f32 = a_chunks.remainder().iter().zip(b_chunks.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in a_chunks.zip(b_chunks) {
        for k in 0..LANES {
            sums[k] += x[k] * y[k];
        }
    }
    sums.iter().sum::<f32>() + tail
}

/// A fitted dynamics ensemble and what a learned environment needs besides.
/// Each member maps the normalized input [state, history, encoded action] to
/// a normalized state change z; its prediction of the next state is
/// state + delta_mean + delta_std * z. [`DynamicsModel::validate`] checks
/// that the parts' sizes agree.
#[derive(Clone, Debug, PartialEq)]
pub struct DynamicsModel {
    /// Names of the state numbers (the log's state columns).
    pub state_names: Vec<String>,
    /// The state's logged range (the logs' minimum and maximum): what a
    /// learned environment observes in and clamps its states to.
    pub observation_space: Space,
    /// The actions the model was fitted on: a discrete action enters the
    /// input one-hot, a box action as is (learned environments first clip
    /// it to these bounds).
    pub action_space: Space,
    /// The nonlinearity after each hidden layer of every member (none after
    /// the last layer).
    pub activation: Activation,
    /// Previous state changes the model sees besides the state (most recent
    /// first; zeros before an episode's first step).
    pub history: usize,
    /// Normalizers of the input [state, history, encoded action] and of the output
    /// (the state change), from the training transitions.
    pub input_mean: Vec<f32>,
    /// Standard deviation of each input number, which divides it once
    /// `input_mean` is subtracted (all positive).
    pub input_std: Vec<f32>,
    /// Mean state change per state number (state units), added back to
    /// every member's output.
    pub delta_mean: Vec<f32>,
    /// Standard deviation of the state change per state number (state
    /// units, all positive): scales the members' outputs back to state
    /// units, and is the unit of a learned environment's disagreement.
    pub delta_std: Vec<f32>,
    /// The ensemble: each member its layers, hidden ones followed by the
    /// activation.
    pub members: Vec<Vec<Dense>>,
    /// First states of the logged episodes (row-major) and their lengths in
    /// steps: where learned episodes start and when they end.
    pub start_states: Vec<f32>,
    /// Steps of each logged episode, one per start state, each at least 1:
    /// a learned episode begun from start state k is truncated after
    /// `horizons[k]` steps, and the longest is the environment's default
    /// TimeLimit.
    pub horizons: Vec<u32>,
    /// Held-out one-step error of the ensemble mean, per state number (state
    /// units): the noise a learned environment can add back.
    pub residual_std: Vec<f32>,
    /// Where the training logs came from.
    pub source: String,
}

/// Reusable buffers for stepping, so that stepping allocates nothing.
#[derive(Clone, Debug, Default)]
pub struct Scratch {
    input: Vec<f32>,
    a: Vec<f32>,
    b: Vec<f32>,
}

impl DynamicsModel {
    /// Numbers per state: one per state name.
    pub fn state_dim(&self) -> usize {
        self.state_names.len()
    }

    /// Members in the ensemble.
    pub fn num_members(&self) -> usize {
        self.members.len()
    }

    /// Width of each member's input: the state, the `history` previous
    /// state changes, and the encoded action (one-hot for a discrete space).
    pub fn input_dim(&self) -> usize {
        self.state_dim() * (1 + self.history) + self.action_space.encoded_dim()
    }

    /// Every member's predicted next state, `members * state_dim` numbers
    /// into `out`. `history` holds the `self.history` previous state
    /// changes, most recent first.
    pub fn predict(&self, state: &[f32], history: &[f32], action: &[f32], scratch: &mut Scratch, out: &mut Vec<f32>) {
        let sd = self.state_dim();
        debug_assert_eq!(history.len(), sd * self.history);
        scratch.input.clear();
        scratch.input.extend_from_slice(state);
        scratch.input.extend_from_slice(history);
        match self.action_space {
            Space::Discrete { n } => {
                let index = action[0] as usize;
                scratch.input.extend((0..n).map(|k| (k == index) as u8 as f32));
            }
            _ => scratch.input.extend_from_slice(action),
        }
        for ((x, m), s) in scratch.input.iter_mut().zip(&self.input_mean).zip(&self.input_std) {
            *x = (*x - m) / s;
        }
        out.clear();
        for layers in &self.members {
            scratch.a.clear();
            scratch.a.extend_from_slice(&scratch.input);
            for (j, layer) in layers.iter().enumerate() {
                layer.forward(&scratch.a, &mut scratch.b);
                if j + 1 < layers.len() {
                    match self.activation {
                        Activation::Tanh => scratch.b.iter_mut().for_each(|v| *v = v.tanh()),
                        Activation::Relu => scratch.b.iter_mut().for_each(|v| *v = v.max(0.0)),
                    }
                }
                std::mem::swap(&mut scratch.a, &mut scratch.b);
            }
            let columns = state[..sd].iter().zip(&self.delta_mean).zip(&self.delta_std).zip(&scratch.a);
            out.extend(columns.map(|(((s, mean), std), z)| s + mean + std * z));
        }
    }

    /// The ensemble's mean and standard deviation of state number `k` in
    /// `predictions` (as [`DynamicsModel::predict`] writes them).
    pub fn member_stats(&self, predictions: &[f32], k: usize) -> (f64, f64) {
        let (sd, n) = (self.state_dim(), self.num_members() as f64);
        let value = |m: usize| predictions[m * sd + k] as f64;
        let mean = (0..self.num_members()).map(value).sum::<f64>() / n;
        let var = (0..self.num_members()).map(|m| (value(m) - mean).powi(2)).sum::<f64>() / n;
        (mean, var.sqrt())
    }

    /// Checks that every part has the sizes the others imply.
    pub fn validate(&self) -> Result<(), ModelError> {
        let bad = |m: String| Err(ModelError::Invalid(m));
        let sd = self.state_dim();
        let input = self.input_dim();
        if sd == 0 || self.members.is_empty() {
            return bad("no state or no members".into());
        }
        if self.observation_space.is_discrete() {
            return bad("the state space must be a box".into());
        }
        if self.observation_space.flat_dim() != sd {
            return bad(format!("observation space {} for {sd} state names", self.observation_space.describe()));
        }
        for (name, v, n) in [
            ("input_mean", &self.input_mean, input),
            ("input_std", &self.input_std, input),
            ("delta_mean", &self.delta_mean, sd),
            ("delta_std", &self.delta_std, sd),
            ("residual_std", &self.residual_std, sd),
        ] {
            if v.len() != n || v.iter().any(|x| !x.is_finite()) {
                return bad(format!("{name}: {} numbers, {n} finite ones expected", v.len()));
            }
        }
        if self.input_std.iter().chain(&self.delta_std).any(|s| *s <= 0.0) {
            return bad("normalizer standard deviations must be positive".into());
        }
        for (i, layers) in self.members.iter().enumerate() {
            let mut width = input;
            for (j, layer) in layers.iter().enumerate() {
                if layer.inputs != width || layer.weight.len() != layer.inputs * layer.outputs || layer.bias.len() != layer.outputs {
                    return bad(format!("member {i} layer {j}: shapes do not chain"));
                }
                if layer.weight.iter().chain(&layer.bias).any(|x| !x.is_finite()) {
                    return bad(format!("member {i} layer {j}: non-finite weights"));
                }
                width = layer.outputs;
            }
            if width != sd {
                return bad(format!("member {i} outputs {width} numbers for {sd} states"));
            }
        }
        if self.horizons.is_empty() || self.start_states.len() != self.horizons.len() * sd || self.horizons.contains(&0) {
            return bad("start states and horizons: one start state and a positive horizon per logged episode".into());
        }
        Ok(())
    }

    /// The model as safetensors bytes, laid out as the module documentation
    /// says; [`DynamicsModel::from_bytes`] reads them back. The model is not
    /// validated first: a model without members panics here, and the first
    /// member's layer count is written as every member's.
    pub fn to_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let sd = self.state_dim();
        let layers: Vec<(String, String, &Dense)> = self
            .members
            .iter()
            .enumerate()
            .flat_map(|(i, layers)| {
                layers
                    .iter()
                    .enumerate()
                    .map(move |(j, layer)| (format!("member{i}.layer{j}.weight"), format!("member{i}.layer{j}.bias"), layer))
            })
            .collect();
        let horizons: Vec<i64> = self.horizons.iter().map(|&h| h as i64).collect();
        let mut arrays: Vec<(&str, Vec<usize>, Array<'_>)> = vec![
            ("input_mean", vec![self.input_mean.len()], Array::F32(&self.input_mean)),
            ("input_std", vec![self.input_std.len()], Array::F32(&self.input_std)),
            ("delta_mean", vec![sd], Array::F32(&self.delta_mean)),
            ("delta_std", vec![sd], Array::F32(&self.delta_std)),
            ("residual_std", vec![sd], Array::F32(&self.residual_std)),
            ("start_states", vec![self.horizons.len(), sd], Array::F32(&self.start_states)),
            ("horizons", vec![horizons.len()], Array::I64(&horizons)),
        ];
        for (weight, bias, layer) in &layers {
            arrays.push((weight, vec![layer.outputs, layer.inputs], Array::F32(&layer.weight)));
            arrays.push((bias, vec![layer.outputs], Array::F32(&layer.bias)));
        }
        let mut meta = HashMap::new();
        meta.insert("format".to_string(), FORMAT.to_string());
        meta.insert("state_names".to_string(), serde_json::to_string(&self.state_names).expect("names serialize"));
        meta.insert("observation_space".to_string(), serde_json::to_string(&self.observation_space).expect("space serializes"));
        meta.insert("action_space".to_string(), serde_json::to_string(&self.action_space).expect("space serializes"));
        meta.insert("activation".to_string(), serde_json::to_string(&self.activation).expect("activation serializes"));
        meta.insert("members".to_string(), self.members.len().to_string());
        meta.insert("history".to_string(), self.history.to_string());
        meta.insert("layers".to_string(), self.members[0].len().to_string());
        meta.insert("source".to_string(), self.source.clone());
        Ok(safetensors_io::encode(&arrays, meta)?)
    }

    /// Reads and validates a model file (a dynamics job's dynamics.safetensors).
    pub fn load(path: &std::path::Path) -> Result<Self, ModelError> {
        let bytes = std::fs::read(path).map_err(|source| ModelError::Io { path: path.display().to_string(), source })?;
        Self::from_bytes(&bytes).map_err(|e| ModelError::Invalid(format!("{}: {e}", path.display())))
    }

    /// Parses and validates a model file.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, ModelError> {
        let file = TensorFile::parse(bytes)?;
        let format = file.metadata("format")?;
        if format != FORMAT {
            return Err(ModelError::Invalid(format!("format '{format}' is not {FORMAT} (is this a dynamics job's dynamics.safetensors?)")));
        }
        let json = |key: &str| -> Result<serde_json::Value, ModelError> {
            serde_json::from_str(file.metadata(key)?).map_err(|e| ModelError::Invalid(format!("metadata '{key}': {e}")))
        };
        let parse = |v: serde_json::Value, key: &str| ModelError::Invalid(format!("metadata '{key}': {v}"));
        let state_names: Vec<String> =
            serde_json::from_value(json("state_names")?).map_err(|e| ModelError::Invalid(format!("state_names: {e}")))?;
        let observation_space: Space =
            serde_json::from_value(json("observation_space")?).map_err(|e| ModelError::Invalid(format!("observation_space: {e}")))?;
        let action_space: Space =
            serde_json::from_value(json("action_space")?).map_err(|e| ModelError::Invalid(format!("action_space: {e}")))?;
        let activation: Activation =
            serde_json::from_value(json("activation")?).map_err(|e| ModelError::Invalid(format!("activation: {e}")))?;
        let count = |key: &str| -> Result<usize, ModelError> {
            let v = json(key)?;
            v.as_u64().filter(|n| (1..=1000).contains(n)).map(|n| n as usize).ok_or_else(|| parse(v, key))
        };
        let (n_members, n_layers) = (count("members")?, count("layers")?);
        let history =
            json("history")?.as_u64().filter(|h| *h <= 64).ok_or_else(|| ModelError::Invalid("metadata 'history': at most 64".into()))?
                as usize;
        let vector = |name: &str| -> Result<Vec<f32>, ModelError> { Ok(file.f32(name)?.1) };
        let mut members = Vec::with_capacity(n_members);
        for i in 0..n_members {
            let mut layers = Vec::with_capacity(n_layers);
            for j in 0..n_layers {
                let (shape, weight) = file.f32(&format!("member{i}.layer{j}.weight"))?;
                if shape.len() != 2 {
                    return Err(ModelError::Invalid(format!("member{i}.layer{j}.weight: shape {shape:?} is not [out, in]")));
                }
                let bias = vector(&format!("member{i}.layer{j}.bias"))?;
                layers.push(Dense { inputs: shape[1], outputs: shape[0], weight, bias });
            }
            members.push(layers);
        }
        let (_, horizons) = file.i64("horizons")?;
        if horizons.iter().any(|&h| !(1..=u32::MAX as i64).contains(&h)) {
            return Err(ModelError::Invalid("horizons: must be positive".into()));
        }
        let model = DynamicsModel {
            state_names,
            observation_space,
            action_space,
            activation,
            history,
            input_mean: vector("input_mean")?,
            input_std: vector("input_std")?,
            delta_mean: vector("delta_mean")?,
            delta_std: vector("delta_std")?,
            members,
            start_states: vector("start_states")?,
            horizons: horizons.into_iter().map(|h| h as u32).collect(),
            residual_std: vector("residual_std")?,
            source: file.metadata("source")?.to_string(),
        };
        model.validate()?;
        Ok(model)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A one-member, one-layer model: next = s + 0.5 + 2 * (w . normalized input).
    fn tiny() -> DynamicsModel {
        DynamicsModel {
            state_names: vec!["x".into()],
            observation_space: Space::vector(vec![-10.0], vec![10.0]),
            action_space: Space::Discrete { n: 2 },
            activation: Activation::Tanh,
            history: 0,
            input_mean: vec![1.0, 0.0, 0.0],
            input_std: vec![2.0, 1.0, 1.0],
            delta_mean: vec![0.5],
            delta_std: vec![2.0],
            members: vec![vec![Dense { inputs: 3, outputs: 1, weight: vec![1.0, 0.0, 3.0], bias: vec![0.25] }]],
            start_states: vec![0.0, 1.0],
            horizons: vec![5, 7],
            residual_std: vec![0.1],
            source: "test.csv".into(),
        }
    }

    #[test]
    fn predicts_hand_computed_steps_and_round_trips() {
        let model = tiny();
        model.validate().unwrap();
        let (mut scratch, mut out) = (Scratch::default(), Vec::new());
        // s = 3, a = 1: input (3-1)/2 = 1, one-hot (0, 1); net = 1 + 3 + 0.25 = 4.25;
        // next = 3 + 0.5 + 2 * 4.25 = 12.
        model.predict(&[3.0], &[], &[1.0], &mut scratch, &mut out);
        assert_eq!(out, vec![12.0]);
        // s = 1, a = 0: input 0, one-hot (1, 0); net = 0.25; next = 1 + 0.5 + 0.5 = 2.
        model.predict(&[1.0], &[], &[0.0], &mut scratch, &mut out);
        assert_eq!(out, vec![2.0]);
        let back = DynamicsModel::from_bytes(&model.to_bytes().unwrap()).unwrap();
        assert_eq!(back, model);
    }

    #[test]
    fn inconsistent_models_are_refused() {
        let mut model = tiny();
        model.members[0][0].weight.pop();
        assert!(model.validate().unwrap_err().to_string().contains("member 0 layer 0"));
        let mut model = tiny();
        model.horizons = vec![5];
        assert!(model.validate().is_err());
        assert!(DynamicsModel::from_bytes(b"not a model").is_err());
    }
}
