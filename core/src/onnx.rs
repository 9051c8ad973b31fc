//! ONNX graphs of irl's networks, for running a learned policy where irl is
//! not: onnxruntime on a device, in a browser, in another language.
//!
//! tch cannot write ONNX (libtorch's exporter lives in PyTorch's Python
//! side), and irl's networks are small MLPs, so the graph is written here
//! from the weights file, with no libtorch: the lean client can export too.
//! The messages are the few of the ONNX schema (onnx/onnx.proto, IR
//! version 8) a graph of initializers and nodes needs, declared for prost
//! with the schema's field numbers; prost is in the tree for gRPC already,
//! so no ONNX crate (and no second protobuf runtime) is needed.
//!
//! [`policy_graph`] computes what the policy computes (python/irl/policy.py
//! is the same in numpy): the observation normalization, the MLP, and
//! - for `Discrete(n)` actions, `action` = argmax [batch] int64 and
//!   `log_probs` [batch, n];
//! - for `Box` actions, `action` [batch, d] (the mean clipped to the bounds;
//!   a squashed policy's center + half tanh(mean)), `mean` and `log_std`
//!   [batch, d] of the Gaussian (before the squash, for a squashed policy).
//!
//! [`reward_graph`] computes a learned reward (python/irl/policy.py's
//! `LearnedReward`): inputs `observation` and `action` (int64 [batch] for a
//! `Discrete` space, float32 [batch, d] for a `Box`), and for IQ-Learn's
//! r(s, a, s') also `next_observation` and `done` (float32 [batch], 1 where
//! the episode terminated); output `reward` float32 [batch].

use std::collections::HashMap;

use prost::Message;

use crate::arch::{Activation, EncoderArch, GailReward, PolicyArch, RewardArch};
use crate::safetensors_io::{TensorFile, TensorFileError};
use crate::space::Space;

/// The opset the graphs use: every operator here has had its present form
/// since opset 13; 17 is read by every onnxruntime since 1.11.
const OPSET: i64 = 17;
/// ONNX IR version 8 goes with opset 17.
const IR_VERSION: i64 = 8;
/// ONNX's TensorProto.DataType codes.
const FLOAT: i32 = 1;
const INT64: i32 = 7;

/// A policy file that cannot be written as ONNX.
#[derive(Debug, thiserror::Error)]
pub enum OnnxError {
    /// The file is not a policy file irl wrote: not safetensors, no arch, a
    /// tensor missing or of another shape.
    #[error(transparent)]
    File(#[from] TensorFileError),
    /// The file's "format" or "arch" metadata is not a policy's.
    #[error("{0}")]
    NotAPolicy(String),
}

/// `policy.safetensors` (weights and "arch" metadata, as `irl export`
/// writes it) as the bytes of an ONNX model with input `observation`
/// [batch, obs_dim] float32; outputs as the module says.
pub fn policy_graph(policy_file: &[u8]) -> Result<Vec<u8>, OnnxError> {
    let file = TensorFile::parse(policy_file)?;
    let (arch, metadata) = read_arch::<PolicyArch>(&file, "policy", "irl-policy/1")?;
    refuse_encoder(arch.encoder.as_ref())?;
    let mut graph = GraphBuilder::default();
    let out = graph.policy_head(&file, "", &arch, "observation")?;
    let outputs = match &arch.action_space {
        Space::Discrete { n } => graph.categorical(&out, *n),
        Space::Box { low, high, .. } => graph.gaussian(&file, &arch, &out, (low, high))?,
        other => return Err(OnnxError::NotAPolicy(format!("the arch's action space is {}, not Discrete or a Box", other.describe()))),
    };
    let inputs = vec![value_info("observation", FLOAT, arch.obs_dim)];
    Ok(graph.model("irl policy", inputs, outputs, metadata).encode_to_vec())
}

/// Networks with a convolutional encoder have no graph here yet.
fn refuse_encoder(encoder: Option<&EncoderArch>) -> Result<(), OnnxError> {
    match encoder {
        Some(encoder) => Err(OnnxError::NotAPolicy(format!(
            "its observation ({}) goes through a convolutional encoder, and ONNX export writes MLPs only",
            encoder.observation_space.describe()
        ))),
        None => Ok(()),
    }
}

/// The file's architecture, which its "format" must say is a `kind` file
/// (`format`), and the metadata the graph carries over (format and arch).
fn read_arch<T: serde::de::DeserializeOwned>(
    file: &TensorFile<'_>,
    kind: &str,
    format: &str,
) -> Result<(T, HashMap<String, String>), OnnxError> {
    let found = file.metadata("format")?;
    if found != format {
        return Err(OnnxError::NotAPolicy(format!("format '{found}': not a {kind} file ({format})")));
    }
    let arch_json = file.metadata("arch")?;
    let arch = serde_json::from_str(arch_json).map_err(|e| OnnxError::NotAPolicy(format!("its 'arch' metadata: {e}")))?;
    Ok((arch, HashMap::from([("arch".to_string(), arch_json.to_string()), ("format".to_string(), found.to_string())])))
}

/// `reward.safetensors` (the reward's networks and its "arch" metadata) as
/// the bytes of an ONNX model; inputs and output as the module says.
/// IQ-Learn's reward of continuous actions is refused: its soft value is an
/// average over random draws, not a function a graph can hold.
pub fn reward_graph(reward_file: &[u8]) -> Result<Vec<u8>, OnnxError> {
    let file = TensorFile::parse(reward_file)?;
    let (arch, metadata) = read_arch::<RewardArch>(&file, "reward", "irl-reward/1")?;
    match &arch {
        RewardArch::Gail { encoder, .. } => refuse_encoder(encoder.as_ref())?,
        RewardArch::IqLearn { policy, .. } => refuse_encoder(policy.encoder.as_ref())?,
        _ => {}
    }
    let (obs_dim, space) = (arch.obs_dim(), arch.action_space().clone());
    let mut graph = GraphBuilder::default();
    let mut inputs = vec![value_info("observation", FLOAT, obs_dim), action_input(&space)];
    let code = graph.action_code(&space);
    let reward = match &arch {
        RewardArch::Gail { activation, reward, absorbing_flag, .. } => {
            // DAC's flag input is 0 in every real state: its weights drop out.
            let logit = graph.reward_net(&file, "net", (&code, &space, obs_dim), usize::from(*absorbing_flag), *activation)?;
            graph.gail_reward(&logit, *reward)
        }
        RewardArch::Airl { state_only, activation, absorbing_gamma, .. } => {
            let code = if *state_only { None } else { Some((code.as_str(), &space)) };
            // As DAC's, an absorbing flag input is 0 in every real state.
            graph.airl_reward(&file, code, (obs_dim, usize::from(absorbing_gamma.is_some())), *activation)?
        }
        RewardArch::Gcl { activation, .. } => {
            let cost = graph.reward_net(&file, "cost", (&code, &space, obs_dim), 1, *activation)?;
            graph.node("Neg", &[&cost], vec![], "")
        }
        RewardArch::IqLearn { action_space: Space::Box { .. }, .. } => {
            return Err(OnnxError::NotAPolicy(
                "an iq_learn reward of continuous actions: its V(s) is an average over random draws of the policy, not a fixed function of the state, so it has no ONNX graph".into(),
            ));
        }
        RewardArch::IqLearn { policy, gamma, temperature, .. } => {
            inputs.extend([value_info("next_observation", FLOAT, obs_dim), value_info_batch("done", FLOAT, None)]);
            graph.iq_learn_reward(&file, policy, &code, (*gamma, *temperature))?
        }
    };
    graph.node("Identity", &[&reward], vec![], "reward");
    let outputs = vec![value_info_batch("reward", FLOAT, None)];
    Ok(graph.model("irl reward", inputs, outputs, metadata).encode_to_vec())
}

/// The `action` input: int64 indices of a Discrete space, float32 rows of a Box.
fn action_input(space: &Space) -> ValueInfoProto {
    match space {
        Space::Discrete { .. } => value_info_batch("action", INT64, None),
        other => value_info("action", FLOAT, other.flat_dim()),
    }
}

/// Nodes and initializers, named as they are added.
#[derive(Default)]
struct GraphBuilder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
}

impl GraphBuilder {
    /// A float32 constant of `dims`.
    fn constant(&mut self, name: &str, dims: &[usize], values: Vec<f32>) -> String {
        let name = format!("{name}:{}", self.initializers.len());
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: FLOAT,
            float_data: values,
            name: name.clone(),
            ..Default::default()
        });
        name
    }

    /// An int64 constant of `dims` (shapes and indices).
    fn constant_i64(&mut self, name: &str, values: Vec<i64>) -> String {
        let name = format!("{name}:{}", self.initializers.len());
        let dims = vec![values.len() as i64];
        self.initializers.push(TensorProto { dims, data_type: INT64, int64_data: values, name: name.clone(), ..Default::default() });
        name
    }

    /// A node of `op` on `inputs`, its one output named `output` (or after
    /// the node when empty).
    fn node(&mut self, op: &str, inputs: &[&str], attributes: Vec<AttributeProto>, output: &str) -> String {
        let output = if output.is_empty() { format!("{op}:{}", self.nodes.len()) } else { output.to_string() };
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| s.to_string()).collect(),
            output: vec![output.clone()],
            name: format!("{op}_{}", self.nodes.len()),
            op_type: op.to_string(),
            attribute: attributes,
        });
        output
    }

    /// clip((x - mean) / sqrt(var + 1e-8), -10, 10), as `RunningNorm`
    /// normalizes (the square root taken in f32, as libtorch takes it).
    /// The statistics are `{prefix}obs_norm.mean` and `.var`.
    fn normalized(&mut self, file: &TensorFile<'_>, prefix: &str, x: &str, obs_dim: usize) -> Result<String, OnnxError> {
        let mean = tensor_of(file, &format!("{prefix}obs_norm.mean"), &[obs_dim])?;
        let std = tensor_of(file, &format!("{prefix}obs_norm.var"), &[obs_dim])?.into_iter().map(|v| (v + 1e-8).sqrt()).collect();
        let mean = self.constant("obs_norm.mean", &[obs_dim], mean);
        let std = self.constant("obs_norm.std", &[obs_dim], std);
        let centered = self.node("Sub", &[x, &mean], vec![], "");
        let scaled = self.node("Div", &[&centered, &std], vec![], "");
        let (low, high) = (self.constant("clip_low", &[], vec![-10.0]), self.constant("clip_high", &[], vec![10.0]));
        Ok(self.node("Clip", &[&scaled, &low, &high], vec![], ""))
    }

    /// The policy network's output on `x`: its normalization when it has
    /// one, then `{prefix}net`; checked against the arch's widths.
    fn policy_head(&mut self, file: &TensorFile<'_>, prefix: &str, arch: &PolicyArch, x: &str) -> Result<String, OnnxError> {
        let mut x = x.to_string();
        if arch.normalize_observations {
            x = self.normalized(file, prefix, &x, arch.obs_dim)?;
        }
        let net = format!("{prefix}net");
        let (out, width) = self.mlp(file, &net, (x, arch.obs_dim), 0, arch.activation)?;
        let heads = match &arch.action_space {
            Space::Discrete { n } => *n,
            other if arch.state_dependent_std => 2 * other.flat_dim(),
            other => other.flat_dim(),
        };
        if width != heads {
            return Err(OnnxError::NotAPolicy(format!(
                "tensor '{net}.out.weight' has {width} outputs, the arch's action space needs {heads}"
            )));
        }
        Ok(out)
    }

    /// The network's encoding of `action`: one-hot float rows for a
    /// Discrete space (as `encode_actions`), the rows themselves for a Box.
    fn action_code(&mut self, space: &Space) -> String {
        match space {
            Space::Discrete { n } => {
                let depth = self.constant_i64("depth", vec![*n as i64]);
                let values = self.constant("one_hot_values", &[2], vec![0.0, 1.0]);
                self.node("OneHot", &["action", &depth, &values], vec![int_attribute("axis", -1)], "")
            }
            _ => "action".to_string(),
        }
    }

    /// A network of [normalized observation, action code] (GAIL's
    /// discriminator, GCL's cost), with `flag_inputs` inputs after those
    /// that are 0 for real states; its output as [batch].
    fn reward_net(
        &mut self,
        file: &TensorFile<'_>,
        net: &str,
        (code, space, obs_dim): (&str, &Space, usize),
        flag_inputs: usize,
        activation: Activation,
    ) -> Result<String, OnnxError> {
        let s = self.normalized(file, "", "observation", obs_dim)?;
        let x = self.node("Concat", &[&s, code], vec![int_attribute("axis", 1)], "");
        let (out, _) = self.mlp(file, net, (x, obs_dim + space.encoded_dim()), flag_inputs, activation)?;
        Ok(self.flat(&out))
    }

    /// GAIL's reward of the logit: softplus (-log(1 - D)), -softplus(-x)
    /// (log D), or the logit.
    fn gail_reward(&mut self, logit: &str, kind: GailReward) -> String {
        match kind {
            GailReward::NegLogOneMinusD => self.node("Softplus", &[logit], vec![], ""),
            GailReward::LogD => {
                let negated = self.node("Neg", &[logit], vec![], "");
                let softplus = self.node("Softplus", &[&negated], vec![], "");
                self.node("Neg", &[&softplus], vec![], "")
            }
            GailReward::Logit => logit.to_string(),
        }
    }

    /// AIRL's g(norm(s)), or g([norm(s), code]) when given the action code.
    fn airl_reward(
        &mut self,
        file: &TensorFile<'_>,
        code: Option<(&str, &Space)>,
        (obs_dim, flag_inputs): (usize, usize),
        activation: Activation,
    ) -> Result<String, OnnxError> {
        let s = self.normalized(file, "", "observation", obs_dim)?;
        let (x, width) = match code {
            Some((code, space)) => (self.node("Concat", &[&s, code], vec![int_attribute("axis", 1)], ""), obs_dim + space.encoded_dim()),
            None => (s, obs_dim),
        };
        let (out, _) = self.mlp(file, "g", (x, width), flag_inputs, activation)?;
        Ok(self.flat(&out))
    }

    /// IQ-Learn's r(s, a, s') = min Q(s, a) - γ (1 - done) V(s'), with
    /// V(s) = Σ_a π(a|s) (min Q(s, a) - α log π(a|s)), discrete actions.
    fn iq_learn_reward(
        &mut self,
        file: &TensorFile<'_>,
        policy: &PolicyArch,
        code: &str,
        (gamma, alpha): (f64, f64),
    ) -> Result<String, OnnxError> {
        let obs_dim = policy.obs_dim;
        let q = self.min_q(file, "observation", obs_dim)?;
        let chosen = self.node("Mul", &[&q, code], vec![], "");
        let q_sa = self.row_sum(&chosen);
        let next_q = self.min_q(file, "next_observation", obs_dim)?;
        let logits = self.policy_head(file, "policy.", policy, "next_observation")?;
        let log_pi = self.node("LogSoftmax", &[&logits], vec![int_attribute("axis", 1)], "");
        let pi = self.node("Exp", &[&log_pi], vec![], "");
        let alpha = self.constant("temperature", &[], vec![alpha as f32]);
        let entropy_term = self.node("Mul", &[&alpha, &log_pi], vec![], "");
        let soft = self.node("Sub", &[&next_q, &entropy_term], vec![], "");
        let weighted = self.node("Mul", &[&pi, &soft], vec![], "");
        let value = self.row_sum(&weighted);
        let one = self.constant("one", &[], vec![1.0]);
        let alive = self.node("Sub", &[&one, "done"], vec![], "");
        let gamma = self.constant("gamma", &[], vec![gamma as f32]);
        let discount = self.node("Mul", &[&alive, &gamma], vec![], "");
        let future = self.node("Mul", &[&discount, &value], vec![], "");
        Ok(self.node("Sub", &[&q_sa, &future], vec![], ""))
    }

    /// min(Q1, Q2) of every action, [batch, n]: the critics `q1`, `q2` on
    /// the raw observation `x`.
    fn min_q(&mut self, file: &TensorFile<'_>, x: &str, obs_dim: usize) -> Result<String, OnnxError> {
        let (q1, _) = self.mlp(file, "q1", (x.to_string(), obs_dim), 0, Activation::Relu)?;
        let (q2, _) = self.mlp(file, "q2", (x.to_string(), obs_dim), 0, Activation::Relu)?;
        Ok(self.node("Min", &[&q1, &q2], vec![], ""))
    }

    /// The sum of each row of a [batch, k] tensor, [batch].
    fn row_sum(&mut self, x: &str) -> String {
        let axes = self.constant_i64("axes", vec![1]);
        self.node("ReduceSum", &[x, &axes], vec![int_attribute("keepdims", 0)], "")
    }

    /// A [batch, 1] tensor as [batch].
    fn flat(&mut self, x: &str) -> String {
        let shape = self.constant_i64("shape", vec![-1]);
        self.node("Reshape", &[x, &shape], vec![], "")
    }

    /// `prefix`.layer0, .layer1, ... each followed by the activation, then
    /// `prefix`.out: Gemm with the weights [out, in] transposed, as
    /// nn::Linear stores them. Takes `x` of `width` columns, and leaves out
    /// the first layer's last `flag_inputs` columns (inputs that are 0 for
    /// real states: an absorbing-state flag); gives the output and its width.
    fn mlp(
        &mut self,
        file: &TensorFile<'_>,
        prefix: &str,
        (mut x, mut width): (String, usize),
        mut flag_inputs: usize,
        activation: Activation,
    ) -> Result<(String, usize), OnnxError> {
        let names = file.names();
        let layers = (0..).map(|i| format!("{prefix}.layer{i}")).take_while(|l| names.contains(&format!("{l}.weight")));
        for layer in layers.chain([format!("{prefix}.out")]).collect::<Vec<_>>() {
            let (shape, mut weight) = file.f32(&format!("{layer}.weight"))?;
            let [rows, mut cols] = shape[..] else {
                return Err(OnnxError::NotAPolicy(format!("tensor '{layer}.weight' has shape {shape:?}, not [out, in]")));
            };
            if cols != width + flag_inputs {
                return Err(OnnxError::NotAPolicy(format!(
                    "tensor '{layer}.weight' takes {cols} inputs where {} arrive",
                    width + flag_inputs
                )));
            }
            if flag_inputs > 0 {
                weight = weight.chunks(cols).flat_map(|row| row[..width].iter().copied()).collect();
                (cols, flag_inputs) = (width, 0);
            }
            width = rows;
            let bias = tensor_of(file, &format!("{layer}.bias"), &[rows])?;
            let (w, b) =
                (self.constant(&format!("{layer}.weight"), &[rows, cols], weight), self.constant(&format!("{layer}.bias"), &[rows], bias));
            x = self.node("Gemm", &[&x, &w, &b], vec![int_attribute("transB", 1)], "");
            if !layer.ends_with(".out") {
                x = self.node(if activation == Activation::Tanh { "Tanh" } else { "Relu" }, &[&x], vec![], "");
            }
        }
        Ok((x, width))
    }

    /// `action` (argmax) and `log_probs` of the logits `out`.
    fn categorical(&mut self, out: &str, n: usize) -> Vec<ValueInfoProto> {
        self.node("LogSoftmax", &[out], vec![int_attribute("axis", 1)], "log_probs");
        self.node("ArgMax", &[out], vec![int_attribute("axis", 1), int_attribute("keepdims", 0)], "action");
        vec![value_info_batch("action", INT64, None), value_info("log_probs", FLOAT, n)]
    }

    /// `action`, `mean` and `log_std` of the Gaussian head `out`.
    fn gaussian(
        &mut self,
        file: &TensorFile<'_>,
        arch: &PolicyArch,
        out: &str,
        (low, high): (&[f32], &[f32]),
    ) -> Result<Vec<ValueInfoProto>, OnnxError> {
        let d = low.len();
        let mean = if arch.state_dependent_std { self.columns(out, 0, d, "mean") } else { self.node("Identity", &[out], vec![], "mean") };
        if arch.state_dependent_std {
            let head = self.columns(out, d, 2 * d, "");
            let init = self.constant("init_log_std", &[], vec![arch.init_log_std as f32]);
            let shifted = self.node("Add", &[&head, &init], vec![], "");
            let (min, max) = (self.constant("log_std_min", &[], vec![-20.0]), self.constant("log_std_max", &[], vec![2.0]));
            self.node("Clip", &[&shifted, &min, &max], vec![], "log_std");
        } else {
            let log_std = self.constant("log_std", &[d], tensor_of(file, "log_std", &[d])?);
            let shape = self.node("Shape", &[&mean], vec![], "");
            self.node("Expand", &[&log_std, &shape], vec![], "log_std");
        }
        if arch.squash {
            let center = self.constant("center", &[d], low.iter().zip(high).map(|(l, h)| (l + h) / 2.0).collect());
            let half = self.constant("half_range", &[d], low.iter().zip(high).map(|(l, h)| (h - l) / 2.0).collect());
            let y = self.node("Tanh", &[&mean], vec![], "");
            let scaled = self.node("Mul", &[&half, &y], vec![], "");
            self.node("Add", &[&center, &scaled], vec![], "action");
        } else {
            // The environments clip an unsquashed action to the bounds.
            let (l, h) = (self.constant("low", &[d], low.to_vec()), self.constant("high", &[d], high.to_vec()));
            let below = self.node("Min", &[&mean, &h], vec![], "");
            self.node("Max", &[&below, &l], vec![], "action");
        }
        Ok(["action", "mean", "log_std"].into_iter().map(|name| value_info(name, FLOAT, d)).collect())
    }

    /// Columns [start, end) of the [batch, k] tensor `x`.
    fn columns(&mut self, x: &str, start: usize, end: usize, output: &str) -> String {
        let starts = self.constant_i64("starts", vec![start as i64]);
        let ends = self.constant_i64("ends", vec![end as i64]);
        let axes = self.constant_i64("axes", vec![1]);
        self.node("Slice", &[x, &starts, &ends, &axes], vec![], output)
    }

    /// The model: this graph with its inputs, outputs and metadata.
    fn model(self, name: &str, input: Vec<ValueInfoProto>, output: Vec<ValueInfoProto>, metadata: HashMap<String, String>) -> ModelProto {
        let mut metadata_props: Vec<_> = metadata.into_iter().map(|(key, value)| StringStringEntryProto { key, value }).collect();
        metadata_props.sort_by(|a, b| a.key.cmp(&b.key));
        ModelProto {
            ir_version: IR_VERSION,
            opset_import: vec![OperatorSetIdProto { domain: String::new(), version: OPSET }],
            producer_name: "irl".into(),
            producer_version: env!("CARGO_PKG_VERSION").into(),
            graph: Some(GraphProto { node: self.nodes, name: name.into(), initializer: self.initializers, input, output }),
            metadata_props,
        }
    }
}

/// The f32 tensor `name`, which must have `shape`.
fn tensor_of(file: &TensorFile<'_>, name: &str, shape: &[usize]) -> Result<Vec<f32>, OnnxError> {
    let (found, values) = file.f32(name)?;
    if found != shape {
        return Err(OnnxError::NotAPolicy(format!("tensor '{name}' has shape {found:?}, the arch says {shape:?}")));
    }
    Ok(values)
}

fn int_attribute(name: &str, value: i64) -> AttributeProto {
    AttributeProto { name: name.into(), i: value, r#type: ATTRIBUTE_INT }
}

/// A [batch, width] tensor of `elem_type`, the batch left free.
fn value_info(name: &str, elem_type: i32, width: usize) -> ValueInfoProto {
    value_info_batch(name, elem_type, Some(width))
}

/// A [batch] (or [batch, width]) tensor of `elem_type`.
fn value_info_batch(name: &str, elem_type: i32, width: Option<usize>) -> ValueInfoProto {
    let mut dim = vec![Dimension { value: Some(dimension::Value::DimParam("batch".into())) }];
    dim.extend(width.map(|w| Dimension { value: Some(dimension::Value::DimValue(w as i64)) }));
    ValueInfoProto {
        name: name.into(),
        r#type: Some(TypeProto { tensor_type: Some(TypeTensor { elem_type, shape: Some(TensorShapeProto { dim }) }) }),
    }
}

// ---------------------------------------------------------------------------
// The messages of onnx/onnx.proto that a graph of constants and nodes
// needs, with the schema's field numbers (fields irl does not write are
// left out: protobuf readers skip nothing they need).

/// AttributeProto.AttributeType.INT.
const ATTRIBUTE_INT: i32 = 2;

#[derive(Clone, PartialEq, prost::Message)]
struct ModelProto {
    #[prost(int64, tag = "1")]
    ir_version: i64,
    #[prost(string, tag = "2")]
    producer_name: String,
    #[prost(string, tag = "3")]
    producer_version: String,
    #[prost(message, optional, tag = "7")]
    graph: Option<GraphProto>,
    #[prost(message, repeated, tag = "8")]
    opset_import: Vec<OperatorSetIdProto>,
    #[prost(message, repeated, tag = "14")]
    metadata_props: Vec<StringStringEntryProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct OperatorSetIdProto {
    #[prost(string, tag = "1")]
    domain: String,
    #[prost(int64, tag = "2")]
    version: i64,
}

#[derive(Clone, PartialEq, prost::Message)]
struct StringStringEntryProto {
    #[prost(string, tag = "1")]
    key: String,
    #[prost(string, tag = "2")]
    value: String,
}

#[derive(Clone, PartialEq, prost::Message)]
struct GraphProto {
    #[prost(message, repeated, tag = "1")]
    node: Vec<NodeProto>,
    #[prost(string, tag = "2")]
    name: String,
    #[prost(message, repeated, tag = "5")]
    initializer: Vec<TensorProto>,
    #[prost(message, repeated, tag = "11")]
    input: Vec<ValueInfoProto>,
    #[prost(message, repeated, tag = "12")]
    output: Vec<ValueInfoProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct NodeProto {
    #[prost(string, repeated, tag = "1")]
    input: Vec<String>,
    #[prost(string, repeated, tag = "2")]
    output: Vec<String>,
    #[prost(string, tag = "3")]
    name: String,
    #[prost(string, tag = "4")]
    op_type: String,
    #[prost(message, repeated, tag = "5")]
    attribute: Vec<AttributeProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct AttributeProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(int64, tag = "3")]
    i: i64,
    #[prost(int32, tag = "20")]
    r#type: i32,
}

#[derive(Clone, PartialEq, prost::Message)]
struct TensorProto {
    #[prost(int64, repeated, tag = "1")]
    dims: Vec<i64>,
    #[prost(int32, tag = "2")]
    data_type: i32,
    #[prost(float, repeated, tag = "4")]
    float_data: Vec<f32>,
    #[prost(int64, repeated, tag = "7")]
    int64_data: Vec<i64>,
    #[prost(string, tag = "8")]
    name: String,
}

#[derive(Clone, PartialEq, prost::Message)]
struct ValueInfoProto {
    #[prost(string, tag = "1")]
    name: String,
    #[prost(message, optional, tag = "2")]
    r#type: Option<TypeProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct TypeProto {
    /// The `tensor_type` case of TypeProto's `value` oneof.
    #[prost(message, optional, tag = "1")]
    tensor_type: Option<TypeTensor>,
}

/// TypeProto.Tensor.
#[derive(Clone, PartialEq, prost::Message)]
struct TypeTensor {
    #[prost(int32, tag = "1")]
    elem_type: i32,
    #[prost(message, optional, tag = "2")]
    shape: Option<TensorShapeProto>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct TensorShapeProto {
    #[prost(message, repeated, tag = "1")]
    dim: Vec<Dimension>,
}

/// TensorShapeProto.Dimension.
#[derive(Clone, PartialEq, prost::Message)]
struct Dimension {
    #[prost(oneof = "dimension::Value", tags = "1, 2")]
    value: Option<dimension::Value>,
}

mod dimension {
    /// A dimension's size, or the name of a free one.
    #[derive(Clone, PartialEq, prost::Oneof)]
    pub(super) enum Value {
        #[prost(int64, tag = "1")]
        DimValue(i64),
        #[prost(string, tag = "2")]
        DimParam(String),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::safetensors_io::{Array, encode};

    /// A linear CartPole policy (4 inputs, 2 actions) of the given weight
    /// shape, with `format` as its format.
    fn policy_file(format: &str, weight_shape: [usize; 2]) -> Vec<u8> {
        let arch = PolicyArch {
            obs_dim: 4,
            action_space: Space::Discrete { n: 2 },
            hidden: vec![],
            activation: Activation::Tanh,
            state_dependent_std: false,
            init_log_std: 0.0,
            normalize_observations: false,
            squash: false,
            encoder: None,
        };
        let arch = serde_json::to_string(&arch).unwrap();
        let weight = vec![0.5f32; weight_shape[0] * weight_shape[1]];
        let bias = vec![0.0f32; weight_shape[0]];
        let metadata = HashMap::from([("format".to_string(), format.to_string()), ("arch".to_string(), arch)]);
        encode(
            &[("net.out.weight", weight_shape.to_vec(), Array::F32(&weight)), ("net.out.bias", vec![weight_shape[0]], Array::F32(&bias))],
            metadata,
        )
        .unwrap()
    }

    #[test]
    fn a_linear_discrete_policy_is_one_gemm_then_log_softmax_and_argmax() {
        let model = ModelProto::decode(&policy_graph(&policy_file("irl-policy/1", [2, 4])).unwrap()[..]).unwrap();
        let graph = model.graph.unwrap();
        let ops: Vec<&str> = graph.node.iter().map(|n| n.op_type.as_str()).collect();
        assert_eq!(ops, ["Gemm", "LogSoftmax", "ArgMax"]);
        assert_eq!(graph.node[0].input[0], "observation");
        assert_eq!(graph.output.iter().map(|o| o.name.as_str()).collect::<Vec<_>>(), ["action", "log_probs"]);
        assert_eq!(graph.initializer[0].dims, [2, 4]);
        assert_eq!((model.ir_version, model.opset_import[0].version), (IR_VERSION, OPSET));
    }

    #[test]
    fn files_that_are_not_a_fitting_policy_are_refused_naming_what() {
        let reward = policy_graph(&policy_file("irl-reward/1", [2, 4])).unwrap_err().to_string();
        assert!(reward.contains("format 'irl-reward/1'"), "{reward}");
        let inputs = policy_graph(&policy_file("irl-policy/1", [2, 5])).unwrap_err().to_string();
        assert!(inputs.contains("'net.out.weight' takes 5 inputs where 4 arrive"), "{inputs}");
        let outputs = policy_graph(&policy_file("irl-policy/1", [3, 4])).unwrap_err().to_string();
        assert!(outputs.contains("has 3 outputs, the arch's action space needs 2"), "{outputs}");
        assert!(policy_graph(b"not a file").unwrap_err().to_string().contains("not a safetensors file"));
        assert!(reward_graph(&policy_file("irl-policy/1", [2, 4])).unwrap_err().to_string().contains("not a reward file"));
    }

    #[test]
    fn an_iq_learn_reward_of_continuous_actions_has_no_graph_and_says_why() {
        let policy = PolicyArch {
            obs_dim: 3,
            action_space: Space::uniform_box(1, -2.0, 2.0),
            hidden: vec![],
            activation: Activation::Relu,
            state_dependent_std: true,
            init_log_std: 0.0,
            normalize_observations: false,
            squash: true,
            encoder: None,
        };
        let arch = RewardArch::IqLearn {
            obs_dim: 3,
            action_space: policy.action_space.clone(),
            critic_hidden: vec![],
            policy,
            gamma: 0.99,
            temperature: 0.1,
        };
        let metadata = HashMap::from([
            ("format".to_string(), "irl-reward/1".to_string()),
            ("arch".to_string(), serde_json::to_string(&arch).unwrap()),
        ]);
        let file = encode(&[("q1.out.bias", vec![1], Array::F32(&[0.0]))], metadata).unwrap();
        let error = reward_graph(&file).unwrap_err().to_string();
        assert!(error.contains("iq_learn reward of continuous actions") && error.contains("random draws"), "{error}");
    }
}
