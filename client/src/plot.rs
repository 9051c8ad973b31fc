//! `irl plot curves` and `irl plot reward`: PNG figures of an exported job
//! (the directory `irl export` or `irl run --out` writes).

use std::path::Path;

use anyhow::{Context, anyhow, bail};
use irl_core::Space;
use irl_spec::{AlgoKind, JobSpec};
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;

/// (step, value) points of one line.
type Curve = Vec<(f64, f64)>;

/// Text goes through the DejaVu font compiled into the binary: no system
/// fonts needed.
pub fn register_fonts() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
        let _ = plotters::style::register_font("sans-serif", FontStyle::Bold, dejavu::sans::bold());
    });
}

fn plot_error(e: impl std::fmt::Display) -> anyhow::Error {
    anyhow!("drawing the plot: {e}")
}

/// metrics.csv as columns by name.
pub(crate) struct Metrics {
    header: Vec<String>,
    /// One row per iteration; empty cells (no evaluation that iteration) are None.
    pub rows: Vec<Vec<Option<f64>>>,
}

impl Metrics {
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
        let mut lines = text.lines();
        let header: Vec<String> = lines.next().ok_or_else(|| anyhow!("{}: empty", path.display()))?.split(',').map(String::from).collect();
        let rows = lines.map(|l| l.split(',').map(|v| v.parse::<f64>().ok()).collect()).collect();
        Ok(Self { header, rows })
    }

    /// The index of a column.
    pub fn column(&self, name: &str) -> Option<usize> {
        self.header.iter().position(|h| h == name)
    }

    /// (iteration, value) pairs of a column, skipping empty cells.
    fn series(&self, name: &str) -> Vec<(f64, f64)> {
        let Some(col) = self.column(name) else { return vec![] };
        self.rows
            .iter()
            .filter_map(|r| Some((r.first().copied().flatten()?, r.get(col).copied().flatten()?)))
            .filter(|(_, v)| v.is_finite())
            .collect()
    }
}

fn min_max(values: impl Iterator<Item = f64>) -> (f64, f64) {
    values.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)))
}

/// The heatmaps' colour of each value, the values normalized to [0, 1].
fn unit_colors(values: &[f64]) -> impl Fn(f64) -> RGBColor {
    let (lo, hi) = min_max(values.iter().copied());
    let span = (hi - lo).max(1e-12);
    move |v| ViridisRGB::get_color(((v - lo) / span) as f32)
}

fn bounds(points: &[(f64, f64)], extra: &[f64]) -> (f64, f64) {
    let (lo, hi) = min_max(points.iter().map(|p| p.1).chain(extra.iter().copied()));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-6);
    (lo - pad, hi + pad)
}

/// Learning curves: the true return of every evaluation (with the expert's
/// and the random policy's as reference lines), the environment's episode
/// metrics at every evaluation (with the demonstrations'), and the reward
/// model's loss.
pub fn curves(dir: &Path, out: &Path) -> anyhow::Result<()> {
    register_fonts();
    let metrics = Metrics::read(&dir.join("metrics.csv"))?;
    let summary: serde_json::Value =
        std::fs::read_to_string(dir.join("summary.json")).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();
    let returns = metrics.series("eval_return_mean");
    if returns.is_empty() {
        bail!("{}: no evaluations to plot", dir.join("metrics.csv").display());
    }
    let title = format!("{} on {}", summary["algo"].as_str().unwrap_or("job"), summary["env_id"].as_str().unwrap_or("?"));
    let expert = summary["expert_return"].as_f64();
    let random = summary["random_return"].as_f64();
    let last = metrics.rows.len().max(2) as f64;

    // One more panel per episode metric the environment reports (uav-landing's
    // success rate and touchdown error), with the demonstrations' mean.
    let episode_metrics: Vec<(String, Vec<(f64, f64)>)> = metrics
        .header
        .iter()
        .filter_map(|h| h.strip_prefix("eval_").filter(|name| !["return_mean", "return_std"].contains(name)))
        .map(|name| (name.to_string(), metrics.series(&format!("eval_{name}"))))
        .filter(|(_, points)| !points.is_empty())
        .collect();
    let panel = 320;
    let root = BitMapBackend::new(out, (1000, 480 + panel * (1 + episode_metrics.len() as u32))).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let root = root.titled(&title, ("sans-serif", 26)).map_err(plot_error)?;
    let (top, rest) = root.split_vertically(480);

    let refs: Vec<f64> = expert.into_iter().chain(random).collect();
    let (lo, hi) = bounds(&returns, &refs);
    let mut chart = ChartBuilder::on(&top)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(1f64..last, lo..hi)
        .map_err(plot_error)?;
    chart.configure_mesh().x_desc("iteration").y_desc("true return (evaluation)").draw().map_err(plot_error)?;
    chart
        .draw_series(LineSeries::new(returns.iter().copied(), BLUE.stroke_width(2)))
        .map_err(plot_error)?
        .label("policy")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    for (value, name, color) in [(expert, "expert", GREEN), (random, "random", RED)] {
        if let Some(v) = value {
            chart
                .draw_series(LineSeries::new([(1.0, v), (last, v)], color.stroke_width(1)))
                .map_err(plot_error)?
                .label(name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_error)?;

    let mut area = rest;
    for (name, points) in &episode_metrics {
        let (this, below) = area.split_vertically(panel);
        let demos = summary["expert_episode_metrics"][name.as_str()].as_f64();
        line_panel(&this, points, &format!("{name} (evaluation)"), demos, last)?;
        area = below;
    }
    let (column, label) = if metrics.series("reward_loss").iter().any(|p| p.1 != 0.0) {
        ("reward_loss", "reward model loss")
    } else {
        ("policy_loss", "policy loss")
    };
    line_panel(&area, &metrics.series(column), label, None, last)?;
    root.present().map_err(plot_error)?;
    Ok(())
}

/// One curve against the iteration, with an optional reference line (the
/// demonstrations' value).
fn line_panel(
    area: &DrawingArea<BitMapBackend, plotters::coord::Shift>,
    points: &[(f64, f64)],
    label: &str,
    reference: Option<f64>,
    last: f64,
) -> anyhow::Result<()> {
    let (lo, hi) = bounds(points, &reference.into_iter().collect::<Vec<_>>());
    let mut chart = ChartBuilder::on(area)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(1f64..last, lo..hi)
        .map_err(plot_error)?;
    chart.configure_mesh().x_desc("iteration").y_desc(label).draw().map_err(plot_error)?;
    chart.draw_series(LineSeries::new(points.iter().copied(), MAGENTA.stroke_width(2))).map_err(plot_error)?;
    if let Some(v) = reference {
        chart
            .draw_series(LineSeries::new([(1.0, v), (last, v)], GREEN.stroke_width(1)))
            .map_err(plot_error)?
            .label("demonstrations")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN));
        chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_error)?;
    }
    Ok(())
}

/// A dimension of the reward's input: observation `s<i>`, action `a<i>`,
/// or an angle θ observed as (cos θ, sin θ) in `s<c>`, `s<s>`: `atan2(s<s>,s<c>)`
/// (`theta` is Pendulum's, `atan2(s1,s0)`).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Dim {
    Obs(usize),
    Act(usize),
    Angle { cos: usize, sin: usize },
}

impl Dim {
    /// Writes `value` of this dimension into an input row.
    fn set(self, value: f64, obs: &mut [f32], act: &mut [f32]) {
        match self {
            Dim::Obs(k) => obs[k] = value as f32,
            Dim::Act(k) => act[k] = value as f32,
            Dim::Angle { cos, sin } => {
                obs[cos] = value.cos() as f32;
                obs[sin] = value.sin() as f32;
            }
        }
    }
}

fn parse_dim(text: &str, obs_dim: usize, act_dim: usize, what: &str) -> anyhow::Result<Dim> {
    let bad = || {
        anyhow!(
            "{what} {text}: expected s0..s{} (observation), a0..a{} (action), atan2(s<i>,s<j>) or theta",
            obs_dim - 1,
            act_dim.max(1) - 1
        )
    };
    let text_angle = if text == "theta" { "atan2(s1,s0)" } else { text };
    if let Some(inner) = text_angle.strip_prefix("atan2(").and_then(|t| t.strip_suffix(')')) {
        let (sin, cos) = inner.split_once(',').ok_or_else(bad)?;
        return match (parse_dim(sin.trim(), obs_dim, act_dim, what), parse_dim(cos.trim(), obs_dim, act_dim, what)) {
            (Ok(Dim::Obs(sin)), Ok(Dim::Obs(cos))) if sin != cos => Ok(Dim::Angle { cos, sin }),
            _ => Err(bad()),
        };
    }
    let (kind, index) = text.split_at(1.min(text.len()));
    let index: usize = index.parse().map_err(|_| bad())?;
    match kind {
        "s" if index < obs_dim => Ok(Dim::Obs(index)),
        "a" if index < act_dim => Ok(Dim::Act(index)),
        _ => Err(bad()),
    }
}

/// The plotted range of a dimension: the space's bounds where finite, else
/// [-3, 3] (about the range of normalized inputs).
fn range_of(dim: Dim, obs_space: &Space, action_space: &Space) -> (f64, f64) {
    let (space, i) = match dim {
        Dim::Obs(i) => (obs_space, i),
        Dim::Act(i) => (action_space, i),
        Dim::Angle { .. } => return (-std::f64::consts::PI, std::f64::consts::PI),
    };
    match space {
        Space::Box { low, high } if low[i].is_finite() && high[i].is_finite() && (high[i] as f64) < 1e6 => (low[i] as f64, high[i] as f64),
        Space::Discrete { n } => (0.0, (*n - 1) as f64),
        _ => (-3.0, 3.0),
    }
}

/// The learned reward in `weights` (reward.safetensors) of each (s, a) row.
#[cfg(feature = "embedded")]
fn learned_reward(weights: &[u8], obs: &[f32], actions: &[f32], obs_dim: usize) -> anyhow::Result<Vec<f64>> {
    let (arch, model) = irl_core::nets::LearnedReward::from_bytes(weights, tch::Device::Cpu)?;
    let act_dim = arch.action_space().flat_dim() as i64;
    let obs = tch::Tensor::from_slice(obs).view([-1, obs_dim as i64]);
    let actions = tch::Tensor::from_slice(actions).view([-1, act_dim]);
    let values = Vec::<f32>::try_from(model.reward(&obs, &actions).contiguous().view([-1]))?;
    Ok(values.into_iter().map(f64::from).collect())
}

#[cfg(not(feature = "embedded"))]
fn learned_reward(_weights: &[u8], _obs: &[f32], _actions: &[f32], _obs_dim: usize) -> anyhow::Result<Vec<f64>> {
    Err(crate::without_libtorch("evaluating a learned reward"))
}

/// Heatmaps of the learned reward (normalized to [0, 1]) over dims `x` and
/// `y` with every other input fixed (`fix`: "s2=0", default 0), beside the
/// true reward on the same grid where the environment defines one.
pub fn reward(dir: &Path, x: Option<&str>, y: Option<&str>, fix: &[String], out: &Path) -> anyhow::Result<()> {
    register_fonts();
    let spec_text =
        std::fs::read_to_string(dir.join("spec.toml")).with_context(|| format!("cannot read {}", dir.join("spec.toml").display()))?;
    let spec = JobSpec::parse(&spec_text).map_err(|e| anyhow!("{}: {e}", dir.join("spec.toml").display()))?;
    if spec.algo() == AlgoKind::Maxent {
        return gridworld_reward(dir, &spec, out);
    }
    let learns_reward = spec.policy().and_then(|p| p.online()).is_some_and(|o| o.reward != irl_spec::Reward::Env);
    let Some(policy) = spec.policy().filter(|_| learns_reward) else {
        bail!("job algorithm '{}' learns no reward to plot", spec.algo().name());
    };
    let (Some(x), Some(y)) = (x, y) else { bail!("--x and --y: which two input dimensions to draw (e.g. --x s0 --y s1)") };
    // The true reward is drawn beside where the (evaluation) environment has one.
    let env_spec = policy.eval_env();
    let model = match env_spec.is_learned() {
        true => Some(std::sync::Arc::new(irl_core::dynamics::DynamicsModel::load(&dir.join("env_model.safetensors"))?)),
        false => None,
    };
    let env = env_spec.make("env", model.as_ref())?;
    let (obs_space, action_space) = (env.observation_space().clone(), env.action_space().clone());
    let (obs_dim, act_dim) = (obs_space.flat_dim(), action_space.flat_dim());
    let weights = std::fs::read(dir.join("reward.safetensors"))
        .with_context(|| format!("cannot read {}", dir.join("reward.safetensors").display()))?;

    let (dx, dy) = (parse_dim(x, obs_dim, act_dim, "--x")?, parse_dim(y, obs_dim, act_dim, "--y")?);
    if dx == dy {
        bail!("--x and --y must differ");
    }
    let (mut base_obs, mut base_act) = (vec![0f32; obs_dim], vec![0f32; act_dim]);
    for item in fix {
        let (name, value) = item.split_once('=').ok_or_else(|| anyhow!("--fix {item}: expected DIM=VALUE"))?;
        let value: f64 = value.parse().map_err(|_| anyhow!("--fix {item}: {value} is not a number"))?;
        parse_dim(name, obs_dim, act_dim, "--fix")?.set(value, &mut base_obs, &mut base_act);
    }
    let (xr, yr) = (range_of(dx, &obs_space, &action_space), range_of(dy, &obs_space, &action_space));
    const CELLS: usize = 60;
    let at = |r: (f64, f64), k: usize| r.0 + (r.1 - r.0) * k as f64 / (CELLS - 1) as f64;
    let (mut grid_obs, mut grid_act) = (Vec::with_capacity(CELLS * CELLS * obs_dim), Vec::with_capacity(CELLS * CELLS * act_dim));
    for j in 0..CELLS {
        for i in 0..CELLS {
            let (mut o, mut a) = (base_obs.clone(), base_act.clone());
            for (dim, v) in [(dx, at(xr, i)), (dy, at(yr, j))] {
                dim.set(v, &mut o, &mut a);
            }
            grid_obs.extend(o);
            grid_act.extend(a);
        }
    }
    let learned = learned_reward(&weights, &grid_obs, &grid_act, obs_dim).map_err(|e| anyhow!("reward.safetensors: {e}"))?;
    let truth: Option<Vec<f64>> = (0..CELLS * CELLS)
        .map(|k| env.reward_function(&grid_obs[k * obs_dim..(k + 1) * obs_dim], &grid_act[k * act_dim..(k + 1) * act_dim]))
        .collect();

    let panels: Vec<(&str, Vec<f64>)> = std::iter::once(("learned reward", learned)).chain(truth.map(|t| ("true reward", t))).collect();
    let root = BitMapBackend::new(out, (560 * panels.len() as u32, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let title = format!("{} on {}: reward over {x} and {y} (normalized to [0, 1])", spec.algo().name(), policy.env.id);
    let root = root.titled(&title, ("sans-serif", 20)).map_err(plot_error)?;
    for (area, (name, values)) in root.split_evenly((1, panels.len())).iter().zip(&panels) {
        let color_of = unit_colors(values);
        let mut chart = ChartBuilder::on(area)
            .caption(*name, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(xr.0..xr.1, yr.0..yr.1)
            .map_err(plot_error)?;
        chart.configure_mesh().disable_mesh().x_desc(x).y_desc(y).draw().map_err(plot_error)?;
        let (wx, wy) = ((xr.1 - xr.0) / (CELLS - 1) as f64, (yr.1 - yr.0) / (CELLS - 1) as f64);
        chart
            .draw_series((0..CELLS * CELLS).map(|k| {
                let (i, j) = (k % CELLS, k / CELLS);
                let (cx, cy) = (at(xr, i), at(yr, j));
                Rectangle::new([(cx - wx / 2.0, cy - wy / 2.0), (cx + wx / 2.0, cy + wy / 2.0)], color_of(values[k]).filled())
            }))
            .map_err(plot_error)?;
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

/// MaxEnt IRL's tabular reward (reward.json) as the grid it lives on,
/// beside the true reward, each normalized to [0, 1].
fn gridworld_reward(dir: &Path, spec: &JobSpec, out: &Path) -> anyhow::Result<()> {
    let path = dir.join("reward.json");
    let result: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?)
            .map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let cells = |key: &str| -> anyhow::Result<Vec<f64>> {
        result[key]
            .as_array()
            .ok_or_else(|| anyhow!("{}: no {key}", path.display()))?
            .iter()
            .map(|v| v.as_f64().ok_or_else(|| anyhow!("{}: {key}", path.display())))
            .collect()
    };
    let panels = [("learned reward", cells("learned_reward")?), ("true reward", cells("true_reward")?)];
    let size = (panels[0].1.len() as f64).sqrt().round() as usize;
    if size * size != panels[0].1.len() || size == 0 {
        bail!("{}: {} cells do not make a square grid", path.display(), panels[0].1.len());
    }
    let root = BitMapBackend::new(out, (1000, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let title = format!(
        "maxent on {}: reward per cell (normalized to [0, 1]), correlation {:.3}",
        spec.env_label(),
        result["correlation"].as_f64().unwrap_or(f64::NAN)
    );
    let root = root.titled(&title, ("sans-serif", 20)).map_err(plot_error)?;
    for (area, (name, values)) in root.split_evenly((1, 2)).iter().zip(&panels) {
        let color_of = unit_colors(values);
        let mut chart = ChartBuilder::on(area)
            .caption(*name, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(30)
            .y_label_area_size(30)
            .build_cartesian_2d(0f64..size as f64, size as f64..0f64)
            .map_err(plot_error)?;
        chart.configure_mesh().disable_mesh().x_desc("column").y_desc("row").draw().map_err(plot_error)?;
        chart
            .draw_series(values.iter().enumerate().map(|(k, v)| {
                let (row, col) = ((k / size) as f64, (k % size) as f64);
                Rectangle::new([(col, row), (col + 1.0, row + 1.0)], color_of(*v).filled())
            }))
            .map_err(plot_error)?;
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

/// A dynamics job's held-out episodes (dynamics_rollouts.csv): a row of
/// panels per episode, a panel per state number, the logged trajectory
/// against the model's open-loop rollout of the same logged actions.
pub fn dynamics(dir: &Path, out: &Path) -> anyhow::Result<()> {
    register_fonts();
    let path = dir.join("dynamics_rollouts.csv");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {} (is this a dynamics job?)", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().ok_or_else(|| anyhow!("{}: empty", path.display()))?.split(',').collect();
    let names: Vec<&str> = header.iter().skip(3).copied().collect();
    // (episode, source) -> per state number, (step, value) points.
    let mut series: std::collections::BTreeMap<(usize, bool), Vec<Curve>> = Default::default();
    for (i, line) in lines.enumerate() {
        let cells: Vec<&str> = line.split(',').collect();
        let bad = || anyhow!("{}: row {}: not episode,step,source,<{} numbers>", path.display(), i + 1, names.len());
        if cells.len() != 3 + names.len() {
            return Err(bad());
        }
        let episode: usize = cells[0].parse().map_err(|_| bad())?;
        let step: f64 = cells[1].parse().map_err(|_| bad())?;
        let entry = series.entry((episode, cells[2] == "model")).or_insert_with(|| vec![Vec::new(); names.len()]);
        for (k, cell) in cells[3..].iter().enumerate() {
            entry[k].push((step, cell.parse().map_err(|_| bad())?));
        }
    }
    let episodes: Vec<usize> = series.keys().map(|(e, _)| *e).collect::<std::collections::BTreeSet<_>>().into_iter().collect();
    if episodes.is_empty() {
        bail!("{}: no rollouts", path.display());
    }
    let summary: serde_json::Value =
        std::fs::read_to_string(dir.join("summary.json")).ok().and_then(|t| serde_json::from_str(&t).ok()).unwrap_or_default();
    let (w, h) = (360 * names.len() as u32, 260 * episodes.len() as u32 + 50);
    let root = BitMapBackend::new(out, (w.max(720), h)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let title = format!(
        "{}: held-out episodes, logged (black) and open-loop model rollout of the logged actions (red)",
        summary["logs"].as_str().unwrap_or("dynamics")
    );
    let root = root.titled(&title, ("sans-serif", 18)).map_err(plot_error)?;
    let panels = root.split_evenly((episodes.len(), names.len()));
    for (row, episode) in episodes.iter().enumerate() {
        for (k, name) in names.iter().enumerate() {
            let logged = series.get(&(*episode, false)).map(|s| s[k].clone()).unwrap_or_default();
            let model = series.get(&(*episode, true)).map(|s| s[k].clone()).unwrap_or_default();
            let all: Vec<(f64, f64)> = logged.iter().chain(&model).copied().collect();
            let (lo, hi) = bounds(&all, &[]);
            let steps = all.iter().map(|p| p.0).fold(1.0, f64::max);
            let mut chart = ChartBuilder::on(&panels[row * names.len() + k])
                .margin(10)
                .caption(format!("episode {episode}: {name}"), ("sans-serif", 15))
                .x_label_area_size(30)
                .y_label_area_size(60)
                .build_cartesian_2d(0f64..steps, lo..hi)
                .map_err(plot_error)?;
            chart.configure_mesh().x_desc("step").draw().map_err(plot_error)?;
            chart.draw_series(LineSeries::new(logged, BLACK.stroke_width(2))).map_err(plot_error)?;
            chart.draw_series(LineSeries::new(model, RED.stroke_width(2))).map_err(plot_error)?;
        }
    }
    root.present().map_err(plot_error)?;
    Ok(())
}
