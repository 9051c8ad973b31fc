//! `irl`: the command-line client of the irl service. The flags are in
//! [`cli`]; each command's handler is in the module named for it; this file
//! parses the command line and dispatches.

mod cancel;
mod check;
mod cli;
mod csv_import;
mod datasets;
mod demos;
mod embedded;
mod env;
mod envtools;
mod eval;
mod export;
mod health;
mod jobs;
mod logs;
mod pilot;
mod plot;
mod remote;
mod reward;
mod run;
mod runfile;
mod study;
mod submit;
mod teleop;
mod watch;
mod workers;

use clap::Parser;

use crate::cli::{Cli, Command, ServerArgs};

#[tokio::main]
async fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    if let Err(e) = dispatch(cli.command, &cli.server).await {
        eprintln!("error: {}", irl_plumbing::error_text(&*e));
        std::process::exit(1);
    }
}

async fn dispatch(command: Command, server: &ServerArgs) -> anyhow::Result<()> {
    match command {
        Command::Run(args) => run::command(args, server.explicit()).await,
        Command::Check(args) => check::command(&args),
        Command::Submit(args) => submit::command(&args, &server.remote()).await,
        Command::Health => health::command(&server.remote()).await,
        Command::Jobs(args) => jobs::command(&args, &server.remote()).await,
        Command::Workers(args) => workers::command(&args, &server.remote()).await,
        Command::Pilot(args) => pilot::command(&args, &server.remote()).await,
        Command::Watch(args) => watch::command(&args, &server.remote()).await,
        Command::Cancel(args) => cancel::command(&args.job_id, &server.remote()).await,
        Command::Export(args) => export::command(&args, &server.remote()).await,
        Command::Study(args) => study::command(args, server.explicit()).await,
        Command::Plot(command) => plot::command(command, &server.remote()).await,
        Command::Eval(args) => eval::command(&args),
        Command::Demos(command) => demos::command(command),
        Command::Env(command) => env::command(command),
        Command::Logs(command) => logs::command(command),
        Command::Reward(command) => reward::command(command),
    }
}
