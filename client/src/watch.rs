//! Following a job to its end: a progress bar on a terminal, a plain line
//! every few seconds anywhere else (a CI log, a pipe), both on stderr, or
//! JSON lines on stdout with `--json`; how it ended is the caller's to say
//! (`irl watch` says it on stdout). A server that goes away (a restart, a SIGTERM) does
//! not end the watch: it says so, reconnects with backoff and goes on, as
//! the restarted server resumes its jobs.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::anyhow;
use futures::StreamExt;
use indicatif::{ProgressBar, ProgressStyle};
use irl_proto::v1 as pb;

use crate::cli::Watch;
use crate::remote::{Remote, connect, state_name};

/// How progress is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Output {
    /// A bar on stderr (a terminal).
    Bar,
    /// A plain line on stderr every few seconds and at every change of state.
    Lines,
    /// One JSON object per update on stdout, nothing else there.
    Json,
    /// Nothing but errors (a command that only waits).
    Quiet,
}

impl Output {
    /// JSON lines if asked, else a bar on a terminal, else plain lines.
    pub(crate) fn pick(json: bool) -> Self {
        match (json, std::io::stderr().is_terminal()) {
            (true, _) => Self::Json,
            (false, true) => Self::Bar,
            (false, false) => Self::Lines,
        }
    }
}

/// How often the plain lines come while nothing else changes.
const LINE_EVERY: Duration = Duration::from_secs(5);
/// Longest wait between reconnection attempts.
const MAX_BACKOFF: Duration = Duration::from_secs(5);

/// `irl watch`: progress on stderr (or JSON lines on stdout) until the job
/// ends, then how it ended on stdout. Ctrl-C stops the watch, not the job.
pub(crate) async fn command(args: &Watch, remote: &Remote) -> anyhow::Result<()> {
    let output = Output::pick(args.json);
    let view = View::new("job", output);
    let bar = view.bar.clone();
    let info = tokio::select! {
        info = follow_to_end(remote, &args.job_id, view) => info?,
        _ = tokio::signal::ctrl_c() => {
            bar.finish_and_clear();
            eprintln!("stopped watching; job {} goes on on the server", args.job_id);
            std::process::exit(130);
        }
    };
    if output != Output::Json {
        println!("{}", final_line("job", &info));
    }
    crate::remote::finish_message(&info)
}

/// Follows `job_id` until it ends (whatever the state it ends in) and
/// returns its last info. A bar or plain lines say how it ended (on stderr).
pub(crate) async fn watch(remote: &Remote, job_id: &str, label: &str, output: Output) -> anyhow::Result<pb::JobInfo> {
    let info = follow_to_end(remote, job_id, View::new(label, output)).await?;
    if matches!(output, Output::Bar | Output::Lines) {
        eprintln!("{}", final_line(label, &info));
    }
    Ok(info)
}

/// The watch of [`watch`], through `view`, until the job ends.
async fn follow_to_end(remote: &Remote, job_id: &str, mut view: View) -> anyhow::Result<pb::JobInfo> {
    let mut backoff = Duration::from_millis(100);
    let mut lost = false;
    loop {
        match follow(remote, job_id, &mut view, &mut lost).await {
            Ok(info) if is_final(info.state) => {
                view.finish(&info);
                return Ok(info);
            }
            Ok(_) => view.note(&format!("{}: the server ended the watch (shutting down?); reconnecting", remote.url), &mut lost),
            // A server that was never reached is an error, not a restart.
            Err(Follow::Lost(why)) if !view.seen_any() => {
                view.abandon();
                return Err(why);
            }
            Err(Follow::Broke(status)) if !view.seen_any() => {
                view.abandon();
                return Err(anyhow!("{}", crate::remote::explain(remote, &status).await));
            }
            Err(Follow::Broke(status)) => {
                view.note(&format!("lost the server at {}: {}; reconnecting", remote.url, crate::remote::describe(&status)), &mut lost)
            }
            Err(Follow::Lost(why)) => {
                view.note(&format!("lost the server at {}: {}; reconnecting", remote.url, irl_plumbing::error_text(&*why)), &mut lost)
            }
            Err(Follow::Refused(e)) => {
                view.abandon();
                return Err(e);
            }
        }
        tokio::time::sleep(backoff).await;
        backoff = (backoff * 2).min(MAX_BACKOFF);
    }
}

enum Follow {
    /// The server is gone or the stream broke: try again.
    Lost(anyhow::Error),
    /// A call broke with this status: try again (or, before any answer,
    /// look into what listens there).
    Broke(tonic::Status),
    /// The server answered no (no such job, a bad token): give up.
    Refused(anyhow::Error),
}

/// One connection's watch: feeds every update to `view` and returns the
/// last one when the stream ends.
async fn follow(remote: &Remote, job_id: &str, view: &mut View, lost: &mut bool) -> Result<pb::JobInfo, Follow> {
    let mut client = connect(remote).await.map_err(Follow::Lost)?;
    let request = pb::WatchJobRequest { job_id: job_id.to_string() };
    let mut stream = client.watch_job(request).await.map_err(classify)?.into_inner();
    if std::mem::take(lost) {
        view.say(&format!("reconnected to {}", remote.url));
    }
    let mut last = None;
    while let Some(item) = stream.next().await {
        let info = item.map_err(classify)?;
        view.update(&info);
        last = Some(info);
    }
    last.ok_or_else(|| Follow::Lost(anyhow!("the watch ended before any update")))
}

/// Errors that mean the server is away (retry) from those that mean it
/// refuses (stop).
fn classify(status: tonic::Status) -> Follow {
    use tonic::Code;
    match status.code() {
        Code::Unavailable | Code::Unknown | Code::Internal | Code::Cancelled | Code::DeadlineExceeded | Code::Aborted => {
            Follow::Broke(status)
        }
        _ => Follow::Refused(anyhow!("{}", crate::remote::describe(&status))),
    }
}

pub(crate) fn is_final(state: i32) -> bool {
    matches!(pb::JobState::try_from(state), Ok(pb::JobState::Succeeded | pb::JobState::Failed | pb::JobState::Cancelled))
}

/// The job's progress in one line: steps, its result so far, reward loss;
/// or what it waits for.
pub(crate) fn progress_line(info: &pb::JobInfo) -> String {
    let p = info.progress.unwrap_or_default();
    if !info.waiting_for.is_empty() {
        return info.waiting_for.clone();
    }
    let disc = if p.reward_loss != 0.0 { format!(" | D loss {:.3} acc {:.2}", p.reward_loss, p.reward_accuracy) } else { String::new() };
    format!("{} steps | {}{disc}", p.env_steps, result(&p))
}

/// The job's result as far as it goes: the final evaluation once there is
/// one, else the last periodic one, each labelled as what it is.
pub(crate) fn result(p: &pb::Progress) -> String {
    let label = if p.eval_is_final { "final return" } else { "eval return" };
    match (p.has_eval, p.has_normalized_return) {
        (false, _) => "eval return -".to_string(),
        (true, false) => format!("{label} {:.1}", p.eval_return_mean),
        (true, true) => format!("{label} {:.1} ({:.0}% of expert)", p.eval_return_mean, 100.0 * p.normalized_return),
    }
}

/// Where the watch's output goes.
struct View {
    label: String,
    output: Output,
    bar: ProgressBar,
    /// Whether the bar has its length yet (it shows a spinner until then).
    sized: bool,
    started: Instant,
    last_line: Option<(Instant, String)>,
    /// The last JSON line printed (an update that changes nothing it shows
    /// prints none).
    last_json: Option<String>,
    /// Whether any update arrived (from any connection).
    updated: bool,
}

impl View {
    fn new(label: &str, output: Output) -> Self {
        let bar = if output == Output::Bar { ProgressBar::new_spinner() } else { ProgressBar::hidden() };
        bar.set_style(ProgressStyle::with_template("{prefix:.bold} [{elapsed_precise}] {spinner} {msg}").expect("valid template"));
        bar.set_prefix(label.to_string());
        bar.enable_steady_tick(Duration::from_millis(200));
        Self {
            label: label.to_string(),
            output,
            bar,
            sized: false,
            started: Instant::now(),
            last_line: None,
            last_json: None,
            updated: false,
        }
    }

    fn seen_any(&self) -> bool {
        self.updated
    }

    fn update(&mut self, info: &pb::JobInfo) {
        self.updated = true;
        let p = info.progress.unwrap_or_default();
        match self.output {
            Output::Bar => {
                if !self.sized && p.max_iterations > 0 {
                    let style = ProgressStyle::with_template("{prefix:.bold} [{elapsed_precise}] {bar:30.cyan/blue} it {pos}/{len} {msg}");
                    self.bar.set_style(style.expect("valid template").progress_chars("=> "));
                    self.bar.set_length(p.max_iterations);
                    self.sized = true;
                }
                self.bar.set_position(p.iteration);
                self.bar.set_message(progress_line(info));
            }
            Output::Lines => self.line(info),
            Output::Json => self.json(info),
            Output::Quiet => {}
        }
    }

    /// A plain line, when the state or what the job waits for changed, or
    /// every few seconds.
    fn line(&mut self, info: &pb::JobInfo) {
        let p = info.progress.unwrap_or_default();
        let state = state_name(info.state);
        let key = format!("{state}|{}", info.waiting_for);
        let due = self.last_line.as_ref().is_none_or(|(at, last)| *last != key || at.elapsed() >= LINE_EVERY);
        if due {
            let its = if p.max_iterations > 0 { format!("it {}/{}", p.iteration, p.max_iterations) } else { format!("it {}", p.iteration) };
            let phases = phase_seconds(&p).map(|s| format!(" | {s}")).unwrap_or_default();
            eprintln!(
                "[{:>5.0}s] {} {} {state}: {its} | {}{phases}",
                self.started.elapsed().as_secs_f64(),
                self.label,
                info.job_id,
                progress_line(info)
            );
            self.last_line = Some((Instant::now(), key));
        }
    }

    /// A JSON line, unless it says what the last one said.
    fn json(&mut self, info: &pb::JobInfo) {
        let line = json_line(info).to_string();
        if self.last_json.as_ref() != Some(&line) {
            println!("{line}");
            self.last_json = Some(line);
        }
    }

    /// Something the user should know, once (`flag` says it was said).
    fn note(&self, message: &str, flag: &mut bool) {
        if !*flag {
            self.say(message);
        }
        *flag = true;
    }

    fn say(&self, message: &str) {
        if self.output != Output::Quiet {
            self.bar.suspend(|| eprintln!("{message}"));
        }
    }

    /// The job ended: the bar goes; JSON lines end with the final state
    /// (once: the last update may have been it).
    fn finish(&mut self, info: &pb::JobInfo) {
        self.bar.finish_and_clear();
        if self.output == Output::Json {
            self.json(info);
        }
    }

    fn abandon(&self) {
        self.bar.finish_and_clear();
    }
}

/// Where the last iteration's time went (Progress's per-phase seconds, as
/// metrics.csv's columns): "s/it collect 0.005 reward 0.005 policy 0.062
/// eval 0.016 ckpt 0.000 wait 0.000"; None before the first iteration.
fn phase_seconds(p: &pb::Progress) -> Option<String> {
    (p.iteration > 0).then(|| {
        let phases = phases_of(p).map(|(short, _, seconds)| format!("{short} {seconds:.3}")).join(" ");
        format!("s/it {phases}")
    })
}

/// The last iteration's seconds by phase: the short name a progress line
/// shows, the name of metrics.csv's column without `_seconds` (the JSON
/// lines'), and the seconds.
fn phases_of(p: &pb::Progress) -> [(&'static str, &'static str, f64); 6] {
    [
        ("collect", "collect", p.collect_seconds),
        ("reward", "reward_update", p.reward_update_seconds),
        ("policy", "policy_update", p.policy_update_seconds),
        ("eval", "evaluation", p.evaluation_seconds),
        ("ckpt", "checkpoint", p.checkpoint_seconds),
        ("wait", "waiting_for_workers", p.waiting_for_workers_seconds),
    ]
}

/// How a job ended, in one line.
pub(crate) fn final_line(label: &str, info: &pb::JobInfo) -> String {
    let p = info.progress.unwrap_or_default();
    let how = match pb::JobState::try_from(info.state) {
        Ok(pb::JobState::Failed) => format!("failed: {}", info.error),
        _ => state_name(info.state).to_string(),
    };
    format!("{label} {} {how} after {} iterations, {} env steps | {}", info.job_id, p.iteration, p.env_steps, result(&p))
}

fn json_line(info: &pb::JobInfo) -> serde_json::Value {
    let p = info.progress.unwrap_or_default();
    let mut line = serde_json::json!({
        "job_id": info.job_id, "state": state_name(info.state), "iteration": p.iteration, "max_iterations": p.max_iterations,
        "env_steps": p.env_steps, "eval_return_mean": p.has_eval.then_some(p.eval_return_mean),
        "normalized_return": (p.has_eval && p.has_normalized_return).then_some(p.normalized_return),
        "reward_loss": p.reward_loss, "reward_accuracy": p.reward_accuracy, "train_seconds": p.train_seconds,
    });
    if p.has_eval {
        line["eval_is_final"] = p.eval_is_final.into();
    }
    if p.intervention_steps > 0 {
        line["intervention_steps"] = p.intervention_steps.into();
    }
    if p.iteration > 0 {
        // The last iteration's, named as metrics.csv's *_seconds columns.
        line["seconds"] =
            phases_of(&p).into_iter().map(|(_, name, seconds)| (name.to_string(), serde_json::Value::from(seconds))).collect();
    }
    if !info.waiting_for.is_empty() {
        line["waiting_for"] = info.waiting_for.clone().into();
    }
    if !info.error.is_empty() {
        line["error"] = info.error.clone().into();
    }
    line
}
