//! `irl`: the command-line client of the irl service.

mod csv_import;
mod demos;
mod embedded;
mod envtools;
mod logs;
mod pilot;
mod pipeline;
mod remote;
mod runfile;
mod study;
mod teleop;
mod watch;

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use clap::{Parser, Subcommand};
use irl_plot as plot;
use irl_proto::v1 as pb;

use crate::pipeline::{RunArgs, run};
use crate::remote::{Remote, connect, export, finish_message, state_name, submit};
use crate::runfile::RunFile;

/// irl: learn reward functions and policies from demonstrations.
///
/// `irl run JOB.toml` does everything in one process (server and workers
/// embedded); the other commands talk to a running irl-server.
#[derive(Parser, Debug)]
#[command(name = "irl", version, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Args, Debug, Clone)]
struct ServerArg {
    /// The irl-server to talk to.
    #[arg(long, default_value = "http://127.0.0.1:50051", env = "IRL_SERVER")]
    server: String,
    /// The server's client token, for servers that check one.
    #[arg(long, env = "IRL_TOKEN", hide_env_values = true)]
    token: Option<String>,
    /// The CA certificate (PEM) that an https:// server's certificate
    /// chains to.
    #[arg(long, env = "IRL_TLS_CA")]
    tls_ca: Option<PathBuf>,
}

impl ServerArg {
    fn remote(&self) -> Remote {
        Remote { url: self.server.clone(), token: self.token.clone(), tls_ca: self.tls_ca.clone() }
    }
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run a job end to end in this process: an embedded server and
    /// workers, the expert and demonstrations if the job file asks for them,
    /// training with a progress bar, and the artifacts written to --out.
    /// Ctrl-C checkpoints the job and leaves what it has in --out; --resume
    /// continues it.
    Run {
        job: PathBuf,
        /// Rollout workers to start. Default: 2, or as many as an off-policy
        /// job's actors and its evaluations need (they hold a slot each).
        #[arg(long)]
        workers: Option<usize>,
        /// Slots (parallel tasks) per worker.
        #[arg(long, default_value_t = 1)]
        slots: usize,
        /// Where the artifacts go. Default: runs/<job name>.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print one JSON line per progress update instead of a bar.
        #[arg(long)]
        json: bool,
        /// Override the job file's seed.
        #[arg(long)]
        seed: Option<u64>,
        /// Run it on this irl-server (and its workers) instead of an
        /// embedded one: the expert and demos if missing, training, export.
        /// (Only this flag: IRL_SERVER does not turn the embedded run off.)
        #[arg(long)]
        server: Option<String>,
        /// The server's client token (with --server).
        #[arg(long, env = "IRL_TOKEN", hide_env_values = true)]
        token: Option<String>,
        /// The CA of an https:// --server.
        #[arg(long, env = "IRL_TLS_CA")]
        tls_ca: Option<PathBuf>,
        /// Continue the run that Ctrl-C (or a crash) interrupted in --out,
        /// from its checkpoint, instead of starting again.
        #[arg(long)]
        resume: bool,
    },
    /// Check a job file without running it: parses, fills in the defaults
    /// and validates every field; prints the complete job.
    Check { job: PathBuf },
    /// Submit a job file to a server; prints the job id.
    Submit {
        job: PathBuf,
        #[command(flatten)]
        server: ServerArg,
        /// Override the job file's seed.
        #[arg(long)]
        seed: Option<u64>,
    },
    /// List the server's jobs.
    Jobs {
        #[command(flatten)]
        server: ServerArg,
    },
    /// List the rollout workers connected to the server: slots (busy /
    /// all), environments, tasks done, when each connected and was last heard.
    Workers {
        #[command(flatten)]
        server: ServerArg,
    },
    /// Fly a running job's policy live and take the controls when it goes
    /// wrong (mixed-initiative training): what you fly joins the job's
    /// expert data. `--scripted` flies as the scripted pilot of uav-landing.
    Pilot {
        #[command(flatten)]
        pilot: pilot::PilotArgs,
        #[command(flatten)]
        server: ServerArg,
    },
    /// Follow a job's progress until it ends.
    Watch {
        job_id: String,
        #[command(flatten)]
        server: ServerArg,
        /// Print one JSON line per progress update instead of a bar.
        #[arg(long)]
        json: bool,
    },
    /// Ask the server's grpc.health.v1 service whether it serves; exits 0
    /// if it does (for compose health checks and scripts).
    Health {
        #[command(flatten)]
        server: ServerArg,
    },
    /// Cancel a job.
    Cancel {
        job_id: String,
        #[command(flatten)]
        server: ServerArg,
    },
    /// Download a finished job's artifacts: policy and reward weights
    /// (safetensors, loadable in PyTorch), the job spec, metrics.csv, summary.json.
    Export {
        job_id: String,
        /// The folder to write them into: new, empty, or an earlier export
        /// of the same job (another job's export there is refused, so two
        /// jobs' files never mix).
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        server: ServerArg,
    },
    /// Demonstrations.
    #[command(subcommand)]
    Demos(DemosCommand),
    /// Environments.
    #[command(subcommand)]
    Env(EnvCommand),
    /// Score a controller on an environment's true reward: mean and spread
    /// of the return and of the episode metrics over seeded episodes
    /// (episode k reset with seed + k), as JSON. The same seeds give every
    /// controller the same episodes.
    Eval {
        #[arg(long)]
        env: String,
        /// Environment option, KEY=VALUE; repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// A policy.safetensors exported from a job, `rule` (air-purifier's
        /// rule-based controller) or `random`.
        #[arg(long)]
        controller: String,
        /// With a policy: sample from it instead of taking its most likely action.
        #[arg(long)]
        sample: bool,
        #[arg(long, default_value_t = 200)]
        episodes: usize,
        #[arg(long, default_value_t = 1000)]
        seed: u64,
    },
    /// Logged product data: record logs from an environment and a
    /// controller; check a log against a schema.
    #[command(subcommand)]
    Logs(LogsCommand),
    /// The demonstrations grid: one job per (number of demos, seed), run in
    /// parallel; writes a table and a PNG of normalized return against the
    /// number of expert trajectories.
    Study {
        /// A job file with a [demos] table (and an [expert] table to make the
        /// demo file if it is missing).
        job: PathBuf,
        /// Override the job file's algorithm.
        #[arg(long)]
        algo: Option<String>,
        /// Override the job file's environment id.
        #[arg(long)]
        env: Option<String>,
        /// Numbers of demonstrations, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "1,4,10,25")]
        demos: Vec<usize>,
        /// Seeds per number of demos (the job's seed, +1, ...).
        #[arg(long, default_value_t = 3)]
        seeds: u64,
        #[arg(long, default_value = "runs/study")]
        out: PathBuf,
        /// Use this server instead of an embedded one.
        #[arg(long)]
        server: Option<String>,
        /// The server's client token (with --server).
        #[arg(long, env = "IRL_TOKEN", hide_env_values = true)]
        token: Option<String>,
        /// The CA of an https:// --server.
        #[arg(long, env = "IRL_TLS_CA")]
        tls_ca: Option<PathBuf>,
        /// Embedded workers (without --server).
        #[arg(long, default_value_t = 2)]
        workers: usize,
    },
    /// PNG figures of a job: learning curves, the learned reward.
    #[command(subcommand)]
    Plot(PlotCommand),
}

#[derive(Subcommand, Debug)]
enum LogsCommand {
    /// Run a controller in an environment and write what a device would
    /// log: one row per step (episode, time_s, the observation's named
    /// columns, the action's), as .csv, .jsonl or .parquet by --out's
    /// extension. Prints the run's figures and the [logs] table that reads
    /// the file.
    Record {
        #[arg(long)]
        env: String,
        /// Environment option, KEY=VALUE; repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// `rule` (air-purifier's rule-based controller), `random`, or a
        /// policy.safetensors exported from a job (sampling from it).
        #[arg(long, default_value = "rule")]
        controller: String,
        /// With a policy controller: its most likely action instead of a sample.
        #[arg(long)]
        deterministic: bool,
        /// Each step, act uniformly at random with this probability instead.
        #[arg(long, default_value_t = 0.0)]
        epsilon: f64,
        #[arg(long, default_value_t = 500)]
        episodes: usize,
        /// Episode k is reset with seed + k.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Read a log with a job file's [logs] table and summarize it: episodes,
    /// transitions, each state's range; or name the first bad cell.
    Info {
        /// A job file with a [logs] table.
        job: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
enum PlotCommand {
    /// True return per evaluation (with the expert's and the random policy's)
    /// and the reward model's loss, against iterations; a dynamics job's
    /// training and held-out loss per epoch. (A MaxEnt job has no curves:
    /// `irl plot reward` draws its grid.)
    Curves {
        /// An exported job directory (`irl export`, `irl run --out`), or a job id on the server.
        job: String,
        #[arg(long, default_value = "curves.png")]
        out: PathBuf,
        #[command(flatten)]
        server: ServerArg,
    },
    /// A dynamics job's held-out episodes: each state number's logged
    /// trajectory against the model's open-loop rollout of the same actions.
    Dynamics {
        /// An exported dynamics job directory, or a job id on the server.
        job: String,
        #[arg(long, default_value = "dynamics.png")]
        out: PathBuf,
        #[command(flatten)]
        server: ServerArg,
    },
    /// Heatmap of the learned reward over two input dimensions, the others
    /// held fixed (their values under the title), beside the true reward
    /// where the environment defines it, each with a colour bar; axes in the
    /// environment's names, a discrete action as its values.
    Reward {
        /// An exported job directory, or a job id on the server.
        job: String,
        /// Horizontal dimension: s<i> (observation), a<i> (action), or an
        /// angle observed as (cos, sin): atan2(s<sin>,s<cos>), e.g. Pendulum's
        /// theta = atan2(s1,s0). Not needed for MaxEnt jobs (drawn as the grid).
        #[arg(long)]
        x: Option<String>,
        /// Vertical dimension.
        #[arg(long)]
        y: Option<String>,
        /// Value of another dimension, DIM=VALUE (default 0); repeatable.
        #[arg(long, value_name = "DIM=VALUE")]
        fix: Vec<String>,
        #[arg(long, default_value = "reward.png")]
        out: PathBuf,
        #[command(flatten)]
        server: ServerArg,
    },
}

#[derive(Subcommand, Debug)]
enum DemosCommand {
    /// Record episodes of a trained policy into a demo file.
    Record {
        /// A policy.safetensors exported from a job.
        #[arg(long)]
        policy: PathBuf,
        #[arg(long)]
        env: String,
        /// Environment option, KEY=VALUE (VALUE as JSON: true, 9.81); repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Drop episodes whose true return is below this.
        #[arg(long)]
        min_return: Option<f64>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Take the most likely action instead of sampling.
        #[arg(long)]
        deterministic: bool,
        #[arg(long)]
        out: PathBuf,
    },
    /// Summarize a demo file.
    Info { file: PathBuf },
    /// The learned reward of every step of a demo file, as CSV (episode,
    /// step, learned_reward, env_reward): what a job's reward.safetensors
    /// says of these demonstrations.
    Score {
        file: PathBuf,
        /// A reward.safetensors exported from a GAIL, AIRL or GCL job.
        #[arg(long)]
        reward: PathBuf,
        /// Write the CSV here instead of standard output.
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Fly uav-landing yourself with the keyboard in this terminal (a
    /// top-down view of the craft and pad, altitude and speed readouts; the
    /// simulator on its clock, real time by default) and save the completed
    /// episodes, the file rewritten after each one.
    Teleop {
        #[arg(long, default_value = "uav-landing")]
        env: String,
        /// Environment option, KEY=VALUE (clock_speed=0.5 gives more time).
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Episode k starts from seed + k.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
    /// Import pilot logs flown elsewhere from CSV (uav-landing: an `episode`
    /// column, the 15 observation columns and the 2 action columns, by name;
    /// docs/DEMOS.md). Bad rows are refused with their row and column, and
    /// nothing is written then.
    Import {
        #[arg(long, default_value = "uav-landing")]
        env: String,
        #[arg(long)]
        csv: PathBuf,
        #[arg(long)]
        out: PathBuf,
    },
    /// Fly uav-landing episodes with the scripted pilot (a person's reaction
    /// delay, noisy and saturating corrections, occasional overshoot) and
    /// save them as demonstrations, failed landings included, as a person's
    /// would be. Prints the set's success rate and touchdown error.
    Pilot {
        #[arg(long, default_value = "uav-landing")]
        env: String,
        /// Environment option, KEY=VALUE; clock_speed defaults to 0 here (as
        /// fast as the CPU goes) unless given.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Episode k is seeded with seed + k; the pilot's own habits with seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
enum EnvCommand {
    /// Registered environments: ids, spaces, time limits, options.
    List,
    /// Step an environment through a file of actions and print JSON lines:
    /// {"obs": [...]} after reset, then {"obs", "reward", "terminated",
    /// "truncated"} per action, until the episode or the actions end.
    Trace {
        #[arg(long)]
        env: String,
        /// Environment option, KEY=VALUE (VALUE as JSON: 9.81, true, "x"); repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// A JSON array of actions: integers for discrete spaces, arrays for boxes.
        #[arg(long)]
        actions: PathBuf,
        /// Stop after this many steps.
        #[arg(long)]
        steps: Option<usize>,
    },
    /// Steps per second with uniformly random actions, one environment per thread.
    Bench {
        #[arg(long)]
        env: String,
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// Steps per thread.
        #[arg(long, default_value_t = 1_000_000)]
        steps: u64,
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
    /// Run a hand-written controller and report the mean and std of its
    /// returns: gymnasium's lander heuristic (re-implemented) for
    /// LunarLander-v3, today's rule-based controller for air-purifier;
    /// episode i is reset with seed S+i.
    Heuristic {
        #[arg(long, default_value = "LunarLander-v3")]
        env: String,
        /// Continuous actions (the same as --option continuous=true).
        #[arg(long)]
        continuous: bool,
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also list every episode's return.
        #[arg(long)]
        per_episode: bool,
    },
}

#[tokio::main]
async fn main() {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::try_from_default_env().unwrap_or_else(|_| "warn".into()))
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .init();
    let cli = Cli::parse();
    if let Err(e) = dispatch(cli.command).await {
        eprintln!("error: {}", irl_plumbing::error_text(&*e));
        std::process::exit(1);
    }
}

async fn dispatch(command: Command) -> anyhow::Result<()> {
    match command {
        Command::Run { job, workers, slots, out, json, seed, server, token, tls_ca, resume } => {
            let remote = server.map(|url| Remote { url, token, tls_ca });
            run(RunArgs { job, workers, slots, out, json, seed, remote, resume }).await
        }
        Command::Check { job } => check(&job),
        Command::Submit { job, server, seed } => {
            let run_file = RunFile::load(&job, seed)?;
            let mut client = connect(&server.remote()).await?;
            // A missing demo file is made first, as `irl run` makes it (the
            // expert's artifacts in runs/<job name>/expert).
            pipeline::ensure_demos(&server.remote(), &run_file, &PathBuf::from("runs").join(&run_file.spec.name), false).await?;
            let id = submit(&mut client, &run_file).await?;
            println!("{id}");
            Ok(())
        }
        Command::Health { server } => health(&server).await,
        Command::Jobs { server } => list_jobs(&server).await,
        Command::Workers { server } => list_workers(&server).await,
        Command::Pilot { pilot, server } => pilot::run(&server.remote(), &pilot).await,
        Command::Watch { job_id, server, json } => {
            let info = watch::watch(&server.remote(), &job_id, "job", watch::Output::pick(json)).await?;
            finish_message(&info)
        }
        Command::Cancel { job_id, server } => cancel(&server.remote(), &job_id).await,
        Command::Export { job_id, out, server } => {
            let remote = server.remote();
            remote::check_export_folder(&out, &job_id, &remote.url)?;
            let mut client = connect(&remote).await?;
            let files = remote::export_marked(&mut client, &job_id, &remote.url, &out).await?;
            println!("wrote {} files to {}", files.len(), out.display());
            Ok(())
        }
        Command::Study { job, algo, env, demos, seeds, out, server, token, tls_ca, workers } => {
            let args = study::StudyArgs { job, algo, env, demos, seeds, out: out.clone() };
            match server {
                Some(url) => study::study(&Remote { url, token, tls_ca }, &args).await,
                None => {
                    let embedded = embedded::Embedded::start(out.join("server"), workers.max(1), 1, false).await?;
                    let result = study::study(&Remote::embedded(&embedded.url), &args).await;
                    embedded.stop().await;
                    result
                }
            }
        }
        Command::Plot(command) => plot_command(command).await,
        Command::Eval { env, options, controller, sample, episodes, seed } => {
            let options = parse_options(&options)?;
            let policy_path = PathBuf::from(&controller);
            let controller = logs::Controller::parse(&controller, &policy_path, !sample)?;
            let opts = logs::RecordLogs { env_id: &env, env_options: &options, controller, epsilon: 0.0, episodes, seed };
            let (episodes, _) = logs::run_episodes(&opts)?;
            println!("{}", logs::evaluation(&opts, &episodes));
            Ok(())
        }
        Command::Demos(command) => demos_command(command),
        Command::Env(command) => env_command(command),
        Command::Logs(command) => logs_command(command),
    }
}

/// `irl check`: parses and checks a job file (and its logs, model and demos
/// where they exist) and prints it with every default filled in.
fn check(job: &Path) -> anyhow::Result<()> {
    let run_file = RunFile::load(job, None)?;
    print!("{}", run_file.spec.to_toml());
    if let (Some(schema), Some(path)) = (run_file.spec.logs(), &run_file.logs_path) {
        let logs = schema.read(path)?;
        eprintln!(
            "{}: ok; logs {}: {} episodes, {} transitions",
            job.display(),
            path.display(),
            logs.episodes.len(),
            logs.num_transitions()
        );
        return Ok(());
    }
    if let Some(policy) = run_file.spec.policy() {
        let model = run_file.load_model()?;
        let env = policy.check_model(model.as_ref()).map_err(|e| anyhow!("{}: {e}", job.display()))?;
        if let Some(path) = run_file.demos_path.as_ref().filter(|p| p.is_file()) {
            let demos = irl_core::demos::Demos::load(path)?;
            policy.check_demos(demos, env.as_ref()).map_err(|e| anyhow!("{}: {e}", job.display()))?;
        }
    }
    match &run_file.demos_path {
        Some(path) if path.is_file() => eprintln!("{}: ok; demos {}", job.display(), path.display()),
        Some(path) if run_file.expert.is_some() => eprintln!("{}: ok; demos {} to be made by [expert]", job.display(), path.display()),
        Some(path) if run_file.pilot.is_some() => eprintln!("{}: ok; demos {} to be made by [pilot]", job.display(), path.display()),
        Some(path) => bail!(
            "{}: demos.path: {} does not exist, and the job file has no [expert] or [pilot] table to make it",
            job.display(),
            path.display()
        ),
        None => eprintln!("{}: ok", job.display()),
    }
    Ok(())
}

/// `irl cancel`: asks for the cancel, then waits for the job to stop; a job
/// that had already ended is not cancelled, and says so (exit 1).
async fn cancel(remote: &Remote, job_id: &str) -> anyhow::Result<()> {
    let mut client = connect(remote).await?;
    let request = pb::CancelJobRequest { job_id: job_id.to_string() };
    let before = client.cancel_job(request).await.map_err(|s| anyhow!("cancel {job_id}: {}", remote::describe(&s)))?.into_inner();
    if watch::is_final(before.state) {
        bail!("{job_id} had already ended ({}): nothing to cancel", state_name(before.state));
    }
    // Cancellation is asynchronous: wait for the training loop to stop.
    let after = watch::watch(remote, job_id, "job", watch::Output::Quiet).await?;
    match pb::JobState::try_from(after.state) {
        Ok(pb::JobState::Cancelled) => {
            println!("{job_id} cancelled");
            Ok(())
        }
        _ => bail!("{job_id} ended {} before the cancel took effect", state_name(after.state)),
    }
}

/// `irl health`: the server's grpc.health.v1 status.
async fn health(server: &ServerArg) -> anyhow::Result<()> {
    let tls = irl_plumbing::tls::ClientTls { ca: server.tls_ca.clone(), ..Default::default() };
    let channel = tls
        .endpoint(&server.server)
        .map_err(|e| anyhow!("--server {}: {e}", server.server))?
        .connect_timeout(Duration::from_secs(5))
        .connect()
        .await
        .with_context(|| format!("cannot reach irl-server at {}", server.server))?;
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    let reply = health
        .check(tonic_health::pb::HealthCheckRequest { service: String::new() })
        .await
        .map_err(|s| anyhow!("health: {}", s.message()))?;
    let status = tonic_health::pb::health_check_response::ServingStatus::try_from(reply.into_inner().status).unwrap_or_default();
    println!("{}", status.as_str_name());
    if status != tonic_health::pb::health_check_response::ServingStatus::Serving {
        bail!("{} is not serving", server.server);
    }
    Ok(())
}

/// `irl jobs`: one line per job.
async fn list_jobs(server: &ServerArg) -> anyhow::Result<()> {
    let mut client = connect(&server.remote()).await?;
    let jobs = client.list_jobs(pb::ListJobsRequest {}).await.map_err(|s| anyhow!("jobs: {}", remote::describe(&s)))?.into_inner().jobs;
    println!("{:<12} {:<10} {:<6} {:<16} {:>6} {:>10} {:>9}  NAME", "JOB", "STATE", "ALGO", "ENV", "ITER", "STEPS", "NORM");
    for j in jobs {
        let p = j.progress.unwrap_or_default();
        // Only a job with an expert to normalize by has a normalized return.
        let norm = if p.has_eval && p.has_normalized_return { format!("{:.3}", p.normalized_return) } else { String::new() };
        let (state, note) =
            if j.waiting_for.is_empty() { (state_name(j.state), String::new()) } else { ("waiting", format!("  ({})", j.waiting_for)) };
        println!(
            "{:<12} {:<10} {:<6} {:<16} {:>6} {:>10} {:>9}  {}{note}",
            printable(&j.job_id),
            state,
            printable(&j.algo),
            printable(&j.env_id),
            p.iteration,
            p.env_steps,
            norm,
            printable(&j.name)
        );
    }
    Ok(())
}

async fn list_workers(server: &ServerArg) -> anyhow::Result<()> {
    let mut client = connect(&server.remote()).await?;
    let workers = client
        .list_workers(pb::ListWorkersRequest {})
        .await
        .map_err(|s| anyhow!("workers: {}", remote::describe(&s)))?
        .into_inner()
        .workers;
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0);
    let ago = |ms: i64| format!("{}s ago", (now - ms).max(0) / 1000);
    println!("{:<8} {:<20} {:>9} {:>10} {:>12} {:>12}  ENVIRONMENTS", "WORKER", "NAME", "BUSY", "TASKS", "CONNECTED", "LAST SEEN");
    for w in workers {
        println!(
            "{:<8} {:<20} {:>9} {:>10} {:>12} {:>12}  {}",
            printable(&w.worker_id),
            printable(&w.name),
            format!("{}/{}", w.busy_slots, w.slots),
            w.tasks_done,
            ago(w.connected_unix_ms),
            ago(w.last_seen_unix_ms),
            printable(&w.env_ids.join(","))
        );
    }
    Ok(())
}

/// Text from a server, with control characters (a newline that would forge
/// a row, an ANSI escape) shown as escapes.
fn printable(text: &str) -> String {
    text.chars().flat_map(|c| if c.is_control() { c.escape_default().collect::<Vec<_>>() } else { vec![c] }).collect()
}

/// `irl plot ...`: figures of an exported job directory, or of a job id
/// exported first.
async fn plot_command(command: PlotCommand) -> anyhow::Result<()> {
    let (job, server, out) = match &command {
        PlotCommand::Curves { job, server, out }
        | PlotCommand::Dynamics { job, server, out }
        | PlotCommand::Reward { job, server, out, .. } => (job.clone(), server, out.clone()),
    };
    // A directory is plotted as it is; anything else is a job id to export first.
    let local = PathBuf::from(&job);
    let dir = if local.is_dir() {
        local
    } else if looks_like_a_path(&job) {
        bail!("{job}: no such directory (give an exported job directory, or a job id such as job-000001)");
    } else {
        let mut client = connect(&server.remote()).await?;
        let dir = std::env::temp_dir().join(format!("irl-plot-{job}-{}", std::process::id()));
        export(&mut client, &job, &dir).await?;
        dir
    };
    match &command {
        PlotCommand::Curves { .. } => plot::curves(&dir, &out)?,
        PlotCommand::Dynamics { .. } => plot::dynamics(&dir, &out)?,
        PlotCommand::Reward { x, y, fix, .. } => plot::reward(&dir, x.as_deref(), y.as_deref(), fix, &out)?,
    }
    println!("{}", out.display());
    Ok(())
}

/// Whether a job argument was meant as a directory (`runs/x`, `./x`, an
/// existing file) rather than a job id, which never has a path separator.
fn looks_like_a_path(job: &str) -> bool {
    job.contains(std::path::MAIN_SEPARATOR) || job.starts_with('.') || Path::new(job).exists()
}

/// `irl demos ...`: demonstration files.
fn demos_command(command: DemosCommand) -> anyhow::Result<()> {
    match command {
        DemosCommand::Record { policy, env, options, episodes, min_return, seed, deterministic, out } => {
            let options = parse_options(&options)?;
            let opts = demos::RecordOptions { env_id: &env, env_options: &options, episodes, min_return, seed, deterministic };
            let (demos, attempts) = demos::record(&policy, &opts)?;
            demos.save(&out)?;
            println!(
                "recorded {} episodes ({} attempts), mean return {:.2}, to {}",
                demos.episodes.len(),
                attempts,
                demos.mean_return(),
                out.display()
            );
            Ok(())
        }
        DemosCommand::Score { file, reward, out } => score_demos(&file, &reward, out.as_deref()),
        DemosCommand::Info { file } => {
            let demos = irl_core::demos::Demos::load(&file)?;
            let returns = demos.returns();
            println!("env: {}", demos.env_id);
            println!("observation space: {}, action space: {}", demos.observation_space.describe(), demos.action_space.describe());
            println!("episodes: {}, steps: {}", demos.episodes.len(), demos.num_steps());
            let min = returns.iter().cloned().fold(f64::INFINITY, f64::min);
            let max = returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            println!("return: mean {:.2}, min {:.2}, max {:.2}", demos.mean_return(), min, max);
            for (name, mean) in irl_core::trajectory::mean_episode_metrics(&demos.episodes) {
                println!("{name}: mean {mean:.4}");
            }
            Ok(())
        }
        DemosCommand::Teleop { env, options, episodes, seed, out } => {
            if env != irl_core::envs::uav_landing::ID {
                bail!("--env {env}: teleop flies {}", irl_core::envs::uav_landing::ID);
            }
            let kept = teleop::teleop(&parse_options(&options)?, episodes, seed, &out)?;
            if kept == 0 {
                println!("no episode completed; nothing saved");
            } else {
                println!("kept {kept} completed episodes in {}", out.display());
            }
            Ok(())
        }
        DemosCommand::Import { env, csv, out } => {
            if env != irl_core::envs::uav_landing::ID {
                bail!("--env {env}: CSV import reads {} logs", irl_core::envs::uav_landing::ID);
            }
            let demos = csv_import::read_uav_log(&csv)?;
            demos.save(&out)?;
            println!(
                "imported {} episodes ({} steps) from {} to {}",
                demos.episodes.len(),
                demos.num_steps(),
                csv.display(),
                out.display()
            );
            Ok(())
        }
        DemosCommand::Pilot { env, options, episodes, seed, out } => {
            let mut options = parse_options(&options)?;
            options.entry("clock_speed").or_insert(0.0.into());
            let demos = demos::fly_scripted_pilot(&env, &options, episodes, seed)?;
            demos.save(&out)?;
            let metrics = irl_core::trajectory::mean_episode_metrics(&demos.episodes);
            println!(
                "flew {} episodes: success rate {:.3}, mean touchdown error {:.3} m, mean return {:.2}; saved to {}",
                demos.episodes.len(),
                metrics.get("success").copied().unwrap_or(f64::NAN),
                metrics.get("touchdown_error").copied().unwrap_or(f64::NAN),
                demos.mean_return(),
                out.display()
            );
            Ok(())
        }
    }
}

/// `irl env ...`: the environments.
fn env_command(command: EnvCommand) -> anyhow::Result<()> {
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
            Ok(())
        }
    }
}

/// `irl logs ...`: logged product data.
fn logs_command(command: LogsCommand) -> anyhow::Result<()> {
    match command {
        LogsCommand::Record { env, options, controller, deterministic, epsilon, episodes, seed, out } => {
            let options = parse_options(&options)?;
            let policy_path = PathBuf::from(&controller);
            let controller = logs::Controller::parse(&controller, &policy_path, deterministic)?;
            let opts = logs::RecordLogs { env_id: &env, env_options: &options, controller, epsilon, episodes, seed };
            let (report, schema) = logs::record(&opts, &out)?;
            println!("{report}");
            eprintln!("a job reads it with:\n[logs]\n{}", toml::to_string(&schema).expect("schemas serialize"));
            Ok(())
        }
        LogsCommand::Info { job } => {
            let run_file = RunFile::load(&job, None)?;
            let (Some(schema), Some(path)) = (run_file.spec.logs(), &run_file.logs_path) else {
                bail!("{}: no [logs] table", job.display());
            };
            println!("{}", logs::info(schema, path)?);
            Ok(())
        }
    }
}

/// `irl demos score`: the learned reward of each demonstrated step.
fn score_demos(file: &Path, reward: &Path, out: Option<&Path>) -> anyhow::Result<()> {
    let demos = irl_core::demos::Demos::load(file)?;
    let weights = std::fs::read(reward).with_context(|| format!("cannot read {}", reward.display()))?;
    let (obs, actions): (Vec<f32>, Vec<f32>) = (
        demos.episodes.iter().flat_map(|e| e.observations.iter().copied()).collect(),
        demos.episodes.iter().flat_map(|e| e.actions.iter().copied()).collect(),
    );
    let learned = plot::learned_reward(&weights, &obs, &actions, demos.obs_dim()).map_err(|e| anyhow!("{}: {e}", reward.display()))?;
    let mut csv = csv::Writer::from_writer(Vec::new());
    csv.write_record(["episode", "step", "learned_reward", "env_reward"])?;
    let mut row = 0;
    for (e, episode) in demos.episodes.iter().enumerate() {
        for (t, env_reward) in episode.env_rewards.iter().enumerate() {
            csv.write_record([e.to_string(), t.to_string(), format!("{:e}", learned[row]), env_reward.to_string()])?;
            row += 1;
        }
    }
    let text = csv.into_inner().map_err(|e| anyhow!("{e}"))?;
    match out {
        Some(path) => irl_core::write_atomically(path, &text).with_context(|| format!("cannot write {}", path.display())),
        // A reader that stops early (`| head`) is not an error.
        None => match std::io::Write::write_all(&mut std::io::stdout(), &text) {
            Err(e) if e.kind() != std::io::ErrorKind::BrokenPipe => Err(e.into()),
            _ => Ok(()),
        },
    }
}

/// The error of a command this build cannot run: it was built without the
/// `embedded` feature, which brings libtorch (and the embedded server).
#[cfg(not(feature = "embedded"))]
pub(crate) fn without_libtorch(what: &str) -> anyhow::Error {
    anyhow!(
        "this irl was built without libtorch (cargo feature `embedded`), and {what} needs it: use the irl of `cargo build --release` (default features)"
    )
}

/// `--option KEY=VALUE` pairs as an options object; VALUE is JSON when it
/// parses as JSON, a string otherwise.
fn parse_options(pairs: &[String]) -> anyhow::Result<serde_json::Map<String, serde_json::Value>> {
    let mut map = serde_json::Map::new();
    for pair in pairs {
        let (key, value) = pair.split_once('=').ok_or_else(|| anyhow!("--option {pair}: expected KEY=VALUE"))?;
        let value = serde_json::from_str(value).unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
        map.insert(key.to_string(), value);
    }
    Ok(map)
}
