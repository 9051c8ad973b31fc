//! `irl study`: the number-of-demonstrations grid of the GAIL paper's
//! figures. One job per (demo count, seed), all submitted at once so the
//! service runs them in parallel over its workers; then a table and a PNG of
//! normalized return against the number of expert trajectories.

use std::path::Path;
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use indicatif::{ProgressBar, ProgressStyle};
use irl_core::demos::Demos;
use irl_proto::v1 as pb;
use plotters::prelude::*;

use crate::cli::Study;
use crate::remote::{Client, Remote, connect, finish_message, submit_toml};
use crate::runfile::{JobUploads, RunFile};
use irl_core::stats::mean_std;

/// `irl study`: on `remote` if given (--server), else on an embedded
/// server with `--workers` workers.
pub(crate) async fn command(args: Study, remote: Option<Remote>) -> anyhow::Result<()> {
    if let Some(remote) = remote {
        return study(&remote, &args).await;
    }
    let embedded = crate::embedded::Embedded::start(args.out.join("server"), args.workers.max(1), 1, false).await?;
    let result = study(&Remote::embedded(&embedded.url), &args).await;
    embedded.stop().await;
    result
}

/// One cell of the grid, once its job has finished.
struct Cell {
    demos: usize,
    seed: u64,
    normalized: f64,
    final_return: f64,
    env_steps: u64,
    steps_to_target: Option<u64>,
    /// Training seconds (evaluation excluded) to the target.
    seconds_to_target: Option<f64>,
    /// The first evaluation at >= 90% normalized (the GAIL paper's and this
    /// project's yardstick, whatever the job's own stopping target).
    to_90: Option<Milestone>,
}

#[derive(Clone, Copy)]
struct Milestone {
    env_steps: u64,
    train_seconds: f64,
}

/// When a job's evaluations first reached `level` normalized, from its
/// metrics.csv; a job without rollouts (BC) is there at step 0 if its final
/// return is.
fn first_reaching(job_dir: &Path, level: f64, final_normalized: f64, train_seconds: f64) -> anyhow::Result<Option<Milestone>> {
    let path = job_dir.join("metrics.csv");
    let metrics = irl_plot::Metrics::read(&path)?;
    let column = |name: &str| metrics.column(name).ok_or_else(|| anyhow!("{} has no {name} column", path.display()));
    let (steps_col, seconds_col, norm_col) = (column("env_steps")?, column("train_seconds")?, column("normalized_return")?);
    for row in &metrics.rows {
        let number = |col: usize| row.get(col).copied().flatten();
        if number(norm_col).is_some_and(|n| n >= level) {
            return Ok(Some(Milestone {
                env_steps: number(steps_col).unwrap_or(0.0) as u64,
                train_seconds: number(seconds_col).unwrap_or(0.0),
            }));
        }
    }
    Ok((metrics.rows.is_empty() && final_normalized >= level).then_some(Milestone { env_steps: 0, train_seconds }))
}

async fn study(remote: &Remote, args: &Study) -> anyhow::Result<()> {
    if args.demos.is_empty() || args.demos.contains(&0) {
        bail!("--demos: a list of positive episode counts, e.g. 1,4,10,25");
    }
    if args.seeds == 0 {
        bail!("--seeds: must be at least 1");
    }
    let run_file = study_job(args)?;
    let demos_path = run_file.demos_path.clone().ok_or_else(|| anyhow!("{}: a study needs a [demos] table", args.job.display()))?;

    let mut client = connect(remote).await?;
    crate::run::ensure_demos(remote, &run_file, &args.out, false).await?;
    let all_demos = Demos::load(&demos_path)?;
    let most = *args.demos.iter().max().expect("non-empty");
    if all_demos.episodes.len() < most {
        bail!("--demos: {most} requested, but {} holds {} episodes", demos_path.display(), all_demos.episodes.len());
    }
    // Every cell is normalized by the same expert: the mean of all demos.
    let expert_return = run_file.policy()?.eval.expert_return.unwrap_or_else(|| all_demos.mean_return());
    let grid = Grid { run_file: &run_file, demos_path: &demos_path, expert_return };
    let jobs = grid.submit(&mut client, remote, args).await?;
    let finished = wait_for_all(&mut client, &jobs).await?;
    let mut cells = Vec::new();
    for ((id, n, seed), info) in jobs.iter().zip(finished) {
        finish_message(&info)?;
        let dir = args.out.join("jobs").join(format!("demos{n}-seed{seed}"));
        crate::export::export(&mut client, remote, id, &dir).await?;
        cells.push(cell(&dir, *n, *seed)?);
    }
    write_outputs(&args.out, &run_file, expert_return, &args.demos, &cells)
}

/// The job file with --algo and --env applied, checked.
fn study_job(args: &Study) -> anyhow::Result<RunFile> {
    let mut run_file = RunFile::load(&args.job, None)?;
    let mut policy = run_file.policy()?.clone();
    if let Some(algo) = &args.algo {
        let kind = irl_jobfile::AlgoKind::from_name(algo).ok_or_else(|| anyhow!("--algo {algo}: not an algorithm"))?;
        policy = policy.with_algo(kind).map_err(|e| anyhow!("--algo {algo}: {e}"))?;
    }
    if let Some(env) = &args.env {
        policy.env.id = env.clone();
    }
    policy.validate().map_err(|e| anyhow!("{}: {e}", args.job.display()))?;
    run_file.spec.kind = irl_jobfile::JobKind::Policy(policy);
    Ok(run_file)
}

/// What every job of the grid shares.
struct Grid<'a> {
    run_file: &'a RunFile,
    demos_path: &'a Path,
    expert_return: f64,
}

impl Grid<'_> {
    /// Submits one job per (number of demos, seed): (id, demos, seed).
    async fn submit(&self, client: &mut Client, remote: &Remote, args: &Study) -> anyhow::Result<Vec<(String, usize, u64)>> {
        let demo_bytes = std::fs::read(self.demos_path).with_context(|| format!("cannot read {}", self.demos_path.display()))?;
        let uploads = JobUploads { demos: demo_bytes, ..self.run_file.uploads()? };
        let mut jobs = Vec::new();
        for &n in &args.demos {
            for s in 0..args.seeds {
                let mut spec = self.run_file.spec.clone();
                let seed = self.run_file.spec.seed + s;
                spec.seed = seed;
                spec.name = format!("study-{}-{}-demos{n}-seed{seed}", spec.algo().name(), spec.env_label());
                let policy = spec.policy_mut().expect("a policy job");
                policy.eval.expert_return = Some(self.expert_return);
                if let Some(d) = policy.demos.as_mut() {
                    d.episodes = Some(n);
                }
                let id = submit_toml(client, remote, spec.to_toml(), uploads.clone()).await?;
                jobs.push((id, n, seed));
            }
        }
        Ok(jobs)
    }
}

/// Polls the jobs until every one has ended, with a bar of how many have.
async fn wait_for_all(client: &mut Client, jobs: &[(String, usize, u64)]) -> anyhow::Result<Vec<pb::JobInfo>> {
    let bar = ProgressBar::new(jobs.len() as u64);
    bar.set_style(ProgressStyle::with_template("{bar:40} {pos}/{len} jobs done, {elapsed} {msg}").expect("valid template"));
    let mut finished: Vec<Option<pb::JobInfo>> = vec![None; jobs.len()];
    while finished.iter().any(Option::is_none) {
        for (slot, (id, _, _)) in finished.iter_mut().zip(jobs) {
            if slot.is_some() {
                continue;
            }
            let info =
                client.get_job(pb::GetJobRequest { job_id: id.clone() }).await.map_err(|s| anyhow!("{id}: {}", s.message()))?.into_inner();
            if crate::watch::is_final(info.state) {
                bar.inc(1);
                *slot = Some(info);
            }
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
    }
    bar.finish_and_clear();
    Ok(finished.into_iter().flatten().collect())
}

/// A finished job's cell, from its exported summary and metrics.
fn cell(dir: &Path, demos: usize, seed: u64) -> anyhow::Result<Cell> {
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json"))?)?;
    let normalized = summary["final_normalized_return"].as_f64().unwrap_or(f64::NAN);
    Ok(Cell {
        demos,
        seed,
        normalized,
        to_90: first_reaching(dir, 0.9, normalized, summary["train_seconds"].as_f64().unwrap_or(0.0))?,
        final_return: summary["final_return_mean"].as_f64().unwrap_or(f64::NAN),
        env_steps: summary["env_steps"].as_u64().unwrap_or(0),
        steps_to_target: summary["target_reached_env_steps"].as_u64(),
        seconds_to_target: summary["target_reached_train_seconds"].as_f64(),
    })
}

fn write_outputs(out: &Path, run_file: &RunFile, expert_return: f64, demo_counts: &[usize], cells: &[Cell]) -> anyhow::Result<()> {
    let spec = &run_file.spec;
    let mut csv = String::from(
        "demos,seed,normalized_return,final_return,env_steps,env_steps_to_target,train_seconds_to_target,env_steps_to_90,train_seconds_to_90\n",
    );
    for c in cells {
        let target = c.steps_to_target.map(|s| s.to_string()).unwrap_or_default();
        let seconds = c.seconds_to_target.map(|s| format!("{s:.3}")).unwrap_or_default();
        let steps_90 = c.to_90.map(|m| m.env_steps.to_string()).unwrap_or_default();
        let seconds_90 = c.to_90.map(|m| format!("{:.3}", m.train_seconds)).unwrap_or_default();
        csv += &format!(
            "{},{},{},{},{},{target},{seconds},{steps_90},{seconds_90}\n",
            c.demos, c.seed, c.normalized, c.final_return, c.env_steps
        );
    }
    irl_core::write_atomically(&out.join("study.csv"), csv.as_bytes())?;

    let seeds = cells.iter().filter(|c| c.demos == demo_counts[0]).count();
    let column = if seeds > 1 { "normalized return (mean ± std)" } else { "normalized return" };
    let mut table = format!(
        "{} on {}, normalized by the expert's {expert_return:.1} (mean of all demos); {seeds} {} per row\n\n| demos | {column} | true return | env steps | reached target | median env steps to 90% | median train seconds to 90% |\n|---|---|---|---|---|---|---|\n",
        spec.algo().name(),
        spec.env_label(),
        if seeds == 1 { "seed" } else { "seeds" }
    );
    let mut points = Vec::new();
    for &n in demo_counts {
        let row: Vec<&Cell> = cells.iter().filter(|c| c.demos == n).collect();
        let (mean, std) = mean_std(&row.iter().map(|c| c.normalized).collect::<Vec<_>>());
        let (ret, _) = mean_std(&row.iter().map(|c| c.final_return).collect::<Vec<_>>());
        let (steps, _) = mean_std(&row.iter().map(|c| c.env_steps as f64).collect::<Vec<_>>());
        let reached = row.iter().filter(|c| c.steps_to_target.is_some()).count();
        let milestones: Vec<Milestone> = row.iter().filter_map(|c| c.to_90).collect();
        let (steps_90, seconds_90) = if milestones.is_empty() {
            (format!("- (0/{})", row.len()), "-".to_string())
        } else {
            let steps = median(milestones.iter().map(|m| m.env_steps as f64).collect());
            let seconds = median(milestones.iter().map(|m| m.train_seconds).collect());
            (format!("{steps:.0} ({}/{})", milestones.len(), row.len()), format!("{seconds:.1}"))
        };
        table += &format!(
            "| {n} | {} | {ret:.1} | {steps:.0} | {reached}/{} | {steps_90} | {seconds_90} |\n",
            mean_pm(mean, std, row.len()),
            row.len()
        );
        points.push((n as f64, mean, std));
    }
    irl_core::write_atomically(&out.join("study.md"), table.as_bytes())?;
    plot(&out.join("study.png"), &format!("{} on {}", spec.algo().name(), spec.env_label()), &points, expert_return, seeds)?;
    println!("{table}");
    eprintln!("study.md, study.csv, study.png and each job's artifacts in {}", out.display());
    Ok(())
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    let mid = values.len() / 2;
    if values.len() % 2 == 1 { values[mid] } else { (values[mid - 1] + values[mid]) / 2.0 }
}

/// A mean over seeds, with its spread only where there is one (a single
/// seed has none to show).
pub(crate) fn mean_pm(mean: f64, std: f64, seeds: usize) -> String {
    if seeds > 1 { format!("{mean:.3} ± {std:.3}") } else { format!("{mean:.3}") }
}

/// Normalized return against the number of demonstrations, with the
/// expert's level (1) labelled with its return, and error bars of the
/// spread over seeds where there are several.
fn plot(path: &Path, title: &str, points: &[(f64, f64, f64)], expert_return: f64, seeds: usize) -> anyhow::Result<()> {
    irl_plot::register_fonts();
    let err = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", path.display());
    let max_x = points.iter().map(|p| p.0).fold(1.0, f64::max);
    let lo = points.iter().map(|p| p.1 - p.2).fold(0.0, f64::min).min(0.0);
    let hi = points.iter().map(|p| p.1 + p.2).fold(1.1, f64::max);
    let root = BitMapBackend::new(path, (800, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let right = (max_x * 1.05).max(max_x + 0.5);
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", irl_plot::font_to_fit(title, 800, 24)))
        .margin(15)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..right, lo..hi)
        .map_err(|e| err(&e))?;
    chart
        .configure_mesh()
        .x_labels(irl_plot::integer_tick_count(0.0, right))
        .x_label_formatter(&|v| irl_plot::integer_tick(*v))
        .x_desc("expert trajectories")
        .y_desc("normalized return (1 = expert, 0 = random)")
        .draw()
        .map_err(|e| err(&e))?;
    chart
        .draw_series(LineSeries::new([(0.0, 1.0), (right, 1.0)], GREEN.stroke_width(1)))
        .map_err(|e| err(&e))?
        .label(format!("expert (return {expert_return:.1})"))
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], GREEN));
    let policy = if seeds > 1 { format!("policy (mean ± std over {seeds} seeds)") } else { "policy (1 seed)".to_string() };
    chart
        .draw_series(LineSeries::new(points.iter().map(|p| (p.0, p.1)), BLUE.stroke_width(2)))
        .map_err(|e| err(&e))?
        .label(policy)
        .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLUE));
    if seeds > 1 {
        chart
            .draw_series(points.iter().map(|&(x, y, s)| ErrorBar::new_vertical(x, y - s, y, y + s, BLUE.filled(), 8)))
            .map_err(|e| err(&e))?;
    }
    chart.draw_series(points.iter().map(|&(x, y, _)| Circle::new((x, y), 4, BLUE.filled()))).map_err(|e| err(&e))?;
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_seed_shows_no_spread_and_several_do() {
        assert_eq!(mean_pm(0.8, 0.0, 1), "0.800");
        assert_eq!(mean_pm(0.8, 0.05, 3), "0.800 ± 0.050");
    }

    #[test]
    fn the_study_plot_draws_for_one_seed_and_for_several() {
        let dir = std::env::temp_dir().join(format!("irl-study-plot-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let points = [(1.0, 0.4, 0.0), (2.0, 0.9, 0.0)];
        plot(&dir.join("one.png"), "gail on CartPole-v1", &points, 500.0, 1).unwrap();
        plot(&dir.join("three.png"), "gail on CartPole-v1", &[(1.0, 0.4, 0.1), (4.0, 0.9, 0.05)], 500.0, 3).unwrap();
        assert!(std::fs::metadata(dir.join("one.png")).unwrap().len() > 1000);
        if std::env::var_os("IRL_KEEP_TEST_PLOTS").is_none() {
            std::fs::remove_dir_all(&dir).unwrap();
        }
    }
}
