//! The command line: every command's flags and what they mean, and nothing
//! else (each command's handler is in the module named for it; main.rs
//! parses and dispatches).

use std::path::PathBuf;

use anyhow::anyhow;
use clap::{Parser, Subcommand};

use crate::remote::Remote;

/// irl: learn reward functions and policies from demonstrations.
///
/// `irl run JOB.toml` does everything in one process (server and workers
/// embedded); the other commands talk to a running irl-server.
#[derive(Parser, Debug)]
#[command(name = "irl", version, propagate_version = true)]
pub(crate) struct Cli {
    #[command(flatten)]
    pub(crate) server: ServerArgs,
    #[command(subcommand)]
    pub(crate) command: Command,
}

/// The irl-server used when neither --server nor IRL_SERVER says another.
pub(crate) const DEFAULT_SERVER: &str = "http://127.0.0.1:50051";

/// Which irl-server to talk to, and how: global, so `irl --server URL jobs`
/// and `irl jobs --server URL` are the same.
#[derive(clap::Args, Debug, Clone)]
pub(crate) struct ServerArgs {
    /// The irl-server to talk to [default: $IRL_SERVER, else
    /// http://127.0.0.1:50051]. With `irl run` and `irl study`: run there
    /// instead of on an embedded server (only this flag does that, not
    /// IRL_SERVER).
    // IRL_SERVER is read by hand, not with clap's `env`: clap would count a
    // value from the environment as given, show `--server <URL>` in usage
    // lines as if it were required, and make `irl run` leave embedded mode.
    #[arg(long, global = true, value_name = "URL")]
    pub(crate) server: Option<String>,
    /// The server's client token, for servers that check one.
    #[arg(long, global = true, env = "IRL_TOKEN", hide_env_values = true)]
    pub(crate) token: Option<String>,
    /// The CA certificate (PEM) that an https:// server's certificate
    /// chains to.
    #[arg(long, global = true, env = "IRL_TLS_CA", hide_env_values = true, value_name = "PEM")]
    pub(crate) tls_ca: Option<PathBuf>,
}

impl ServerArgs {
    /// The server of --server, else of IRL_SERVER, else the default.
    pub(crate) fn remote(&self) -> Remote {
        let from_env = std::env::var("IRL_SERVER").ok().filter(|s| !s.trim().is_empty());
        let url = self.server.clone().or(from_env).unwrap_or_else(|| DEFAULT_SERVER.to_string());
        Remote { url, token: self.token.clone(), tls_ca: self.tls_ca.clone() }
    }

    /// The server --server names, if it was given (`irl run`, `irl study`:
    /// without it they run on an embedded server).
    pub(crate) fn explicit(&self) -> Option<Remote> {
        self.server.as_ref().map(|_| self.remote())
    }
}

#[derive(Subcommand, Debug)]
pub(crate) enum Command {
    /// Run a job end to end in this process: an embedded server and
    /// workers, the expert and demonstrations if the job file asks for them,
    /// training with a progress bar, and the artifacts written to --out.
    /// Ctrl-C checkpoints the job and leaves what it has in --out; --resume
    /// continues it. With --server, on that server and its workers instead.
    Run(Run),
    /// Check a job file without running it: parses, fills in the defaults
    /// and validates every field; prints the complete job.
    Check(Check),
    /// Submit a job file to a server; prints the job id.
    Submit(Submit),
    /// List the server's jobs.
    Jobs(Listing),
    /// List the rollout workers connected to the server: slots (busy /
    /// all), environments, tasks done, when each connected and was last heard.
    Workers(Listing),
    /// Fly a running job's policy live and take the controls when it goes
    /// wrong (mixed-initiative training): what you fly joins the job's
    /// expert data. `--scripted` flies as the scripted pilot of uav-landing.
    Pilot(Pilot),
    /// Follow a job's progress until it ends: progress on stderr, the
    /// final line (or JSON lines) on stdout.
    Watch(Watch),
    /// Ask the server's grpc.health.v1 service whether it serves; exits 0
    /// if it does (for compose health checks and scripts).
    Health,
    /// Cancel a job (a job that has already ended is left as it is).
    Cancel(JobId),
    /// Download a finished job's artifacts: policy and reward weights
    /// (safetensors, loadable in PyTorch), the job spec, metrics.csv, summary.json.
    Export(Export),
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
    Eval(Eval),
    /// Logged product data: record logs from an environment and a
    /// controller; check a log against a schema.
    #[command(subcommand)]
    Logs(LogsCommand),
    /// The demonstrations grid: one job per (number of demos, seed), run in
    /// parallel; writes a table and a PNG of normalized return against the
    /// number of expert trajectories.
    Study(Study),
    /// PNG figures of a job: learning curves, the learned reward.
    #[command(subcommand)]
    Plot(PlotCommand),
    /// Learned rewards (a job's reward.safetensors).
    #[command(subcommand)]
    Reward(RewardCommand),
}

#[derive(Subcommand, Debug)]
pub(crate) enum RewardCommand {
    /// How a learned reward agrees with an environment's true reward on the
    /// steps of a demo file, as JSON: the Pearson correlation with the
    /// rewards the file recorded, and the EPIC distance (0 to 1, blind to
    /// shaping and scale) to the environment's reward function; for a
    /// reward that learned an absorbing state (GCL's, AIRL's with
    /// `absorbing`), `absorbing_value`: what it adds to a terminal step.
    Score {
        /// A reward.safetensors exported from a GAIL, AIRL, GCL, DAC or IQ-Learn job.
        reward: PathBuf,
        /// The demo file (safetensors) whose steps it is scored on.
        #[arg(long)]
        demos: PathBuf,
        /// The environment whose reward EPIC compares with: by default the
        /// demo file's (a changed world's id and options to compare there).
        #[arg(long)]
        env: Option<String>,
        /// Environment option, KEY=VALUE (VALUE as JSON); repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// The discount EPIC's canonicalization uses.
        #[arg(long, default_value_t = 0.99)]
        gamma: f64,
        /// Seeds EPIC's sample of continuous actions.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
}

#[derive(clap::Args, Debug)]
pub(crate) struct Run {
    /// The job file (TOML).
    pub(crate) job: PathBuf,
    /// Rollout workers to start. Default: 2, or as many as an off-policy
    /// job's actors and its evaluations need (they hold a slot each).
    #[arg(long)]
    pub(crate) workers: Option<usize>,
    /// Slots (parallel tasks) per worker.
    #[arg(long, default_value_t = 1)]
    pub(crate) slots: usize,
    /// Where the artifacts go. Default: runs/<job name>.
    #[arg(long)]
    pub(crate) out: Option<PathBuf>,
    /// Print one JSON line per progress update instead of a bar.
    #[arg(long)]
    pub(crate) json: bool,
    /// Override the job file's seed.
    #[arg(long)]
    pub(crate) seed: Option<u64>,
    /// Continue the run that Ctrl-C (or a crash) interrupted in --out,
    /// from its checkpoint, instead of starting again.
    #[arg(long)]
    pub(crate) resume: bool,
}

#[derive(clap::Args, Debug)]
pub(crate) struct Check {
    /// The job file (TOML).
    pub(crate) job: PathBuf,
}

#[derive(clap::Args, Debug)]
pub(crate) struct Submit {
    /// The job file (TOML).
    pub(crate) job: PathBuf,
    /// Override the job file's seed.
    #[arg(long)]
    pub(crate) seed: Option<u64>,
}

#[derive(clap::Args, Debug)]
pub(crate) struct Listing {
    /// Print the list as one JSON array instead of a table.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(clap::Args, Debug)]
pub(crate) struct JobId {
    /// The job's id (`irl jobs` lists them), e.g. job-000001.
    pub(crate) job_id: String,
}

#[derive(clap::Args, Debug)]
pub(crate) struct Watch {
    /// The job's id (`irl jobs` lists them), e.g. job-000001.
    pub(crate) job_id: String,
    /// Print one JSON line per progress update instead of a bar.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(clap::Args, Debug)]
pub(crate) struct Export {
    /// The job's id (`irl jobs` lists them), e.g. job-000001.
    pub(crate) job_id: String,
    /// The folder to write them into: new, empty, or an earlier export
    /// of the same job (another job's export there is refused, so two
    /// jobs' files never mix).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// Also write the policy as policy.onnx, for onnxruntime: input
    /// `observation` [batch, obs_dim]; outputs `action` (deterministic:
    /// argmax, or the mean clipped to the bounds, or a squashed policy's
    /// squashed mean) and the distribution (`log_probs`, or `mean` and
    /// `log_std`); and a learned reward as reward.onnx (inputs
    /// `observation`, `action`, for IQ-Learn also `next_observation` and
    /// `done`; output `reward`). docs/ONNX.md says how to run them.
    #[arg(long)]
    pub(crate) onnx: bool,
}

#[derive(clap::Args, Debug)]
pub(crate) struct Pilot {
    /// The running job (GAIL or AIRL on uav-landing) to fly.
    pub(crate) job_id: String,
    /// Fly as the scripted pilot (`irl demos pilot`'s), which watches and
    /// intervenes by the thresholds below. (A person flies in the web
    /// console's live view.)
    #[arg(long, required = true)]
    pub(crate) scripted: bool,
    /// Take the controls when the craft is this far (m, seen from above)
    /// from the straight line from its start to the pad.
    #[arg(long, default_value_t = 1.0)]
    pub(crate) take_over_at: f64,
    /// Give them back once it is within this again.
    #[arg(long, default_value_t = 0.3)]
    pub(crate) hand_back_at: f64,
    /// Episodes to fly (0: until interrupted).
    #[arg(long, default_value_t = 10)]
    pub(crate) episodes: u32,
    /// Simulated seconds per second (1: real time).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) clock_speed: f64,
    /// Episode k is reset with seed + k; the pilot's habits with seed.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Print one JSON object per episode instead of a line of text.
    #[arg(long)]
    pub(crate) json: bool,
}

#[derive(clap::Args, Debug)]
pub(crate) struct Eval {
    /// The environment's id (`irl env list`).
    #[arg(long)]
    pub(crate) env: String,
    /// Environment option, KEY=VALUE; repeatable.
    #[arg(long = "option", value_name = "KEY=VALUE")]
    pub(crate) options: Vec<String>,
    /// A policy.safetensors exported from a job, `rule` (air-purifier's
    /// rule-based controller) or `random`.
    #[arg(long)]
    pub(crate) controller: String,
    /// With a policy: sample from it instead of taking its most likely action.
    #[arg(long)]
    pub(crate) sample: bool,
    /// Episodes to run.
    #[arg(long, default_value_t = 200)]
    pub(crate) episodes: usize,
    /// Episode k is reset with seed + k.
    #[arg(long, default_value_t = 1000)]
    pub(crate) seed: u64,
}

#[derive(clap::Args, Debug)]
pub(crate) struct Study {
    /// A job file with a [demos] table (and an [expert] table to make the
    /// demo file if it is missing).
    pub(crate) job: PathBuf,
    /// Override the job file's algorithm.
    #[arg(long)]
    pub(crate) algo: Option<String>,
    /// Override the job file's environment id.
    #[arg(long)]
    pub(crate) env: Option<String>,
    /// Numbers of demonstrations, comma-separated.
    #[arg(long, value_delimiter = ',', default_value = "1,4,10,25")]
    pub(crate) demos: Vec<usize>,
    /// Seeds per number of demos (the job's seed, +1, ...).
    #[arg(long, default_value_t = 3)]
    pub(crate) seeds: u64,
    /// Where the table, the figure and every job's artifacts go.
    #[arg(long, default_value = "runs/study")]
    pub(crate) out: PathBuf,
    /// Embedded workers (without --server).
    #[arg(long, default_value_t = 2)]
    pub(crate) workers: usize,
}

#[derive(Subcommand, Debug)]
pub(crate) enum LogsCommand {
    /// Run a controller in an environment and write what a device would
    /// log: one row per step (episode, time_s, the observation's named
    /// columns, the action's), as .csv, .jsonl or .parquet by --out's
    /// extension. Prints the run's figures and the [logs] table that reads
    /// the file.
    Record {
        /// The environment's id (`irl env list`).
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
        /// Episodes to log.
        #[arg(long, default_value_t = 500)]
        episodes: usize,
        /// Episode k is reset with seed + k.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The log file to write: .csv, .jsonl or .parquet.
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
pub(crate) enum PlotCommand {
    /// True return per evaluation (with the expert's and the random policy's)
    /// and the reward model's loss, against iterations; a dynamics job's
    /// training and held-out loss per epoch. (A MaxEnt job has no curves:
    /// `irl plot reward` draws its grid.)
    Curves {
        /// An exported job directory (`irl export`, `irl run --out`), or a job id on the server.
        job: String,
        /// The PNG to write.
        #[arg(long, default_value = "curves.png")]
        out: PathBuf,
    },
    /// A dynamics job's held-out episodes: each state number's logged
    /// trajectory against the model's open-loop rollout of the same actions.
    Dynamics {
        /// An exported dynamics job directory, or a job id on the server.
        job: String,
        /// The PNG to write.
        #[arg(long, default_value = "dynamics.png")]
        out: PathBuf,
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
        /// The PNG to write.
        #[arg(long, default_value = "reward.png")]
        out: PathBuf,
    },
}

impl PlotCommand {
    /// The job (a directory or an id) and the PNG of any plot.
    pub(crate) fn job_and_out(&self) -> (&str, &PathBuf) {
        match self {
            Self::Curves { job, out } | Self::Dynamics { job, out } | Self::Reward { job, out, .. } => (job, out),
        }
    }
}

#[derive(Subcommand, Debug)]
pub(crate) enum DemosCommand {
    /// Record episodes of a trained policy into a demo file.
    Record {
        /// A policy.safetensors exported from a job.
        #[arg(long)]
        policy: PathBuf,
        /// The environment's id (`irl env list`).
        #[arg(long)]
        env: String,
        /// Environment option, KEY=VALUE (VALUE as JSON: true, 9.81); repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// Episodes to keep.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Drop episodes whose true return is below this.
        #[arg(long)]
        min_return: Option<f64>,
        /// Episode k is reset with seed + k.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Take the most likely action instead of sampling.
        #[arg(long)]
        deterministic: bool,
        /// The demo file to write (safetensors).
        #[arg(long)]
        out: PathBuf,
    },
    /// Summarize a demo file.
    Info {
        /// A demo file (safetensors).
        file: PathBuf,
    },
    /// A demo episode's camera frames as one PNG strip: evenly spaced from
    /// its first step to its last, each labelled with its step.
    Show {
        /// A demo file (safetensors) whose observations hold camera frames.
        file: PathBuf,
        /// Which episode (0 is the first).
        #[arg(long, default_value_t = 0)]
        episode: usize,
        /// Frames to show, 1 to 32.
        #[arg(long, default_value_t = 8)]
        frames: usize,
        /// The PNG to write.
        #[arg(long)]
        out: PathBuf,
    },
    /// The learned reward of every step of a demo file, as CSV (episode,
    /// step, learned_reward, env_reward): what a job's reward.safetensors
    /// says of these demonstrations.
    Score {
        /// A demo file (safetensors).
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
        /// The environment (uav-landing only).
        #[arg(long, default_value = "uav-landing")]
        env: String,
        /// Environment option, KEY=VALUE (clock_speed=0.5 gives more time).
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// Episodes to fly.
        #[arg(long, default_value_t = 10)]
        episodes: usize,
        /// Episode k starts from seed + k.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The demo file to write (safetensors).
        #[arg(long)]
        out: PathBuf,
    },
    /// Import demonstrations recorded elsewhere: pilot logs as CSV
    /// (uav-landing: an `episode` column, the 15 observation columns and the
    /// 2 action columns, by name), a Minari dataset (HDF5 or Arrow, read by
    /// minari's own storage) or imitation's trajectory folder
    /// (`serialize.save`); docs/DEMOS.md. Minari and imitation run the
    /// Python package's irl.datasets (`pip install './python[datasets]'`).
    /// Bad input is refused naming its row, episode or field, and nothing
    /// is written then.
    Import {
        /// What SOURCE is.
        #[arg(long = "from", value_enum, default_value = "csv")]
        format: ImportFormat,
        /// The CSV log; the Minari dataset's id (in minari's root) or
        /// folder; imitation's folder.
        #[arg(required_unless_present = "csv")]
        source: Option<PathBuf>,
        /// The CSV log (the same as `--from csv SOURCE`).
        #[arg(long, conflicts_with_all = ["source", "format"])]
        csv: Option<PathBuf>,
        /// The environment: CSV logs are uav-landing's (the default); a
        /// Minari dataset names its own (this overrides it); imitation's
        /// folders name none, so it is required there.
        #[arg(long)]
        env: Option<String>,
        /// The demo file to write (safetensors).
        #[arg(long)]
        out: PathBuf,
        /// The Python that has the irl package with minari and pyarrow.
        #[arg(long, env = "IRL_PYTHON", default_value = "python3")]
        python: PathBuf,
    },
    /// Write a demo file as a Minari dataset (which `minari.load_dataset`
    /// then reads) or as imitation's trajectory folder (which
    /// `imitation.data.serialize.load` reads), with the Python package's
    /// irl.datasets.
    Export {
        /// The demo file (safetensors).
        file: PathBuf,
        /// The format to write.
        #[arg(long, value_enum)]
        to: ExportFormat,
        /// Minari: the dataset's id, `namespace/name-v0`.
        #[arg(long, required_if_eq("to", "minari"))]
        dataset_id: Option<String>,
        /// Minari: the datasets' root (default $MINARI_DATASETS_PATH, else
        /// ~/.minari/datasets).
        #[arg(long)]
        root: Option<PathBuf>,
        /// Minari: its storage.
        #[arg(long, value_enum, default_value = "hdf5")]
        data_format: MinariFormat,
        /// imitation: the folder to write (it must not exist).
        #[arg(long, required_if_eq("to", "imitation"))]
        out: Option<PathBuf>,
        /// The Python that has the irl package with minari and pyarrow.
        #[arg(long, env = "IRL_PYTHON", default_value = "python3")]
        python: PathBuf,
    },
    /// Fly uav-landing episodes with the scripted pilot (a person's reaction
    /// delay, noisy and saturating corrections, occasional overshoot) and
    /// save them as demonstrations, failed landings included, as a person's
    /// would be. Prints the set's success rate and touchdown error.
    Pilot {
        /// The environment (uav-landing only).
        #[arg(long, default_value = "uav-landing")]
        env: String,
        /// Environment option, KEY=VALUE; clock_speed defaults to 0 here (as
        /// fast as the CPU goes) unless given.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// Episodes to fly.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Episode k is seeded with seed + k; the pilot's own habits with seed.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// The demo file to write (safetensors).
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(Subcommand, Debug)]
pub(crate) enum EnvCommand {
    /// Registered environments: ids, spaces, time limits, options.
    List,
    /// Step an environment through a file of actions and print JSON lines:
    /// {"obs": [...]} after reset, then {"obs", "reward", "terminated",
    /// "truncated"} per action, until the episode or the actions end.
    Trace {
        /// The environment's id (`irl env list`).
        #[arg(long)]
        env: String,
        /// Environment option, KEY=VALUE (VALUE as JSON: 9.81, true, "x"); repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// The seed of the reset.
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
        /// The environment's id (`irl env list`).
        #[arg(long)]
        env: String,
        /// Environment option, KEY=VALUE; repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// Steps per thread.
        #[arg(long, default_value_t = 1_000_000)]
        steps: u64,
        /// Threads, each stepping its own environment.
        #[arg(long, default_value_t = 1)]
        threads: usize,
    },
    /// Run a hand-written controller and report the mean and std of its
    /// returns: gymnasium's lander heuristic (re-implemented) for
    /// LunarLander-v3, today's rule-based controller for air-purifier;
    /// episode i is reset with seed S+i.
    Heuristic {
        /// The environment: LunarLander-v3 or air-purifier.
        #[arg(long, default_value = "LunarLander-v3")]
        env: String,
        /// Continuous actions (the same as --option continuous=true).
        #[arg(long)]
        continuous: bool,
        /// Environment option, KEY=VALUE; repeatable.
        #[arg(long = "option", value_name = "KEY=VALUE")]
        options: Vec<String>,
        /// Episodes to run.
        #[arg(long, default_value_t = 100)]
        episodes: usize,
        /// Episode i is reset with seed + i.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Also list every episode's return.
        #[arg(long)]
        per_episode: bool,
    },
}

/// `--option KEY=VALUE` pairs as an options object; VALUE is JSON when it
/// parses as JSON, a string otherwise.
pub(crate) fn parse_options(pairs: &[String]) -> anyhow::Result<serde_json::Map<String, serde_json::Value>> {
    let mut map = serde_json::Map::new();
    for pair in pairs {
        let (key, value) = pair.split_once('=').ok_or_else(|| anyhow!("--option {pair}: expected KEY=VALUE"))?;
        let value = serde_json::from_str(value).unwrap_or_else(|_| serde_json::Value::String(value.to_string()));
        map.insert(key.to_string(), value);
    }
    Ok(map)
}

#[cfg(test)]
mod tests {
    use clap::CommandFactory;

    use super::*;

    /// Every argument of every command, with the path of commands to it.
    fn all_args(command: &clap::Command, path: &str, out: &mut Vec<(String, String, bool)>) {
        for arg in command.get_arguments() {
            out.push((path.to_string(), arg.get_id().to_string(), arg.get_help().is_some()));
        }
        for sub in command.get_subcommands() {
            all_args(sub, &format!("{path} {}", sub.get_name()), out);
        }
    }

    #[test]
    fn every_argument_of_every_command_says_what_it_is() {
        Cli::command().debug_assert();
        let mut args = Vec::new();
        all_args(&Cli::command(), "irl", &mut args);
        let bare: Vec<String> = args
            .iter()
            .filter(|(_, id, helped)| !helped && id != "help" && id != "version")
            .map(|(p, id, _)| format!("{p} {id}"))
            .collect();
        assert!(bare.is_empty(), "arguments without help text: {bare:?}");
    }

    #[test]
    fn server_flags_are_global_and_the_server_comes_from_the_flag_or_the_environment() {
        let cli = Cli::try_parse_from(["irl", "--server", "http://a:1", "workers"]).unwrap();
        assert_eq!(cli.server.remote().url, "http://a:1");
        let cli = Cli::try_parse_from(["irl", "jobs", "--server", "http://b:2", "--json"]).unwrap();
        assert_eq!(cli.server.remote().url, "http://b:2");
        assert!(matches!(cli.command, Command::Jobs(Listing { json: true })));
        let cli = Cli::try_parse_from(["irl", "run", "job.toml"]).unwrap();
        assert!(cli.server.explicit().is_none(), "irl run without --server is embedded");
    }
}

/// What `irl demos import` reads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum ImportFormat {
    Csv,
    Minari,
    Imitation,
}

/// What `irl demos export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum ExportFormat {
    Minari,
    Imitation,
}

/// Minari's two storage layouts.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum MinariFormat {
    Hdf5,
    Arrow,
}
