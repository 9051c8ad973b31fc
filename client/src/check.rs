//! `irl check`: a job file parsed and checked (with its logs, model and
//! demos where they exist), printed with every default filled in.

use anyhow::{anyhow, bail};

use crate::cli::Check;
use crate::runfile::RunFile;

/// Prints the resolved job on stdout once every check has passed, and
/// only the error otherwise (a failed check prints no job).
pub(crate) fn command(args: &Check) -> anyhow::Result<()> {
    let job = &args.job;
    let run_file = RunFile::load(job, None)?;
    let verdict = verdict(&run_file, job)?;
    print!("{}", run_file.spec.to_toml());
    eprintln!("{verdict}");
    Ok(())
}

/// The one line that says the job file is good, and what of its files was
/// checked; or the first error.
fn verdict(run_file: &RunFile, job: &std::path::Path) -> anyhow::Result<String> {
    let name = job.display();
    if let (Some(schema), Some(path)) = (run_file.spec.logs(), &run_file.logs_path) {
        let logs = schema.read(path)?;
        let (episodes, transitions) = (logs.episodes.len(), logs.num_transitions());
        return Ok(format!("{name}: ok; logs {}: {episodes} episodes, {transitions} transitions", path.display()));
    }
    if let Some(policy) = run_file.spec.policy() {
        let model = run_file.load_model()?;
        let env = policy.check_model(model.as_ref()).map_err(|e| anyhow!("{name}: {e}"))?;
        if let Some(path) = run_file.demos_path.as_ref().filter(|p| p.is_file()) {
            let demos = irl_core::demos::Demos::load(path)?;
            policy.check_demos(demos, env.as_ref()).map_err(|e| anyhow!("{name}: {e}"))?;
        }
        if let (Some(path), Some(from)) = (&run_file.reward_path, policy.transferred_reward()) {
            check_reward_file(path, from, env.as_ref()).map_err(|e| anyhow!("{name}: {e}"))?;
        }
    }
    Ok(match &run_file.demos_path {
        Some(path) if path.is_file() => format!("{name}: ok; demos {}", path.display()),
        Some(path) if run_file.expert.is_some() => format!("{name}: ok; demos {} to be made by [expert]", path.display()),
        Some(path) if run_file.pilot.is_some() => format!("{name}: ok; demos {} to be made by [pilot]", path.display()),
        Some(path) => {
            bail!("{name}: demos.path: {} does not exist, and the job file has no [expert] or [pilot] table to make it", path.display())
        }
        None => format!("{name}: ok"),
    })
}

/// `[reward] path`: a reward file whose spaces are the job's, with choices
/// that apply to its kind (what the server checks at submit).
fn check_reward_file(path: &std::path::Path, from: &irl_jobfile::RewardFrom, env: &dyn irl_core::env::Env) -> anyhow::Result<()> {
    let bytes = std::fs::read(path).map_err(|e| anyhow!("reward.path: cannot read {}: {e}", path.display()))?;
    let arch = irl_jobfile::reward_arch(&bytes)
        .ok_or_else(|| anyhow!("reward.path: {} is no reward.safetensors: it has no readable reward architecture", path.display()))?;
    match from.misfit(&arch, env.observation_space().flat_dim(), env.action_space()) {
        Some((field, why)) => bail!("{field}: {why}"),
        None => Ok(()),
    }
}
