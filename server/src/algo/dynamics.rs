//! Dynamics fitting (`algo = "dynamics"`): an ensemble of MLPs trained on
//! logged transitions to predict the change of state from (state, action),
//! as PETS and MBPO fit theirs: each member on its own bootstrap resample of
//! the training transitions and from its own initialization, inputs and
//! outputs standardized, mean squared error, early stopping on held-out
//! episodes. All members train together as batched matrix products.
//!
//! Reported on the held-out episodes (never trained on): the one-step error
//! per state number, and the open-loop rollout error, starting from each
//! held-out episode's first state and replaying its logged actions through
//! the ensemble mean for `rollout_horizon` steps; it is the error that
//! matters once a policy acts in the model. Beside both, the error of
//! "persistence" (the state does not change), the baseline a model must
//! beat to be worth anything.

use crate::optim::Adam;
use std::collections::BTreeMap;
use std::io::Write;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use serde::Serialize;
use tch::{Device, Kind, Tensor, nn};

use irl_core::Segment;
use irl_core::demos::Demos;
use irl_core::dynamics::{Dense, DynamicsModel, Scratch};
use irl_core::nets::Activation;
use irl_jobfile::DynamicsConfig;

use super::AlgoError;

/// What the fit measured, written to summary.json.
#[derive(Clone, Debug, Serialize)]
pub(crate) struct DynamicsSummary {
    pub job_id: String,
    pub algo: &'static str,
    pub logs: String,
    pub train_episodes: usize,
    pub validation_episodes: usize,
    pub train_transitions: usize,
    pub validation_transitions: usize,
    pub epochs: usize,
    pub best_epoch: usize,
    pub train_seconds: f64,
    /// Held-out one-step root mean squared error per state number, in the
    /// state's units, of the ensemble mean and of persistence.
    pub one_step_rmse: BTreeMap<String, f64>,
    pub one_step_rmse_persistence: BTreeMap<String, f64>,
    /// The same divided by the state number's standard deviation over the
    /// logs (0: perfect; 1: no better than its mean).
    pub one_step_nrmse: BTreeMap<String, f64>,
    pub rollout_horizon: usize,
    /// Held-out open-loop rollout RMSE over steps 1..=horizon, and at the
    /// horizon (episodes at least that long), per state number.
    pub rollout_rmse: BTreeMap<String, f64>,
    pub rollout_rmse_at_horizon: BTreeMap<String, f64>,
    pub rollout_rmse_persistence: BTreeMap<String, f64>,
    /// The open-loop error of the training episodes' mean state at each
    /// step: the best a prediction from the time alone can do (where a
    /// hidden cause, such as what is being cooked, decides the trajectory,
    /// no open-loop model can beat it by much).
    pub rollout_rmse_step_mean: BTreeMap<String, f64>,
    pub rollout_nrmse: BTreeMap<String, f64>,
}

/// Transitions as network inputs [state, encoded action] and targets (the
/// state change), row-major.
struct Transitions {
    inputs: Vec<f32>,
    deltas: Vec<f32>,
    len: usize,
}

fn transitions(episodes: &[&Segment], demos: &Demos, history: usize) -> Transitions {
    let sd = demos.obs_dim();
    let (mut inputs, mut deltas, mut len) = (Vec::new(), Vec::new(), 0);
    let mut context = Vec::new();
    for ep in episodes {
        let next = ep.next_observations(sd);
        let ad = demos.action_space.flat_dim();
        for t in 0..ep.len() {
            let s = &ep.observations[t * sd..(t + 1) * sd];
            inputs.extend_from_slice(s);
            history_before(ep, t, sd, history, &mut context);
            inputs.extend_from_slice(&context);
            encode_action(&demos.action_space, &ep.actions[t * ad..(t + 1) * ad], &mut inputs);
            deltas.extend(next[t * sd..(t + 1) * sd].iter().zip(s).map(|(n, s)| n - s));
            len += 1;
        }
    }
    Transitions { inputs, deltas, len }
}

/// The `history` state changes before step t of an episode, most recent
/// first, zeros before its start.
fn history_before(ep: &Segment, t: usize, sd: usize, history: usize, out: &mut Vec<f32>) {
    out.clear();
    for back in 1..=history {
        if t >= back {
            let (a, b) =
                (&ep.observations[(t - back) * sd..(t - back + 1) * sd], &ep.observations[(t - back + 1) * sd..(t - back + 2) * sd]);
            out.extend(b.iter().zip(a).map(|(b, a)| b - a));
        } else {
            out.extend(std::iter::repeat_n(0.0, sd));
        }
    }
}

fn encode_action(space: &irl_core::Space, action: &[f32], out: &mut Vec<f32>) {
    match space {
        irl_core::Space::Discrete { n } => out.extend((0..*n).map(|k| (k == action[0] as usize) as u8 as f32)),
        _ => out.extend_from_slice(action),
    }
}

/// Column means and standard deviations of row-major `data` (std floored,
/// so constant columns pass through unscaled).
fn column_stats(data: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = (data.len() / width).max(1) as f64;
    let mut mean = vec![0f64; width];
    for row in data.chunks(width) {
        row.iter().enumerate().for_each(|(k, x)| mean[k] += *x as f64 / rows);
    }
    let mut var = vec![0f64; width];
    for row in data.chunks(width) {
        row.iter().enumerate().for_each(|(k, x)| var[k] += (*x as f64 - mean[k]).powi(2) / rows);
    }
    let std = var.iter().map(|v| if v.sqrt() < 1e-6 { 1.0 } else { v.sqrt() as f32 }).collect();
    (mean.into_iter().map(|m| m as f32).collect(), std)
}

fn standardize(data: &[f32], mean: &[f32], std: &[f32]) -> Vec<f32> {
    let w = mean.len();
    data.iter().enumerate().map(|(i, x)| (x - mean[i % w]) / std[i % w]).collect()
}

/// A tensor of `shape` drawn from U(-bound, bound) by `rng`.
fn uniform(shape: &[usize], bound: f64, rng: &mut Pcg64) -> Tensor {
    let n: usize = shape.iter().product();
    let values: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..bound) as f32).collect();
    let dims: Vec<i64> = shape.iter().map(|d| *d as i64).collect();
    Tensor::from_slice(&values).view(dims.as_slice())
}

/// The ensemble as stacked weights: layer j is [E, in, out] and [E, 1, out],
/// so one batched product runs every member.
struct Ensemble {
    layers: Vec<(Tensor, Tensor)>,
    activation: Activation,
}

impl Ensemble {
    fn new(
        root: &nn::Path,
        members: usize,
        input: usize,
        hidden: &[usize],
        output: usize,
        activation: Activation,
        init: &mut Pcg64,
    ) -> Self {
        let widths: Vec<usize> = std::iter::once(input).chain(hidden.iter().copied()).chain(std::iter::once(output)).collect();
        let layers = widths
            .windows(2)
            .enumerate()
            .map(|(j, w)| {
                // torch.nn.Linear's default, U(-1/sqrt(in), 1/sqrt(in)),
                // drawn from the job's own generator.
                let bound = 1.0 / (w[0] as f64).sqrt();
                let layer = root / format!("layer{j}");
                let weight = layer.var_copy("weight", &uniform(&[members, w[0], w[1]], bound, init));
                let bias = layer.var_copy("bias", &uniform(&[members, 1, w[1]], bound, init));
                (weight, bias)
            })
            .collect();
        Self { layers, activation }
    }

    /// [E, B, in] -> [E, B, out].
    fn forward(&self, x: &Tensor) -> Tensor {
        let mut h = x.shallow_clone();
        for (j, (w, b)) in self.layers.iter().enumerate() {
            h = h.bmm(w) + b;
            if j + 1 < self.layers.len() {
                h = match self.activation {
                    Activation::Tanh => h.tanh(),
                    Activation::Relu => h.relu(),
                };
            }
        }
        h
    }

    fn snapshot(&self) -> Vec<(Tensor, Tensor)> {
        self.layers.iter().map(|(w, b)| (w.detach().copy(), b.detach().copy())).collect()
    }

    /// Member e's layers as plain row-major [out, in] matrices.
    fn export(weights: &[(Tensor, Tensor)], members: usize) -> Vec<Vec<Dense>> {
        (0..members as i64)
            .map(|e| {
                weights
                    .iter()
                    .map(|(w, b)| {
                        let w = w.get(e).transpose(0, 1).contiguous();
                        let (outputs, inputs) = (w.size()[0] as usize, w.size()[1] as usize);
                        let weight = Vec::<f32>::try_from(w.view([-1])).expect("float weights");
                        let bias = Vec::<f32>::try_from(b.get(e).view([-1])).expect("float biases");
                        Dense { inputs, outputs, weight, bias }
                    })
                    .collect()
            })
            .collect()
    }
}

/// The fitted model, its measurements, the per-epoch losses (train,
/// validation) and the logged-vs-predicted rollouts of `plot_episodes`
/// held-out episodes (CSV text).
pub(crate) struct Fit {
    pub model: DynamicsModel,
    pub summary: DynamicsSummary,
    pub losses: Vec<(f64, f64)>,
    pub rollouts_csv: String,
}

/// Fits the ensemble on `demos` (logged episodes, as the client uploads
/// them), `state_names` naming the state numbers. `progress(epoch, train,
/// validation)` after each epoch; `cancelled()` is polled between epochs
/// (None: cancelled).
pub(crate) fn fit(
    cfg: &DynamicsConfig,
    demos: &Demos,
    state_names: Vec<String>,
    seed: u64,
    progress: impl FnMut(usize, f64, f64),
    cancelled: impl Fn() -> bool,
) -> Result<Option<Fit>, AlgoError> {
    let started = std::time::Instant::now();
    if demos.episodes.len() < 2 {
        return Err(AlgoError::NoData("logs: at least 2 episodes are needed (one to fit, one to hold out)".into()));
    }
    let mut rng = Pcg64::seed_from_u64(seed);
    let (training, validation) = split_episodes(demos, cfg.validation_fraction, &mut rng);
    let data = Standardized::new(cfg, demos, &training, &validation);
    let Some(trained) = train_ensemble(cfg, &data, seed, &mut rng, progress, cancelled)? else { return Ok(None) };
    let sd = demos.obs_dim();
    let mut model = DynamicsModel {
        state_names: state_names.clone(),
        observation_space: demos.observation_space.clone(),
        action_space: demos.action_space.clone(),
        activation: cfg.activation,
        history: cfg.history,
        input_mean: data.input_mean.clone(),
        input_std: data.input_std.clone(),
        delta_mean: data.delta_mean.clone(),
        delta_std: data.delta_std.clone(),
        members: Ensemble::export(&trained.weights, cfg.ensemble),
        start_states: demos.episodes.iter().flat_map(|ep| ep.observations[..sd].iter().copied()).collect(),
        horizons: demos.episodes.iter().map(|ep| ep.len() as u32).collect(),
        residual_std: vec![0.0; sd],
        source: demos.env_id.clone(),
    };
    model.validate().map_err(|e| AlgoError::NoData(format!("the fitted model: {e}")))?;
    // Measurements on the held-out episodes, with the model as workers step it.
    let errors = held_out_errors(&model, &validation, &training, demos, cfg.rollout_horizon);
    model.residual_std = errors.one_step.iter().map(|v| v.sqrt() as f32).collect();
    let counts =
        Counts { train_episodes: training.len(), validation_episodes: validation.len(), train: data.train_len, valid: data.valid_len };
    let mut summary = summarize(cfg, demos, &state_names, &errors, &trained, counts);
    summary.train_seconds = started.elapsed().as_secs_f64();
    let rollouts_csv = rollouts_csv(&model, &validation[..cfg.plot_episodes.min(validation.len())], demos);
    Ok(Some(Fit { model, summary, losses: trained.losses, rollouts_csv }))
}

/// Whole episodes held out for validation (a `fraction` of them, at least
/// one each way), the rest for training.
fn split_episodes<'a>(demos: &'a Demos, fraction: f64, rng: &mut Pcg64) -> (Vec<&'a Segment>, Vec<&'a Segment>) {
    let mut order: Vec<usize> = (0..demos.episodes.len()).collect();
    order.shuffle(rng);
    let held = ((fraction * order.len() as f64).round() as usize).clamp(1, order.len() - 1);
    let validation = order[..held].iter().map(|&i| &demos.episodes[i]).collect();
    let training = order[held..].iter().map(|&i| &demos.episodes[i]).collect();
    (training, validation)
}

/// The transitions as standardized tensors: inputs (state, history,
/// action) and targets (change of state), by the training set's statistics.
struct Standardized {
    input_dim: usize,
    state_dim: usize,
    input_mean: Vec<f32>,
    input_std: Vec<f32>,
    delta_mean: Vec<f32>,
    delta_std: Vec<f32>,
    x_train: Tensor,
    y_train: Tensor,
    /// The validation inputs repeated for each member, `[E, n, in]`.
    x_valid: Tensor,
    y_valid: Tensor,
    train_len: usize,
    valid_len: usize,
}

impl Standardized {
    fn new(cfg: &DynamicsConfig, demos: &Demos, training: &[&Segment], validation: &[&Segment]) -> Self {
        let sd = demos.obs_dim();
        let train = transitions(training, demos, cfg.history);
        let valid = transitions(validation, demos, cfg.history);
        let input_dim = sd * (1 + cfg.history) + demos.action_space.encoded_dim();
        let (input_mean, input_std) = column_stats(&train.inputs, input_dim);
        let (delta_mean, delta_std) = column_stats(&train.deltas, sd);
        let to_tensor = |data: Vec<f32>, width: usize| Tensor::from_slice(&data).view([-1, width as i64]);
        let x_valid = to_tensor(standardize(&valid.inputs, &input_mean, &input_std), input_dim);
        Self {
            input_dim,
            state_dim: sd,
            x_train: to_tensor(standardize(&train.inputs, &input_mean, &input_std), input_dim),
            y_train: to_tensor(standardize(&train.deltas, &delta_mean, &delta_std), sd),
            x_valid: x_valid.unsqueeze(0).expand([cfg.ensemble as i64, -1, -1], false),
            y_valid: to_tensor(standardize(&valid.deltas, &delta_mean, &delta_std), sd).unsqueeze(0),
            input_mean,
            input_std,
            delta_mean,
            delta_std,
            train_len: train.len,
            valid_len: valid.len,
        }
    }
}

/// What training the ensemble gave: the best weights (by held-out loss),
/// their epoch, and the losses (train, validation) of every epoch.
struct Trained {
    weights: Vec<(Tensor, Tensor)>,
    best_epoch: usize,
    losses: Vec<(f64, f64)>,
}

/// Epochs of minibatch steps, each member on its own bootstrap resample,
/// stopped early after `patience` epochs without a better held-out loss.
fn train_ensemble(
    cfg: &DynamicsConfig,
    data: &Standardized,
    seed: u64,
    rng: &mut Pcg64,
    mut progress: impl FnMut(usize, f64, f64),
    cancelled: impl Fn() -> bool,
) -> Result<Option<Trained>, AlgoError> {
    let (e, n) = (cfg.ensemble, data.train_len);
    let vs = nn::VarStore::new(Device::Cpu);
    let mut init = Pcg64::seed_from_u64(irl_core::seed::SeedStream::Dynamics.of(seed));
    let ensemble = Ensemble::new(&vs.root(), e, data.input_dim, &cfg.hidden, data.state_dim, cfg.activation, &mut init);
    let mut opt = Adam::new(&vs, cfg.learning_rate);
    let bootstraps: Vec<Vec<i64>> = (0..e).map(|_| (0..n).map(|_| rng.random_range(0..n) as i64).collect()).collect();
    let batch = cfg.batch_size.min(n);
    let batches = n / batch;
    let shape = |width: usize| [e as i64, batch as i64, width as i64];
    let mut best = Trained { weights: ensemble.snapshot(), best_epoch: 0, losses: Vec::new() };
    let mut best_loss = f64::INFINITY;
    for epoch in 1..=cfg.epochs {
        if cancelled() {
            return Ok(None);
        }
        let mut shuffled = bootstraps.clone();
        shuffled.iter_mut().for_each(|b| b.shuffle(rng));
        let mut train_loss = 0.0;
        for k in 0..batches {
            let index: Vec<i64> = shuffled.iter().flat_map(|b| b[k * batch..(k + 1) * batch].iter().copied()).collect();
            let index = Tensor::from_slice(&index);
            let x = data.x_train.index_select(0, &index).view(shape(data.input_dim));
            let y = data.y_train.index_select(0, &index).view(shape(data.state_dim));
            let loss = (ensemble.forward(&x) - y).square().mean(Kind::Float);
            opt.backward_step(&loss);
            train_loss += loss.double_value(&[]) / batches as f64;
        }
        let valid_loss = tch::no_grad(|| (ensemble.forward(&data.x_valid) - &data.y_valid).square().mean(Kind::Float).double_value(&[]));
        if !train_loss.is_finite() {
            return Err(AlgoError::NoData(format!("dynamics: the training loss diverged at epoch {epoch}; lower dynamics.learning_rate")));
        }
        best.losses.push((train_loss, valid_loss));
        progress(epoch, train_loss, valid_loss);
        if valid_loss < best_loss {
            (best_loss, best.best_epoch, best.weights) = (valid_loss, epoch, ensemble.snapshot());
        } else if epoch - best.best_epoch >= cfg.patience {
            break;
        }
    }
    Ok(Some(best))
}

/// Episodes and transitions on each side of the split.
struct Counts {
    train_episodes: usize,
    validation_episodes: usize,
    train: usize,
    valid: usize,
}

/// summary.json of a fit: held-out errors per named state number, against
/// the baselines, raw and normalized by each state's spread.
fn summarize(
    cfg: &DynamicsConfig,
    demos: &Demos,
    names: &[String],
    errors: &HeldOutErrors,
    trained: &Trained,
    counts: Counts,
) -> DynamicsSummary {
    let sd = demos.obs_dim();
    let all_states: Vec<f32> = demos.episodes.iter().flat_map(|ep| ep.observations.iter().chain(&ep.final_observation).copied()).collect();
    let (_, state_std) = column_stats(&all_states, sd);
    let by_name = |values: &[f64], scale: Option<&[f32]>| -> BTreeMap<String, f64> {
        names.iter().enumerate().map(|(k, n)| (n.clone(), values[k].sqrt() / scale.map_or(1.0, |s| s[k] as f64))).collect()
    };
    DynamicsSummary {
        job_id: String::new(),
        algo: "dynamics",
        logs: demos.env_id.clone(),
        train_episodes: counts.train_episodes,
        validation_episodes: counts.validation_episodes,
        train_transitions: counts.train,
        validation_transitions: counts.valid,
        epochs: trained.losses.len(),
        best_epoch: trained.best_epoch,
        train_seconds: 0.0,
        one_step_rmse: by_name(&errors.one_step, None),
        one_step_rmse_persistence: by_name(&errors.one_step_persistence, None),
        one_step_nrmse: by_name(&errors.one_step, Some(&state_std)),
        rollout_horizon: cfg.rollout_horizon,
        rollout_rmse: by_name(&errors.rollout, None),
        rollout_rmse_at_horizon: by_name(&errors.rollout_at_horizon, None),
        rollout_rmse_persistence: by_name(&errors.rollout_persistence, None),
        rollout_rmse_step_mean: by_name(&errors.rollout_step_mean, None),
        rollout_nrmse: by_name(&errors.rollout, Some(&state_std)),
    }
}

/// Mean squared errors per state number (take the root for RMSE).
struct HeldOutErrors {
    one_step: Vec<f64>,
    one_step_persistence: Vec<f64>,
    rollout: Vec<f64>,
    rollout_at_horizon: Vec<f64>,
    rollout_persistence: Vec<f64>,
    rollout_step_mean: Vec<f64>,
}

/// The ensemble mean's next state.
fn mean_prediction(
    model: &DynamicsModel,
    state: &[f32],
    history: &[f32],
    action: &[f32],
    scratch: &mut Scratch,
    members: &mut Vec<f32>,
    out: &mut [f32],
) {
    model.predict(state, history, action, scratch, members);
    for (k, o) in out.iter_mut().enumerate() {
        *o = model.member_stats(members, k).0 as f32;
    }
}

/// The open-loop rollout of an episode's logged actions from its first
/// state, the model's history its own predicted changes, each state clamped
/// to the logged range as learned environments clamp it.
fn open_loop(model: &DynamicsModel, ep: &Segment, ad: usize, steps: usize) -> Vec<f32> {
    let sd = model.state_dim();
    let (mut scratch, mut members) = (Scratch::default(), Vec::new());
    let mut predicted = Segment { observations: ep.observations[..sd].to_vec(), ..Default::default() };
    let (mut next, mut context) = (vec![0f32; sd], Vec::new());
    let irl_core::Space::Box { low, high, .. } = &model.observation_space else { unreachable!("a model's states are a box") };
    for t in 0..steps {
        history_before(&predicted, t, sd, model.history, &mut context);
        let state = predicted.observations[t * sd..(t + 1) * sd].to_vec();
        mean_prediction(model, &state, &context, &ep.actions[t * ad..(t + 1) * ad], &mut scratch, &mut members, &mut next);
        next.iter_mut().zip(low.iter().zip(high)).for_each(|(x, (l, h))| *x = x.clamp(*l, *h));
        predicted.observations.extend_from_slice(&next);
    }
    predicted.observations
}

/// Per step 0..=horizon, the mean state over the episodes that long.
fn step_means(episodes: &[&Segment], sd: usize, horizon: usize) -> Vec<Vec<f64>> {
    (0..=horizon)
        .map(|t| {
            let rows: Vec<&[f32]> = episodes
                .iter()
                .filter(|ep| ep.len() >= t)
                .map(|ep| if t < ep.len() { &ep.observations[t * sd..(t + 1) * sd] } else { &ep.final_observation[..] })
                .collect();
            (0..sd).map(|k| rows.iter().map(|r| r[k] as f64).sum::<f64>() / rows.len().max(1) as f64).collect()
        })
        .collect()
}

fn held_out_errors(model: &DynamicsModel, episodes: &[&Segment], training: &[&Segment], demos: &Demos, horizon: usize) -> HeldOutErrors {
    let sd = model.state_dim();
    let means = step_means(training, sd, horizon);
    let mut roll_m = vec![0f64; sd];
    let ad = demos.action_space.flat_dim();
    let mean = |sum: Vec<f64>, n: usize| sum.into_iter().map(|s| s / n.max(1) as f64).collect::<Vec<f64>>();
    let (mut one, mut one_p, mut n_one) = (vec![0f64; sd], vec![0f64; sd], 0usize);
    let (mut roll, mut roll_p, mut n_roll) = (vec![0f64; sd], vec![0f64; sd], 0usize);
    let (mut at_h, mut n_at_h) = (vec![0f64; sd], 0usize);
    let (mut scratch, mut members) = (Scratch::default(), Vec::new());
    let (mut next, mut context) = (vec![0f32; sd], Vec::new());
    for ep in episodes {
        let truth: Vec<f32> = ep.observations.iter().chain(&ep.final_observation).copied().collect();
        for t in 0..ep.len() {
            history_before(ep, t, sd, model.history, &mut context);
            mean_prediction(
                model,
                &truth[t * sd..(t + 1) * sd],
                &context,
                &ep.actions[t * ad..(t + 1) * ad],
                &mut scratch,
                &mut members,
                &mut next,
            );
            for k in 0..sd {
                let actual = truth[(t + 1) * sd + k] as f64;
                one[k] += (next[k] as f64 - actual).powi(2);
                one_p[k] += (truth[t * sd + k] as f64 - actual).powi(2);
            }
            n_one += 1;
        }
        let steps = horizon.min(ep.len());
        let predicted = open_loop(model, ep, ad, steps);
        for t in 1..=steps {
            for k in 0..sd {
                let actual = truth[t * sd + k] as f64;
                roll[k] += (predicted[t * sd + k] as f64 - actual).powi(2);
                roll_p[k] += (truth[k] as f64 - actual).powi(2);
                roll_m[k] += (means[t][k] - actual).powi(2);
            }
            n_roll += 1;
        }
        if steps == horizon {
            for k in 0..sd {
                at_h[k] += (predicted[horizon * sd + k] as f64 - truth[horizon * sd + k] as f64).powi(2);
            }
            n_at_h += 1;
        }
    }
    HeldOutErrors {
        one_step: mean(one, n_one),
        one_step_persistence: mean(one_p, n_one),
        rollout: mean(roll, n_roll),
        rollout_at_horizon: if n_at_h == 0 { vec![f64::NAN; sd] } else { mean(at_h, n_at_h) },
        rollout_persistence: mean(roll_p, n_roll),
        rollout_step_mean: mean(roll_m, n_roll),
    }
}

/// `episode,step,source,<state names>`: each episode's logged states and
/// the open-loop prediction of its whole length.
fn rollouts_csv(model: &DynamicsModel, episodes: &[&Segment], demos: &Demos) -> String {
    let sd = model.state_dim();
    let mut out = format!("episode,step,source,{}\n", model.state_names.join(","));
    for (i, ep) in episodes.iter().enumerate() {
        let truth: Vec<f32> = ep.observations.iter().chain(&ep.final_observation).copied().collect();
        let predicted = open_loop(model, ep, demos.action_space.flat_dim(), ep.len());
        for (source, states) in [("logged", &truth), ("model", &predicted)] {
            for (t, row) in states.chunks(sd).enumerate() {
                let values: Vec<String> = row.iter().map(|v| v.to_string()).collect();
                out.push_str(&format!("{i},{t},{source},{}\n", values.join(",")));
            }
        }
    }
    out
}

/// Writes metrics.csv (one row per epoch).
pub(crate) fn write_losses(path: &std::path::Path, losses: &[(f64, f64)]) -> std::io::Result<()> {
    let mut text = Vec::new();
    writeln!(text, "epoch,train_loss,validation_loss")?;
    for (i, (train, valid)) in losses.iter().enumerate() {
        writeln!(text, "{},{train},{valid}", i + 1)?;
    }
    irl_core::write_atomically(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;
    use irl_core::Space;

    /// Logs of x' = 0.9 x + a on random actions: the ensemble should learn
    /// it far better than persistence, and its rollouts should stay close.
    #[test]
    fn fits_a_linear_system_far_better_than_persistence() {
        let mut rng = Pcg64::seed_from_u64(3);
        let mut episodes = Vec::new();
        for _ in 0..30 {
            let mut x: f32 = rng.random_range(-2.0..2.0);
            let mut ep = Segment { starts_episode: true, truncated: true, ..Default::default() };
            for _ in 0..40 {
                let a: f32 = rng.random_range(-1.0..1.0);
                ep.push_step(&[x], &[a], 0.0, 0.0);
                x = 0.9 * x + a;
            }
            ep.final_observation = vec![x];
            episodes.push(ep);
        }
        let demos = Demos {
            env_id: "logs:test".into(),
            observation_space: Space::vector(vec![-10.0], vec![10.0]),
            action_space: Space::uniform_box(1, -1.0, 1.0),
            episodes,
        };
        let cfg = DynamicsConfig { ensemble: 3, hidden: vec![32], epochs: 150, ..Default::default() };
        let fit = fit(&cfg, &demos, vec!["x".into()], 1, |_, _, _| {}, || false).unwrap().unwrap();
        let s = &fit.summary;
        assert!(s.one_step_rmse["x"] < 0.05, "{s:?}");
        assert!(s.one_step_rmse_persistence["x"] > 0.4, "{s:?}");
        assert!(s.rollout_rmse["x"] < 0.15, "{s:?}");
        assert_eq!(fit.model.horizons.len(), 30);
        assert!(fit.rollouts_csv.starts_with("episode,step,source,x\n0,0,logged,"));
    }
}
