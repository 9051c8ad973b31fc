//! `irl eval`: a controller scored on an environment's true reward.

use std::path::PathBuf;

use crate::cli::{Eval, parse_options};
use crate::logs;

/// Prints the evaluation as JSON.
pub(crate) fn command(args: &Eval) -> anyhow::Result<()> {
    let options = parse_options(&args.options)?;
    let policy_path = PathBuf::from(&args.controller);
    let controller = logs::Controller::parse(&args.controller, &policy_path, !args.sample)?;
    let opts =
        logs::RecordLogs { env_id: &args.env, env_options: &options, controller, epsilon: 0.0, episodes: args.episodes, seed: args.seed };
    let (episodes, _) = logs::run_episodes(&opts)?;
    println!("{}", logs::evaluation(&opts, &episodes));
    Ok(())
}
