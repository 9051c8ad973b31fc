//! Following a job to its end: a progress bar on a terminal, a plain line
//! every few seconds anywhere else (a CI log, a pipe), or JSON lines on
//! stdout with `--json`. A server that goes away (a restart, a SIGTERM) does
//! not end the watch: it says so, reconnects with backoff and goes on, as
//! the restarted server resumes its jobs.

use std::io::IsTerminal;
use std::time::{Duration, Instant};

use anyhow::anyhow;
use futures::StreamExt;
use indicatif::{ProgressBar, ProgressStyle};
use irl_proto::v1 as pb;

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

/// Follows `job_id` until it ends (whatever the state it ends in) and
/// returns its last info.
pub(crate) async fn watch(remote: &Remote, job_id: &str, label: &str, output: Output) -> anyhow::Result<pb::JobInfo> {
    let mut view = View::new(label, output);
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
            Follow::Lost(anyhow!("{}", crate::remote::describe(&status)))
        }
        _ => Follow::Refused(anyhow!("{}", crate::remote::describe(&status))),
    }
}

pub(crate) fn is_final(state: i32) -> bool {
    matches!(pb::JobState::try_from(state), Ok(pb::JobState::Succeeded | pb::JobState::Failed | pb::JobState::Cancelled))
}

/// The job's progress in one line: iteration, steps, return, reward loss.
pub(crate) fn progress_line(info: &pb::JobInfo) -> String {
    let p = info.progress.unwrap_or_default();
    if !info.waiting_for.is_empty() {
        return info.waiting_for.clone();
    }
    let ret = match (p.has_eval, p.has_normalized_return) {
        (false, _) => "return -".to_string(),
        (true, false) => format!("return {:.1}", p.eval_return_mean),
        (true, true) => format!("return {:.1} ({:.0}% of expert)", p.eval_return_mean, 100.0 * p.normalized_return),
    };
    let disc = if p.reward_loss != 0.0 { format!(" | D loss {:.3} acc {:.2}", p.reward_loss, p.reward_accuracy) } else { String::new() };
    format!("{} steps | {ret}{disc}", p.env_steps)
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
    /// Whether any update arrived (from any connection).
    updated: bool,
}

impl View {
    fn new(label: &str, output: Output) -> Self {
        let bar = if output == Output::Bar { ProgressBar::new_spinner() } else { ProgressBar::hidden() };
        bar.set_style(ProgressStyle::with_template("{prefix:.bold} [{elapsed_precise}] {spinner} {msg}").expect("valid template"));
        bar.set_prefix(label.to_string());
        bar.enable_steady_tick(Duration::from_millis(200));
        Self { label: label.to_string(), output, bar, sized: false, started: Instant::now(), last_line: None, updated: false }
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
            Output::Json => println!("{}", json_line(info)),
            Output::Quiet => {}
        }
    }

    /// A plain line, when the state or what the job waits for changed, or
    /// every few seconds.
    fn line(&mut self, info: &pb::JobInfo) {
        let p = info.progress.unwrap_or_default();
        let state = if info.waiting_for.is_empty() { state_name(info.state) } else { "waiting" };
        let key = format!("{state}|{}", info.waiting_for);
        let due = self.last_line.as_ref().is_none_or(|(at, last)| *last != key || at.elapsed() >= LINE_EVERY);
        if due {
            let its = if p.max_iterations > 0 { format!("it {}/{}", p.iteration, p.max_iterations) } else { format!("it {}", p.iteration) };
            eprintln!(
                "[{:>5.0}s] {} {} {state}: {its} | {}",
                self.started.elapsed().as_secs_f64(),
                self.label,
                info.job_id,
                progress_line(info)
            );
            self.last_line = Some((Instant::now(), key));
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

    /// The job ended: the bar goes, a line says how.
    fn finish(&self, info: &pb::JobInfo) {
        self.bar.finish_and_clear();
        match self.output {
            Output::Json => println!("{}", json_line(info)),
            Output::Quiet => {}
            Output::Bar | Output::Lines => eprintln!("{}", final_line(&self.label, info)),
        }
    }

    fn abandon(&self) {
        self.bar.finish_and_clear();
    }
}

/// How a job ended, in one line.
pub(crate) fn final_line(label: &str, info: &pb::JobInfo) -> String {
    let p = info.progress.unwrap_or_default();
    let how = match pb::JobState::try_from(info.state) {
        Ok(pb::JobState::Failed) => format!("failed: {}", info.error),
        _ => state_name(info.state).to_string(),
    };
    format!("{label} {} {how} after {} iterations, {} env steps | {}", info.job_id, p.iteration, p.env_steps, progress_line(info))
}

fn json_line(info: &pb::JobInfo) -> serde_json::Value {
    let p = info.progress.unwrap_or_default();
    let mut line = serde_json::json!({
        "job_id": info.job_id, "state": state_name(info.state), "iteration": p.iteration, "max_iterations": p.max_iterations,
        "env_steps": p.env_steps, "eval_return_mean": p.has_eval.then_some(p.eval_return_mean),
        "normalized_return": (p.has_eval && p.has_normalized_return).then_some(p.normalized_return),
        "reward_loss": p.reward_loss, "reward_accuracy": p.reward_accuracy, "train_seconds": p.train_seconds,
    });
    if p.intervention_steps > 0 {
        line["intervention_steps"] = p.intervention_steps.into();
    }
    if !info.waiting_for.is_empty() {
        line["waiting_for"] = info.waiting_for.clone().into();
    }
    if !info.error.is_empty() {
        line["error"] = info.error.clone().into();
    }
    line
}
