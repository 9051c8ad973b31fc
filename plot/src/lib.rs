//! PNG figures of a job directory (what `irl export` or `irl run --out`
//! writes, or the server's own job directory): learning curves, the learned
//! reward beside the true one, a dynamics model's fit. `irl plot` draws them
//! into files; the server draws them for RenderPlot and its web console.

#![warn(missing_docs)]

use std::path::Path;

pub mod frames;

use anyhow::{Context, anyhow, bail};
use irl_core::Space;
use irl_jobfile::{AlgoKind, JobSpec};
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use plotters::style::text_anchor::{HPos, Pos, VPos};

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
pub struct Metrics {
    header: Vec<String>,
    /// One row per iteration; empty cells (no evaluation that iteration) are None.
    pub rows: Vec<Vec<Option<f64>>>,
}

impl Metrics {
    /// Reads a metrics.csv: the first line names the columns, every further
    /// line is a row, each cell parsed as a number (an empty or unparsable cell
    /// is None). Fails if the file cannot be read or is empty.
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

/// The heatmaps' colour of each value: its place between the panel's
/// least and greatest value (which the colour bar shows).
fn unit_colors(values: &[f64]) -> impl Fn(f64) -> RGBColor {
    let (lo, hi) = min_max(values.iter().copied());
    let span = hi - lo;
    // A constant panel takes the middle colour, where its colour bar puts its value.
    move |v| ViridisRGB::get_color(if span > 1e-12 { ((v - lo) / span) as f32 } else { 0.5 })
}

fn bounds(points: &[(f64, f64)], extra: &[f64]) -> (f64, f64) {
    let (lo, hi) = min_max(points.iter().map(|p| p.1).chain(extra.iter().copied()));
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    // A single point or a flat line gets 5% of its value either side: a
    // pad of its zero span would print the same tick label ten times.
    let pad = if hi - lo > 1e-9 { (hi - lo) * 0.05 } else { (hi.abs().max(lo.abs()) * 0.05).max(1e-3) };
    (lo - pad, hi + pad)
}

/// Tick labels of an integer axis (iterations, epochs, demo counts): the
/// integers only, so that a two-iteration run's axis never reads 1.2, 1.4.
pub fn integer_tick(v: f64) -> String {
    if (v - v.round()).abs() < 1e-6 { format!("{}", v.round() as i64) } else { String::new() }
}

/// How many ticks an integer axis over [lo, hi] asks for: one per integer,
/// at most ten (plotters then picks round steps of them).
pub fn integer_tick_count(lo: f64, hi: f64) -> usize {
    ((hi.floor() - lo.ceil()).max(0.0) as usize + 1).clamp(2, 10)
}

/// A font size (pixels) at which `text` fits in `width` pixels, at most
/// `largest`: DejaVu Sans averages about 0.6 of its size per character.
pub fn font_to_fit(text: &str, width: u32, largest: u32) -> u32 {
    let chars = text.chars().count().max(1) as f64;
    ((width.saturating_sub(20) as f64 / (0.6 * chars)).floor() as u32).clamp(10, largest)
}

/// A job figure's title: its algorithm and environment from summary.json,
/// else from spec.toml; a job without summary.json did not finish (it was
/// cancelled, failed or interrupted), which the title says. What neither
/// file tells is left out.
pub fn job_title(summary: Option<&serde_json::Value>, spec: Option<&JobSpec>) -> String {
    titled(summary, spec, None)
}

/// What a server knows of a job that has not written its summary.json yet.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Live {
    /// "running", "queued", "cancelled", ...
    pub state: String,
    /// The expert's return (the 1 of the normalized return), drawn as a
    /// reference line; None while the job has none.
    pub expert_return: Option<f64>,
    /// The random policy's return (the 0 of the normalized return), drawn as a
    /// reference line; None before the job's first evaluation.
    pub random_return: Option<f64>,
}

fn titled(summary: Option<&serde_json::Value>, spec: Option<&JobSpec>, live: Option<&Live>) -> String {
    let known = |key: &str| summary.and_then(|s| s[key].as_str()).filter(|v| !v.is_empty()).map(String::from);
    let algo = known("algo").or_else(|| spec.map(|s| s.algo().name().to_string())).unwrap_or_else(|| "job".into());
    let env = known("env_id").or_else(|| spec.map(JobSpec::env_label)).filter(|e| !e.is_empty());
    let mut title = match env {
        Some(env) => format!("{algo} on {env}"),
        None => algo,
    };
    match (summary, live) {
        (Some(_), _) => {}
        (None, Some(live)) => title += &format!(" ({})", live.state),
        (None, None) => title += " (unfinished: cancelled, failed or interrupted)",
    }
    title
}

fn read_spec(dir: &Path) -> anyhow::Result<JobSpec> {
    let path = dir.join("spec.toml");
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    JobSpec::parse(&text).map_err(|e| anyhow!("{}: {e}", path.display()))
}

fn read_summary(dir: &Path) -> Option<serde_json::Value> {
    std::fs::read_to_string(dir.join("summary.json")).ok().and_then(|t| serde_json::from_str(&t).ok())
}

/// The files of a job directory, for messages about what it holds.
fn holdings(dir: &Path) -> String {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok())
                .map(|e| e.file_name().to_string_lossy().into_owned())
                // Locks and the embedded server's state are no job output.
                .filter(|name| !name.starts_with('.') && name != "server")
                .collect()
        })
        .unwrap_or_default();
    names.sort();
    if names.is_empty() { "no files".into() } else { names.join(", ") }
}

/// Learning curves: the true return of every evaluation (with the expert's
/// and the random policy's as reference lines), the environment's episode
/// metrics at every evaluation (with the demonstrations'), and the reward
/// model's loss. A dynamics job gets its loss per epoch; a MaxEnt job,
/// which has no iterations of rollouts, a message saying what to plot.
pub fn curves(dir: &Path, out: &Path) -> anyhow::Result<()> {
    curves_of(dir, out, None)
}

/// [`curves`] of a job that may still run: without summary.json, its title
/// says `live.state` and its reference lines are `live`'s.
pub fn curves_of(dir: &Path, out: &Path, live: Option<&Live>) -> anyhow::Result<()> {
    register_fonts();
    let spec = read_spec(dir).ok();
    if spec.as_ref().is_some_and(|s| s.algo() == AlgoKind::Maxent) {
        bail!(
            "{}: a MaxEnt IRL job (it holds {}) has no learning curves: it solves GridWorld by dynamic programming, without \
             iterations of rollouts. Plot its reward per cell with `irl plot reward {}`",
            dir.display(),
            holdings(dir),
            dir.display()
        );
    }
    let metrics_path = dir.join("metrics.csv");
    if !metrics_path.exists() {
        bail!("{}: no metrics.csv to plot curves from (it holds {}); is this an exported job directory?", dir.display(), holdings(dir));
    }
    let metrics = Metrics::read(&metrics_path)?;
    if metrics.header.first().map(String::as_str) == Some("epoch") {
        return epoch_losses(dir, &metrics, spec.as_ref(), out);
    }
    let summary = read_summary(dir);
    let returns = metrics.series("eval_return_mean");
    if returns.is_empty() {
        bail!("{}: no evaluations to plot yet (its metrics.csv has {} rows and no evaluation)", metrics_path.display(), metrics.rows.len());
    }
    let title = titled(summary.as_ref(), spec.as_ref(), live);
    let (expert, random) = match (&summary, live) {
        (None, Some(live)) => (live.expert_return, live.random_return),
        _ => (summary.as_ref().and_then(|s| s["expert_return"].as_f64()), summary.as_ref().and_then(|s| s["random_return"].as_f64())),
    };
    let summary = summary.unwrap_or_default();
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
    let root = root.titled(&title, ("sans-serif", font_to_fit(&title, 1000, 26))).map_err(plot_error)?;
    let (top, rest) = root.split_vertically(480);

    returns_panel(&top, &returns, expert, random, last)?;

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

/// The true return of every evaluation, with the expert's and the random
/// policy's as reference lines.
fn returns_panel(top: &Area, returns: &[(f64, f64)], expert: Option<f64>, random: Option<f64>, last: f64) -> anyhow::Result<()> {
    let refs: Vec<f64> = expert.into_iter().chain(random).collect();
    let (lo, hi) = bounds(returns, &refs);
    let mut chart = ChartBuilder::on(top)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(1f64..last, lo..hi)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_labels(integer_tick_count(1.0, last))
        .x_label_formatter(&|v| integer_tick(*v))
        .x_desc("iteration")
        .y_desc("true return (evaluation)")
        .draw()
        .map_err(plot_error)?;
    chart
        .draw_series(LineSeries::new(returns.iter().copied(), BLUE.stroke_width(2)))
        .map_err(plot_error)?
        .label("policy")
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    // Points as well as the line: a job with one evaluation has no line.
    chart.draw_series(returns.iter().map(|p| Circle::new(*p, 3, BLUE.filled()))).map_err(plot_error)?;
    for (value, name, color) in [(expert, "expert", GREEN), (random, "random", RED)] {
        if let Some(v) = value {
            chart
                .draw_series(LineSeries::new([(1.0, v), (last, v)], color.stroke_width(1)))
                .map_err(plot_error)?
                .label(format!("{name} ({v:.1})"))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
        }
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_error)?;
    Ok(())
}

/// A dynamics job's curves: its training and held-out losses per epoch.
fn epoch_losses(dir: &Path, metrics: &Metrics, spec: Option<&JobSpec>, out: &Path) -> anyhow::Result<()> {
    let lines = [("train_loss", "training loss", BLUE), ("validation_loss", "held-out loss", RED)];
    let series: Vec<(&str, RGBColor, Curve)> =
        lines.iter().map(|(column, label, color)| (*label, *color, metrics.series(column))).collect();
    let all: Vec<(f64, f64)> = series.iter().flat_map(|s| s.2.iter().copied()).collect();
    if all.is_empty() {
        bail!("{}: metrics.csv has no losses per epoch to plot (it holds {})", dir.display(), holdings(dir));
    }
    let title = format!("{}: loss per epoch", job_title(read_summary(dir).as_ref(), spec));
    let first = all.iter().map(|p| p.0).fold(f64::INFINITY, f64::min);
    let last = all.iter().map(|p| p.0).fold(first + 1.0, f64::max);
    let (lo, hi) = bounds(&all, &[]);
    let root = BitMapBackend::new(out, (1000, 520)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let root = root.titled(&title, ("sans-serif", font_to_fit(&title, 1000, 24))).map_err(plot_error)?;
    let mut chart = ChartBuilder::on(&root)
        .margin(15)
        .x_label_area_size(40)
        .y_label_area_size(80)
        .build_cartesian_2d(first..last, lo..hi)
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .x_labels(integer_tick_count(first, last))
        .x_label_formatter(&|v| integer_tick(*v))
        .x_desc("epoch")
        .y_desc("loss")
        .draw()
        .map_err(plot_error)?;
    for (label, color, points) in series {
        chart.draw_series(points.iter().map(|p| Circle::new(*p, 3, color.filled()))).map_err(plot_error)?;
        chart
            .draw_series(LineSeries::new(points, color.stroke_width(2)))
            .map_err(plot_error)?
            .label(label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
    }
    chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(plot_error)?;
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
    chart
        .configure_mesh()
        .x_labels(integer_tick_count(1.0, last))
        .x_label_formatter(&|v| integer_tick(*v))
        .x_desc("iteration")
        .y_desc(label)
        .draw()
        .map_err(plot_error)?;
    chart.draw_series(LineSeries::new(points.iter().copied(), MAGENTA.stroke_width(2))).map_err(plot_error)?;
    chart.draw_series(points.iter().map(|p| Circle::new(*p, 3, MAGENTA.filled()))).map_err(plot_error)?;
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
        Space::Box { low, high, .. } if low[i].is_finite() && high[i].is_finite() && (high[i] as f64) < 1e6 => {
            (low[i] as f64, high[i] as f64)
        }
        Space::Discrete { n } => (0.0, (*n - 1) as f64),
        _ => (-3.0, 3.0),
    }
}

/// The learned reward in `weights` (reward.safetensors) of each (s, a) row.
#[cfg(feature = "torch")]
pub fn learned_reward(weights: &[u8], obs: &[f32], actions: &[f32], obs_dim: usize) -> anyhow::Result<Vec<f64>> {
    let (arch, model) = irl_core::nets::LearnedReward::from_bytes(weights, tch::Device::Cpu)?;
    let act_dim = arch.action_space().flat_dim() as i64;
    let obs = tch::Tensor::from_slice(obs).view([-1, obs_dim as i64]);
    let actions = tch::Tensor::from_slice(actions).view([-1, act_dim]);
    let values = Vec::<f32>::try_from(model.reward(&obs, &actions).contiguous().view([-1]))?;
    Ok(values.into_iter().map(f64::from).collect())
}

/// Without libtorch (irl-plot's feature `torch` off) a learned reward cannot
/// be evaluated: this says so.
#[cfg(not(feature = "torch"))]
pub fn learned_reward(_weights: &[u8], _obs: &[f32], _actions: &[f32], _obs_dim: usize) -> anyhow::Result<Vec<f64>> {
    Err(anyhow!("evaluating a learned reward needs libtorch: this program was built without it (irl-plot's feature `torch`)"))
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// A value as figures print it: three decimals at most, one at least.
pub fn short_number(v: f64) -> String {
    let text = format!("{v:.3}");
    let text = text.trim_end_matches('0');
    if text.ends_with('.') { format!("{text}0") } else { text.to_string() }
}

/// The note a heatmap panel gets when all its values are the same (a solid
/// panel would otherwise look like a drawing error).
pub fn constant_note(values: &[f64]) -> Option<String> {
    let (lo, hi) = min_max(values.iter().copied());
    (lo.is_finite() && hi - lo <= 1e-9 * hi.abs().max(1.0)).then(|| format!("constant: {} everywhere", short_number(lo)))
}

/// The axis label of a reward input dimension, in the environment's names.
fn dim_label(dim: Dim, obs: &[String], act: &[String]) -> String {
    match dim {
        Dim::Obs(k) => obs[k].clone(),
        Dim::Act(k) => act[k].clone(),
        Dim::Angle { cos, sin } => format!("θ (from {} and {})", obs[sin], obs[cos]),
    }
}

/// The inputs a heatmap holds fixed and their values ("pole angle = 0.00"),
/// a discrete action by what it does ("action = 0 (push left)").
fn fixed_values(plotted: [Dim; 2], obs: &[f32], act: &[f32], names: &InputNames) -> Vec<String> {
    let covers =
        |d: Dim| plotted.iter().any(|p| *p == d || matches!((*p, d), (Dim::Angle { cos, sin }, Dim::Obs(k)) if k == cos || k == sin));
    let observed = (0..obs.len()).filter(|k| !covers(Dim::Obs(*k))).map(|k| format!("{} = {:.2}", names.obs[k], obs[k]));
    let acted = (0..act.len()).filter(|k| !covers(Dim::Act(*k))).map(|k| match names.action_values.get(act[k] as usize) {
        Some(value) if !names.action_values.is_empty() => format!("{} = {value}", names.act[k]),
        _ => format!("{} = {:.2}", names.act[k], act[k]),
    });
    observed.chain(acted).collect()
}

/// "fixed: a = 1, b = 2, ..." in lines of at most `width` characters.
fn wrap_fixed(items: &[String], width: usize) -> Vec<String> {
    let mut lines: Vec<String> = Vec::new();
    for (k, item) in items.iter().enumerate() {
        let piece = if k == 0 { format!("fixed: {item}") } else { format!(", {item}") };
        match lines.last_mut() {
            Some(line) if line.chars().count() + piece.chars().count() <= width => line.push_str(&piece),
            _ => lines.push(piece.trim_start_matches(", ").to_string()),
        }
    }
    lines
}

/// The names of an environment's inputs, as its figures label them.
struct InputNames {
    obs: Vec<String>,
    act: Vec<String>,
    /// What each value of a discrete action does; empty for a Box action.
    action_values: Vec<String>,
}

/// One heatmap axis: the values sampled along it, the width of a cell, and
/// the categories of a discrete action (drawn as its values, never as a
/// continuous axis).
struct Axis {
    label: String,
    points: Vec<f64>,
    width: f64,
    categories: Vec<String>,
}

impl Axis {
    fn new(dim: Dim, obs_space: &Space, action_space: &Space, names: &InputNames) -> Self {
        let label = dim_label(dim, &names.obs, &names.act);
        if let (Dim::Act(_), Space::Discrete { n }) = (dim, action_space) {
            let points = (0..*n).map(|k| k as f64).collect();
            return Self { label, points, width: 1.0, categories: names.action_values.clone() };
        }
        const CELLS: usize = 60;
        let (lo, hi) = range_of(dim, obs_space, action_space);
        let points = (0..CELLS).map(|k| lo + (hi - lo) * k as f64 / (CELLS - 1) as f64).collect();
        Self { label, points, width: (hi - lo) / (CELLS - 1) as f64, categories: Vec::new() }
    }

    fn range(&self) -> std::ops::Range<f64> {
        let half = self.width / 2.0;
        self.points[0] - half..self.points[self.points.len() - 1] + half
    }

    /// A tick's label: the category at an integer of a discrete axis, else the number.
    fn tick(&self, v: f64) -> String {
        if self.categories.is_empty() {
            // Rounding leaves -0.00 for a tick a hair below zero.
            let text = format!("{v:.2}");
            return if text == "-0.00" { "0.00".into() } else { text };
        }
        match integer_tick(v).parse::<usize>() {
            Ok(k) => self.categories.get(k).cloned().unwrap_or_default(),
            Err(_) => String::new(),
        }
    }

    fn ticks(&self) -> usize {
        if self.categories.is_empty() { 8 } else { self.categories.len() }
    }
}

/// A reward heatmap's message when the job's directory has no learned
/// reward to draw: what the directory holds and what plots it.
fn no_reward(dir: &Path, spec: &JobSpec) -> anyhow::Error {
    let d = dir.display();
    match spec.algo() {
        AlgoKind::Dynamics => anyhow!(
            "{d}: a dynamics job (an environment model fitted on logs; it holds {}) learns no reward to plot. Plot its loss per \
             epoch with `irl plot curves {d}`, or its held-out rollouts with `irl plot dynamics {d}`",
            holdings(dir)
        ),
        algo => anyhow!(
            "{d}: a job of algorithm '{}' learns no reward (it trains on the environment's own; it holds {}). Plot its learning \
             curves with `irl plot curves {d}`",
            algo.name(),
            holdings(dir)
        ),
    }
}

/// Heatmaps of the learned reward over dims `x` and `y` with every other
/// input fixed (`fix`: "s2=0", default 0, shown under the title), beside
/// the true reward on the same grid where the environment defines one, each
/// with a colour bar of its values.
pub fn reward(dir: &Path, x: Option<&str>, y: Option<&str>, fix: &[String], out: &Path) -> anyhow::Result<()> {
    register_fonts();
    let spec = read_spec(dir)?;
    if spec.algo() == AlgoKind::Maxent {
        return gridworld_reward(dir, &spec, out);
    }
    let Some(policy) = spec.policy().filter(|p| p.learns_reward()) else { return Err(no_reward(dir, &spec)) };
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
    let (base_obs, base_act) = fixed_inputs(fix, obs_dim, &action_space)?;
    let names = InputNames {
        obs: irl_core::envs::observation_labels(env.as_ref()),
        act: irl_core::envs::action_labels(env.as_ref()),
        action_values: irl_core::envs::action_value_labels(env.as_ref()),
    };
    let (ax, ay) = (Axis::new(dx, &obs_space, &action_space, &names), Axis::new(dy, &obs_space, &action_space, &names));
    let cells = ax.points.len() * ay.points.len();
    let (mut grid_obs, mut grid_act) = (Vec::with_capacity(cells * obs_dim), Vec::with_capacity(cells * act_dim));
    for &vy in &ay.points {
        for &vx in &ax.points {
            let (mut o, mut a) = (base_obs.clone(), base_act.clone());
            dx.set(vx, &mut o, &mut a);
            dy.set(vy, &mut o, &mut a);
            grid_obs.extend(o);
            grid_act.extend(a);
        }
    }
    let learned = learned_reward(&weights, &grid_obs, &grid_act, obs_dim).map_err(|e| anyhow!("reward.safetensors: {e}"))?;
    let truth: Option<Vec<f64>> = (0..cells)
        .map(|k| env.reward_function(&grid_obs[k * obs_dim..(k + 1) * obs_dim], &grid_act[k * act_dim..(k + 1) * act_dim]))
        .collect();

    // IQ-Learn's reward Q(s, a) - γ V(s') needs a next state: a map has
    // none, so it is drawn with s' = s.
    let learned_label = if spec.algo() == AlgoKind::IqLearn { "learned reward (s' = s)" } else { "learned reward" };
    let panels: Vec<(&str, Vec<f64>)> = std::iter::once((learned_label, learned)).chain(truth.map(|t| ("true reward", t))).collect();
    let title = format!("{} on {}: reward over {} and {}", spec.algo().name(), policy.env.id, ax.label, ay.label);
    draw_heatmaps(out, &title, &fixed_values([dx, dy], &base_obs, &base_act, &names), &panels, [&ax, &ay])
}

/// The inputs `--fix` sets (DIM=VALUE; every other one 0).
fn fixed_inputs(fix: &[String], obs_dim: usize, action_space: &Space) -> anyhow::Result<(Vec<f32>, Vec<f32>)> {
    let act_dim = action_space.flat_dim();
    let (mut obs, mut act) = (vec![0f32; obs_dim], vec![0f32; act_dim]);
    for item in fix {
        let (name, value) = item.split_once('=').ok_or_else(|| anyhow!("--fix {item}: expected DIM=VALUE"))?;
        let value: f64 = value.parse().map_err(|_| anyhow!("--fix {item}: {value} is not a number"))?;
        let dim = parse_dim(name, obs_dim, act_dim, "--fix")?;
        // A discrete action is one of its values, never a point between two.
        if let (Dim::Act(_), Space::Discrete { n }) = (dim, action_space)
            && (value.fract() != 0.0 || !(0.0..*n as f64).contains(&value))
        {
            bail!("--fix {item}: the action is discrete, one of 0..{}", n - 1);
        }
        dim.set(value, &mut obs, &mut act);
    }
    Ok((obs, act))
}

/// A row of heatmap panels over the axes `[x, y]`, under the title and
/// the fixed inputs' values.
fn draw_heatmaps(out: &Path, title: &str, fixed: &[String], panels: &[(&str, Vec<f64>)], [ax, ay]: [&Axis; 2]) -> anyhow::Result<()> {
    let width = PANEL_WIDTH * panels.len() as u32;
    let fixed = wrap_fixed(fixed, (width / 9) as usize);
    let root = BitMapBackend::new(out, (width, 600 + 20 * fixed.len() as u32)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let root = root.titled(title, ("sans-serif", font_to_fit(title, width, 22))).map_err(plot_error)?;
    let (notes, root) = root.split_vertically(20 * fixed.len() as u32 + 10);
    for (k, line) in fixed.iter().enumerate() {
        let style = ("sans-serif", 15).into_font().color(&BLACK).pos(Pos::new(HPos::Center, VPos::Top));
        notes.draw_text(line, &style, (width as i32 / 2, 20 * k as i32)).map_err(plot_error)?;
    }
    for (area, (name, values)) in root.split_evenly((1, panels.len())).iter().zip(panels) {
        heatmap_panel(area, name, values, ax, ay)?;
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

/// One heatmap with its colour bar (and its note if it is constant).
fn heatmap_panel(area: &Area, name: &str, values: &[f64], ax: &Axis, ay: &Axis) -> anyhow::Result<()> {
    let (map, bar) = area.split_horizontally(PANEL_WIDTH - BAR_WIDTH);
    let color_of = unit_colors(values);
    let mut chart = ChartBuilder::on(&map)
        .caption(name, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(if ay.categories.is_empty() { 60 } else { 130 })
        .build_cartesian_2d(ax.range(), ay.range())
        .map_err(plot_error)?;
    chart
        .configure_mesh()
        .disable_mesh()
        .x_labels(ax.ticks())
        .y_labels(ay.ticks())
        .x_label_formatter(&|v| ax.tick(*v))
        .y_label_formatter(&|v| ay.tick(*v))
        .x_desc(&ax.label)
        .y_desc(&ay.label)
        .draw()
        .map_err(plot_error)?;
    chart
        .draw_series(ay.points.iter().flat_map(|&cy| ax.points.iter().map(move |&cx| (cx, cy))).zip(values).map(|((cx, cy), v)| {
            let (hx, hy) = (ax.width / 2.0, ay.width / 2.0);
            Rectangle::new([(cx - hx, cy - hy), (cx + hx, cy + hy)], color_of(*v).filled())
        }))
        .map_err(plot_error)?;
    constant_label(&chart.plotting_area().strip_coord_spec(), values)?;
    colour_bar(&bar, values)?;
    Ok(())
}

const PANEL_WIDTH: u32 = 660;
const BAR_WIDTH: u32 = 110;

/// Writes a constant panel's note across its middle.
fn constant_label(area: &Area, values: &[f64]) -> anyhow::Result<()> {
    let Some(note) = constant_note(values) else { return Ok(()) };
    let (w, h) = area.dim_in_pixel();
    let centre = (w as i32 / 2, h as i32 / 2);
    area.draw(&Rectangle::new([(centre.0 - 130, centre.1 - 16), (centre.0 + 130, centre.1 + 16)], WHITE.mix(0.85).filled()))
        .map_err(plot_error)?;
    let style = ("sans-serif", 18).into_font().color(&BLACK).pos(Pos::new(HPos::Center, VPos::Center));
    area.draw_text(&note, &style, centre).map_err(plot_error)?;
    Ok(())
}

/// A colour bar: the panel's colours against the values they stand for,
/// labelled with the least and greatest value and four between.
fn colour_bar(area: &Area, values: &[f64]) -> anyhow::Result<()> {
    let (lo, hi) = min_max(values.iter().copied());
    let (lo, hi) = if hi - lo > 1e-12 { (lo, hi) } else { (lo - 0.5, hi + 0.5) };
    let mut chart = ChartBuilder::on(area)
        .caption("value", ("sans-serif", 15))
        .margin(12)
        .margin_right(70)
        .x_label_area_size(45)
        .build_cartesian_2d(0f64..1f64, lo..hi)
        .map_err(plot_error)?;
    const STEPS: usize = 100;
    let step = (hi - lo) / STEPS as f64;
    chart
        .draw_series((0..STEPS).map(|k| {
            let v = lo + step * k as f64;
            Rectangle::new([(0.0, v), (1.0, v + step)], ViridisRGB::get_color(k as f32 / (STEPS - 1) as f32).filled())
        }))
        .map_err(plot_error)?;
    // The labels by hand, right of the bar: plotters' mesh drops them on an
    // area this narrow.
    let style = ("sans-serif", 13).into_font().color(&BLACK).pos(Pos::new(HPos::Left, VPos::Center));
    chart
        .draw_series((0..6).map(|k| {
            let v = lo + (hi - lo) * k as f64 / 5.0;
            EmptyElement::at((1.0, v)) + PathElement::new(vec![(0, 0), (4, 0)], BLACK) + Text::new(short_number(v), (7, 0), style.clone())
        }))
        .map_err(plot_error)?;
    Ok(())
}

/// MaxEnt IRL's tabular reward (reward.json) as the grid it lives on,
/// beside the true reward, each with a colour bar of its values.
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
    let width = 2 * PANEL_WIDTH;
    let root = BitMapBackend::new(out, (width, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let title =
        format!("maxent on {}: reward per cell, correlation {:.3}", spec.env_label(), result["correlation"].as_f64().unwrap_or(f64::NAN));
    let root = root.titled(&title, ("sans-serif", font_to_fit(&title, width, 22))).map_err(plot_error)?;
    for (area, (name, values)) in root.split_evenly((1, 2)).iter().zip(&panels) {
        let (map, bar) = area.split_horizontally(PANEL_WIDTH - BAR_WIDTH);
        let color_of = unit_colors(values);
        let mut chart = ChartBuilder::on(&map)
            .caption(*name, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(45)
            .y_label_area_size(40)
            .build_cartesian_2d(-0.5..size as f64 - 0.5, size as f64 - 0.5..-0.5)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(integer_tick_count(0.0, size as f64 - 1.0))
            .y_labels(integer_tick_count(0.0, size as f64 - 1.0))
            .x_label_formatter(&|v| integer_tick(*v))
            .y_label_formatter(&|v| integer_tick(*v))
            .x_desc("column")
            .y_desc("row")
            .draw()
            .map_err(plot_error)?;
        chart
            .draw_series(values.iter().enumerate().map(|(k, v)| {
                let (row, col) = ((k / size) as f64, (k % size) as f64);
                Rectangle::new([(col - 0.5, row - 0.5), (col + 0.5, row + 0.5)], color_of(*v).filled())
            }))
            .map_err(plot_error)?;
        constant_label(&chart.plotting_area().strip_coord_spec(), values)?;
        colour_bar(&bar, values)?;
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
    if !path.exists() {
        bail!(
            "{}: no dynamics_rollouts.csv, so not a dynamics job (it holds {}); `irl plot curves {}` draws its learning curves",
            dir.display(),
            holdings(dir),
            dir.display()
        );
    }
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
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
            chart
                .configure_mesh()
                .x_labels(integer_tick_count(0.0, steps))
                .x_label_formatter(&|v| integer_tick(*v))
                .x_desc("step")
                .draw()
                .map_err(plot_error)?;
            chart.draw_series(LineSeries::new(logged, BLACK.stroke_width(2))).map_err(plot_error)?;
            chart.draw_series(LineSeries::new(model, RED.stroke_width(2))).map_err(plot_error)?;
        }
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn spec(text: &str) -> JobSpec {
        JobSpec::parse(&format!("{text}[demos]\npath = \"demos.safetensors\"\n")).expect("a valid job")
    }

    fn names_of(job: &JobSpec) -> (Box<dyn irl_core::Env>, InputNames) {
        let env = job.policy().expect("a policy job").env.make("env", None).expect("an env");
        let names = InputNames {
            obs: irl_core::envs::observation_labels(env.as_ref()),
            act: irl_core::envs::action_labels(env.as_ref()),
            action_values: irl_core::envs::action_value_labels(env.as_ref()),
        };
        (env, names)
    }

    const CARTPOLE: &str = "algo = \"gail\"\n[env]\nid = \"CartPole-v1\"\n";

    #[test]
    fn an_integer_axis_labels_integers_only() {
        let labels: Vec<String> = [1.0, 1.2, 1.4, 1.5, 2.0, 10.0].iter().map(|v| integer_tick(*v)).collect();
        assert_eq!(labels, ["1", "", "", "", "2", "10"]);
        assert_eq!(integer_tick_count(1.0, 2.0), 2);
        assert_eq!(integer_tick_count(1.0, 3.0), 3);
        assert_eq!(integer_tick_count(1.0, 500.0), 10);
    }

    #[test]
    fn a_constant_panel_says_so_and_a_varying_one_does_not() {
        assert_eq!(constant_note(&[1.0; 60]).as_deref(), Some("constant: 1.0 everywhere"));
        assert_eq!(constant_note(&[-0.25, -0.25]).as_deref(), Some("constant: -0.25 everywhere"));
        assert_eq!(constant_note(&[0.0, 0.5, 1.0]), None);
    }

    #[test]
    fn heatmap_axes_and_fixed_values_use_the_environments_names() {
        let job = spec(CARTPOLE);
        let (env, names) = names_of(&job);
        let (obs, act) = (env.observation_space(), env.action_space());
        let labels: Vec<String> = (0..4).map(|k| Axis::new(Dim::Obs(k), obs, act, &names).label).collect();
        assert_eq!(labels, ["cart position", "cart velocity", "pole angle", "pole angular velocity"]);
        let fixed = fixed_values([Dim::Obs(0), Dim::Obs(1)], &[0.0, 0.0, 0.05, 0.0], &[1.0], &names);
        assert_eq!(fixed, ["pole angle = 0.05", "pole angular velocity = 0.00", "action = 1 (push right)"]);
        assert_eq!(wrap_fixed(&fixed, 200), ["fixed: pole angle = 0.05, pole angular velocity = 0.00, action = 1 (push right)"]);
        assert_eq!(wrap_fixed(&fixed, 40).len(), 3);

        let pendulum = spec("algo = \"gail\"\n[env]\nid = \"Pendulum-v1\"\n");
        let (_, names) = names_of(&pendulum);
        assert_eq!(names.obs, ["cos θ", "sin θ", "angular velocity"]);
        assert_eq!(dim_label(Dim::Angle { cos: 0, sin: 1 }, &names.obs, &names.act), "θ (from sin θ and cos θ)");
        let lunar = spec("algo = \"gail\"\n[env]\nid = \"LunarLander-v3\"\n");
        let (_, names) = names_of(&lunar);
        assert_eq!(names.obs.len(), 8);
        assert_eq!(names.obs[4], "angle");
        assert_eq!(names.action_values[2], "2 (fire main engine)");
        let uav = spec("algo = \"gail\"\n[env]\nid = \"uav-landing\"\n");
        let (_, names) = names_of(&uav);
        assert_eq!((names.obs[9].as_str(), names.obs[12].as_str()), ("roll rate", "pad dx"));
        assert_eq!(names.act, ["roll rate command", "pitch rate command"]);
    }

    #[test]
    fn a_discrete_action_is_drawn_as_its_values() {
        let job = spec(CARTPOLE);
        let (env, names) = names_of(&job);
        let axis = Axis::new(Dim::Act(0), env.observation_space(), env.action_space(), &names);
        assert_eq!(axis.points, [0.0, 1.0]);
        assert_eq!(axis.range(), -0.5..1.5);
        let ticks: Vec<String> = [0.0, 0.5, 1.0].iter().map(|v| axis.tick(*v)).collect();
        assert_eq!(ticks, ["0 (push left)", "", "1 (push right)"]);
    }

    #[test]
    fn a_title_never_has_a_question_mark_and_says_when_a_job_did_not_finish() {
        let job = spec(CARTPOLE);
        // A cancelled job's directory: spec.toml, metrics.csv, no summary.json.
        let title = job_title(None, Some(&job));
        assert_eq!(title, "gail on CartPole-v1 (unfinished: cancelled, failed or interrupted)");
        assert_eq!(job_title(None, None), "job (unfinished: cancelled, failed or interrupted)");
        let summary = serde_json::json!({"algo": "gail", "env_id": ""});
        assert_eq!(job_title(Some(&summary), Some(&job)), "gail on CartPole-v1");
        assert!(!job_title(Some(&serde_json::json!({})), None).contains('?'));
    }

    #[test]
    fn a_single_point_gets_an_axis_with_room() {
        let (lo, hi) = bounds(&[(1.0, 0.69)], &[]);
        assert!(lo < 0.67 && hi > 0.71 && hi - lo < 0.1, "{lo}..{hi}");
    }

    #[test]
    fn a_long_title_gets_a_font_that_fits_its_width() {
        let title = "gail on LunarLander-v3: reward over x position and y position, with a long tail of words";
        let size = font_to_fit(title, 660, 22);
        assert!(size < 22 && 0.6 * size as f64 * title.chars().count() as f64 <= 640.0, "{size}");
        assert_eq!(font_to_fit("short", 1000, 22), 22);
    }
}
