//! `irl env ...`: the environments (the tools themselves are in
//! [`crate::envtools`]).

use crate::cli::{EnvCommand, parse_options};
use crate::envtools;

pub(crate) fn command(command: EnvCommand) -> anyhow::Result<()> {
    match command {
        EnvCommand::Trace { env, options, seed, actions, steps } => envtools::trace(&env, &parse_options(&options)?, seed, &actions, steps),
        EnvCommand::Bench { env, options, steps, threads } => envtools::bench(&env, &parse_options(&options)?, steps, threads),
        EnvCommand::Heuristic { env, continuous, options, episodes, seed, per_episode } => {
            let mut options = parse_options(&options)?;
            if continuous {
                options.insert("continuous".into(), true.into());
            }
            envtools::heuristic(&env, &options, episodes, seed, per_episode)
        }
        EnvCommand::List => {
            list();
            Ok(())
        }
    }
}

/// `irl env list`: the registered environments, one per line.
fn list() {
    println!("{:<16} {:<14} {:<12} {:>10}  OPTIONS", "ID", "OBSERVATION", "ACTION", "TIME LIMIT");
    for e in irl_core::envs::list() {
        let limit = e.max_episode_steps.map(|s| s.to_string()).unwrap_or_else(|| "-".into());
        println!(
            "{:<16} {:<14} {:<12} {:>10}  {}",
            e.id,
            e.observation_space.describe(),
            e.action_space.describe(),
            limit,
            e.options.join(", ")
        );
    }
}
