//! `irl run`: the whole pipeline — the demonstrations if missing (the
//! scripted pilot, or an expert trained and recorded), training, export —
//! on an embedded server or a running one.

use std::path::{Path, PathBuf};

use anyhow::bail;

use crate::remote::{Remote, connect, export, finish_message, submit, submit_toml};
use crate::runfile::RunFile;
use crate::watch::{Output, watch};
use crate::{demos, embedded};

/// What `irl run` was asked.
pub(crate) struct RunArgs {
    pub(crate) job: PathBuf,
    pub(crate) workers: usize,
    pub(crate) slots: usize,
    pub(crate) out: Option<PathBuf>,
    pub(crate) json: bool,
    pub(crate) seed: Option<u64>,
    /// A running server to use instead of an embedded one.
    pub(crate) remote: Option<Remote>,
}
/// `irl run`: the pipeline on the remote server if given, else on an
/// embedded server with its workers.
pub(crate) async fn run(args: RunArgs) -> anyhow::Result<()> {
    if args.workers == 0 || args.slots == 0 {
        bail!("--workers and --slots must be at least 1");
    }
    let run_file = RunFile::load(&args.job, args.seed)?;
    let out = args.out.unwrap_or_else(|| PathBuf::from("runs").join(&run_file.spec.name));
    if out.exists() && !out.is_dir() {
        bail!("--out {}: exists and is not a directory", out.display());
    }
    // One run per output directory: a second one would overwrite the files.
    let _lock = irl_plumbing::lock::DirLock::acquire(&out, "irl run").map_err(|e| anyhow::anyhow!("--out: {e}"))?;
    if let Some(remote) = &args.remote {
        return run_pipeline(remote, &run_file, &out, args.json).await;
    }
    let embedded = embedded::Embedded::start(out.join("server"), args.workers, args.slots).await?;
    let result = run_pipeline(&Remote::embedded(&embedded.url), &run_file, &out, args.json).await;
    embedded.stop().await;
    result
}
async fn run_pipeline(remote: &Remote, run_file: &RunFile, out: &Path, json: bool) -> anyhow::Result<()> {
    let mut client = connect(remote).await?;
    ensure_demos(remote, run_file, out, json).await?;
    let id = submit(&mut client, run_file).await?;
    let info = watch(remote, &id, run_file.spec.algo().name(), Output::pick(json)).await?;
    finish_message(&info)?;
    export(&mut client, &id, out).await?;
    let summary = std::fs::read_to_string(out.join("summary.json")).unwrap_or_default();
    if json {
        // stdout stays JSON lines: the summary is one more.
        let summary: serde_json::Value = serde_json::from_str(&summary).unwrap_or_default();
        println!("{}", serde_json::json!({ "summary": summary }));
    } else {
        println!("{summary}");
    }
    eprintln!("artifacts in {}", out.display());
    Ok(())
}
/// Makes the job's demo file if it does not exist yet: with the scripted
/// pilot (`[pilot]`), or by training an expert (`[expert]`, its artifacts
/// in `out/expert`) and recording its episodes.
pub(crate) async fn ensure_demos(remote: &Remote, run_file: &RunFile, out: &Path, json: bool) -> anyhow::Result<()> {
    let Some(demos_path) = run_file.demos_path.as_ref().filter(|p| !p.exists()) else { return Ok(()) };
    let demo_env = run_file.demo_env()?;
    let demos = if let Some(pilot) = &run_file.pilot {
        eprintln!("demos {} not found: flying {} episodes with the scripted pilot", demos_path.display(), pilot.episodes);
        let mut options = demo_env.options.clone();
        // The pilot needs no wall clock, whatever the job's.
        options.insert("clock_speed".into(), 0.0.into());
        let demos = demos::fly_scripted_pilot(&demo_env.id, &options, pilot.episodes, pilot.seed)?;
        let metrics = irl_core::trajectory::mean_episode_metrics(&demos.episodes);
        eprintln!("pilot demos: {metrics:?}, mean return {:.2}, to {}", demos.mean_return(), demos_path.display());
        demos
    } else {
        record_expert(remote, run_file, out, json).await?
    };
    demos.save(demos_path)?;
    Ok(())
}
/// Trains the `[expert]` on the true reward and records its episodes.
async fn record_expert(remote: &Remote, run_file: &RunFile, out: &Path, json: bool) -> anyhow::Result<irl_core::demos::Demos> {
    let demos_path = run_file.demos_path.as_ref().expect("called for a missing demo file");
    let (Some(expert_spec), Some(cfg)) = (run_file.expert_spec(), run_file.expert.as_ref()) else {
        bail!("demos.path: {} does not exist, and the job file has no [expert] or [pilot] table to make it", demos_path.display());
    };
    eprintln!("demos {} not found: training an expert with PPO on the true reward", demos_path.display());
    let mut client = connect(remote).await?;
    let id = submit_toml(&mut client, expert_spec.to_toml(), Vec::new(), Vec::new()).await?;
    let info = watch(remote, &id, "expert", Output::pick(json)).await?;
    finish_message(&info)?;
    let expert_dir = out.join("expert");
    export(&mut client, &id, &expert_dir).await?;
    let demo_env = run_file.demo_env()?;
    let opts = demos::RecordOptions {
        env_id: &demo_env.id,
        env_options: &demo_env.options,
        episodes: cfg.episodes,
        min_return: cfg.min_return,
        seed: irl_core::seed::SeedStream::DemoRecording.of(run_file.spec.seed),
        deterministic: cfg.deterministic,
    };
    let (demos, attempts) = demos::record(&expert_dir.join("policy.safetensors"), &opts)?;
    eprintln!(
        "recorded {} expert episodes ({} attempts), mean return {:.1}, to {}",
        demos.episodes.len(),
        attempts,
        demos.mean_return(),
        demos_path.display()
    );
    Ok(demos)
}
