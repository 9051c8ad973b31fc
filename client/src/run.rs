//! `irl run`: the whole pipeline — the demonstrations if missing (the
//! scripted pilot, or an expert trained and recorded), training, export —
//! on an embedded server or a running one.
//!
//! Ctrl-C stops an embedded run gracefully: the server checkpoints the job,
//! what it has (the policy so far, its curves) is copied to `--out`, and
//! `irl run JOB --out OUT --resume` continues it from the checkpoint.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::{anyhow, bail};
use irl_proto::v1 as pb;

use crate::cli::Run;
use crate::export::export;
use crate::remote::{Client, Remote, answer, connect, finish_message, submit_toml};
use crate::runfile::{JobUploads, RunFile};
use crate::watch::{Output, is_final, watch};
use crate::{demos, embedded};

/// The job the pipeline is waiting for, and where its artifacts go: what
/// Ctrl-C saves.
type Current = Arc<Mutex<Option<(String, PathBuf)>>>;

/// `irl run`: the pipeline on `remote` if given (--server), else on an
/// embedded server with its workers.
pub(crate) async fn command(args: Run, remote: Option<Remote>) -> anyhow::Result<()> {
    if args.workers == Some(0) || args.slots == 0 {
        bail!("--workers and --slots must be at least 1");
    }
    let run_file = RunFile::load(&args.job, args.seed)?;
    let workers = args.workers.unwrap_or_else(|| default_workers(&run_file.spec, args.slots));
    let out = args.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(&run_file.spec.name));
    if out.exists() && !out.is_dir() {
        bail!("--out {}: exists and is not a directory", out.display());
    }
    // One run per output directory: a second one would overwrite the files.
    let _lock = irl_plumbing::lock::DirLock::acquire(&out, "irl run").map_err(|e| anyhow!("--out: {e}"))?;
    let pipeline = Pipeline { run_file: &run_file, out: &out, json: args.json, adopt: args.resume, current: Current::default() };
    if let Some(remote) = &remote {
        if args.resume {
            bail!("--resume continues an embedded run; on a server, the server resumes its jobs itself (irl watch follows one)");
        }
        return pipeline.run(remote).await;
    }
    if args.resume && !out.join("server").join("irl.sqlite").is_file() {
        bail!("--resume: {} holds no earlier run to continue", out.display());
    }
    check_slots(&run_file.spec, workers * args.slots)?;
    let embedded = embedded::Embedded::start(out.join("server"), workers, args.slots, args.resume).await?;
    let remote = Remote::embedded(&embedded.url);
    let finished = tokio::select! {
        result = pipeline.run(&remote) => Some(result),
        _ = tokio::signal::ctrl_c() => None,
    };
    let Some(result) = finished else {
        pipeline.interrupt(embedded, &args.job).await;
        std::process::exit(130);
    };
    embedded.stop().await;
    result
}

/// Two workers, or enough of `slots` slots for an off-policy job's actors
/// and one more for its evaluations.
fn default_workers(spec: &irl_jobfile::JobSpec, slots: usize) -> usize {
    actor_tasks(spec).map_or(2, |actors| (actors + 1).div_ceil(slots.max(1)).max(2))
}

/// The actor tasks an off-policy job runs (None for the other jobs).
fn actor_tasks(spec: &irl_jobfile::JobSpec) -> Option<usize> {
    let policy = spec.policy().filter(|p| p.off_policy().is_some_and(irl_jobfile::OffPolicy::runs_actors))?;
    Some(policy.rollout.tasks_per_iteration() as usize)
}

/// An off-policy job's actors hold their slots for the whole job: its
/// evaluations need one more, or they would wait for ever.
fn check_slots(spec: &irl_jobfile::JobSpec, slots: usize) -> anyhow::Result<()> {
    let Some(actors) = actor_tasks(spec) else { return Ok(()) };
    if slots <= actors {
        bail!(
            "this off-policy job runs {actors} actor task(s), which hold their slots while it trains, and evaluates on another: \
             give it at least {} slots (--workers x --slots; now {slots})",
            actors + 1
        );
    }
    Ok(())
}

/// One run of the pipeline.
struct Pipeline<'a> {
    run_file: &'a RunFile,
    out: &'a Path,
    json: bool,
    /// Adopt an unfinished job of the same name instead of submitting anew
    /// (`--resume`).
    adopt: bool,
    current: Current,
}

impl Pipeline<'_> {
    async fn run(&self, remote: &Remote) -> anyhow::Result<()> {
        self.ensure_demos(remote).await?;
        let mut client = connect(remote).await?;
        let uploads = self.run_file.uploads()?;
        let id = self.submit_or_adopt(&mut client, remote, &self.run_file.spec_toml, &self.run_file.spec.name, uploads).await?;
        *self.current.lock().unwrap_or_else(|e| e.into_inner()) = Some((id.clone(), self.out.to_path_buf()));
        let info = watch(remote, &id, self.run_file.spec.algo().name(), Output::pick(self.json)).await?;
        finish_message(&info)?;
        export(&mut client, remote, &id, self.out).await?;
        let summary = std::fs::read_to_string(self.out.join("summary.json")).unwrap_or_default();
        if self.json {
            // stdout stays JSON lines: the summary is one more.
            let summary: serde_json::Value = serde_json::from_str(&summary).unwrap_or_default();
            println!("{}", serde_json::json!({ "summary": summary }));
        } else {
            println!("{summary}");
        }
        eprintln!("artifacts in {}", self.out.display());
        Ok(())
    }

    /// The job's id: the unfinished job of this name an interrupted run
    /// left (with `--resume`), or a new one.
    async fn submit_or_adopt(
        &self,
        client: &mut Client,
        remote: &Remote,
        spec_toml: &str,
        name: &str,
        uploads: JobUploads,
    ) -> anyhow::Result<String> {
        if self.adopt {
            let jobs = answer(remote, "jobs", client.list_jobs(pb::ListJobsRequest {})).await?;
            if let Some(job) = jobs.jobs.into_iter().rev().find(|j| j.name == name && !is_final(j.state)) {
                eprintln!("resuming {} ({name}) from its checkpoint", job.job_id);
                return Ok(job.job_id);
            }
        }
        submit_toml(client, remote, spec_toml.to_string(), uploads).await
    }

    /// Makes the job's demo file if it does not exist yet.
    async fn ensure_demos(&self, remote: &Remote) -> anyhow::Result<()> {
        ensure_demos_with(remote, self.run_file, self.out, self.json, Some(self)).await
    }

    /// Ctrl-C: the server checkpoints the job and stops; what the job has
    /// is copied to its output; the way to go on is said.
    async fn interrupt(&self, embedded: embedded::Embedded, job_file: &Path) {
        eprintln!("\nCtrl-C: checkpointing the job and stopping (Ctrl-C again to quit at once)");
        tokio::spawn(async {
            let _ = tokio::signal::ctrl_c().await;
            std::process::exit(130);
        });
        embedded.stop().await;
        let current = self.current.lock().unwrap_or_else(|e| e.into_inner()).clone();
        let job = job_file.display();
        let Some((id, target)) = current else {
            eprintln!("stopped before training began; `irl run {job} --out {} --resume` starts again", self.out.display());
            return;
        };
        let dir = self.out.join("server").join("jobs").join(&id);
        match copy_artifacts(&dir, &target) {
            Ok(files) => eprintln!("{id} interrupted; what it has ({}) is in {}", files.join(", "), target.display()),
            Err(e) => eprintln!("{id} interrupted; copying what it has from {} failed: {e}", dir.display()),
        }
        eprintln!("continue it with: irl run {job} --out {} --resume", self.out.display());
    }
}

/// Copies the files at the top of an embedded job's directory (not its
/// checkpoints) to `target`; returns their names.
fn copy_artifacts(dir: &Path, target: &Path) -> std::io::Result<Vec<String>> {
    std::fs::create_dir_all(target)?;
    let mut copied = Vec::new();
    for entry in std::fs::read_dir(dir)?.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        if entry.file_type()?.is_file() && !name.contains(".tmp.") && !name.starts_with('.') {
            std::fs::copy(entry.path(), target.join(&name))?;
            copied.push(name);
        }
    }
    copied.sort();
    Ok(copied)
}

/// Makes the job's demo file if it does not exist yet: with the scripted
/// pilot (`[pilot]`), or by training an expert (`[expert]`, its artifacts
/// in `out/expert`) and recording its episodes.
pub(crate) async fn ensure_demos(remote: &Remote, run_file: &RunFile, out: &Path, json: bool) -> anyhow::Result<()> {
    ensure_demos_with(remote, run_file, out, json, None).await
}

async fn ensure_demos_with(
    remote: &Remote,
    run_file: &RunFile,
    out: &Path,
    json: bool,
    pipeline: Option<&Pipeline<'_>>,
) -> anyhow::Result<()> {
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
        record_expert(remote, run_file, out, json, pipeline).await?
    };
    demos.save(demos_path)?;
    Ok(())
}

/// Trains the `[expert]` on the true reward and records its episodes.
async fn record_expert(
    remote: &Remote,
    run_file: &RunFile,
    out: &Path,
    json: bool,
    pipeline: Option<&Pipeline<'_>>,
) -> anyhow::Result<irl_core::demos::Demos> {
    let demos_path = run_file.demos_path.as_ref().expect("called for a missing demo file");
    let (Some(expert_spec), Some(cfg)) = (run_file.expert_spec(), run_file.expert.as_ref()) else {
        bail!("demos.path: {} does not exist, and the job file has no [expert] or [pilot] table to make it", demos_path.display());
    };
    eprintln!("demos {} not found: training an expert with PPO on the true reward", demos_path.display());
    let mut client = connect(remote).await?;
    let expert_dir = out.join("expert");
    let id = match pipeline {
        Some(p) => {
            let id = p.submit_or_adopt(&mut client, remote, &expert_spec.to_toml(), &expert_spec.name, JobUploads::default()).await?;
            *p.current.lock().unwrap_or_else(|e| e.into_inner()) = Some((id.clone(), expert_dir.clone()));
            id
        }
        None => submit_toml(&mut client, remote, expert_spec.to_toml(), JobUploads::default()).await?,
    };
    let info = watch(remote, &id, "expert", Output::pick(json)).await?;
    finish_message(&info)?;
    export(&mut client, remote, &id, &expert_dir).await?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn irl_run_starts_enough_workers_for_an_off_policy_jobs_actors_and_evaluations() {
        let job = |optimizer: &str, num_envs: u32| {
            let text = format!(
                "algo = \"rl\"\noptimizer = \"{optimizer}\"\n[env]\nid = \"Pendulum-v1\"\n[rollout]\nnum_envs = {num_envs}\nenvs_per_task = 1\n"
            );
            irl_jobfile::JobSpec::parse(&text).unwrap()
        };
        // On-policy: two workers, as ever; off-policy: one slot per actor
        // and one for the evaluations, at least two workers.
        assert_eq!(default_workers(&job("ppo", 4), 1), 2);
        assert_eq!(default_workers(&job("sac", 1), 1), 2);
        assert_eq!(default_workers(&job("sac", 2), 1), 3);
        assert_eq!(default_workers(&job("sac", 2), 2), 2);
        assert_eq!(default_workers(&job("sac", 5), 2), 3);
        assert!(check_slots(&job("sac", 5), 3 * 2).is_ok() && check_slots(&job("sac", 5), 5).is_err());
    }
}
