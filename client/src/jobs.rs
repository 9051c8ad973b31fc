//! `irl jobs`: the server's jobs, as a table or as JSON.

use irl_proto::v1 as pb;

use crate::cli::Listing;
use crate::remote::{Remote, answer, connect, printable, state_name};

pub(crate) async fn command(args: &Listing, remote: &Remote) -> anyhow::Result<()> {
    let mut client = connect(remote).await?;
    let jobs = answer(remote, "jobs", client.list_jobs(pb::ListJobsRequest {})).await?.jobs;
    if args.json {
        let list: Vec<serde_json::Value> = jobs.iter().map(json).collect();
        println!("{}", serde_json::Value::Array(list));
        return Ok(());
    }
    println!("{:<12} {:<10} {:<6} {:<16} {:>6} {:>10} {:>9}  NAME", "JOB", "STATE", "ALGO", "ENV", "ITER", "STEPS", "NORM");
    for j in &jobs {
        println!("{}", row(j));
    }
    let progress = |j: &pb::JobInfo| j.progress.unwrap_or_default();
    if jobs.iter().any(|j| progress(j).eval_is_final && progress(j).has_normalized_return) {
        println!("(NORM*: the final evaluation, on unseen seeds, of the policy the job kept; NORM: the last periodic evaluation)");
    }
    Ok(())
}

/// One job's row: NORM is the final evaluation's once there is one (marked
/// `*`, and said under the table), else the last periodic one's.
fn row(j: &pb::JobInfo) -> String {
    let p = j.progress.unwrap_or_default();
    // Only a job with an expert to normalize by has a normalized return.
    let norm = match (p.has_eval && p.has_normalized_return, p.eval_is_final) {
        (false, _) => String::new(),
        (true, true) => format!("{:.3}*", p.normalized_return),
        (true, false) => format!("{:.3}", p.normalized_return),
    };
    // A running job with no worker is running: what it waits for is a note.
    let note = if j.waiting_for.is_empty() { String::new() } else { format!("  ({})", printable(&j.waiting_for)) };
    format!(
        "{:<12} {:<10} {:<6} {:<16} {:>6} {:>10} {:>9}  {}{note}",
        printable(&j.job_id),
        state_name(j.state),
        printable(&j.algo),
        printable(&j.env_id),
        p.iteration,
        p.env_steps,
        norm,
        printable(&j.name)
    )
}

/// One job as JSON: the names `irl watch --json` uses.
fn json(j: &pb::JobInfo) -> serde_json::Value {
    let p = j.progress.unwrap_or_default();
    let mut value = serde_json::json!({
        "job_id": j.job_id, "name": j.name, "state": state_name(j.state), "algo": j.algo, "env_id": j.env_id,
        "iteration": p.iteration, "max_iterations": p.max_iterations, "env_steps": p.env_steps,
        "eval_return_mean": p.has_eval.then_some(p.eval_return_mean),
        "normalized_return": (p.has_eval && p.has_normalized_return).then_some(p.normalized_return),
        "eval_is_final": p.has_eval.then_some(p.eval_is_final),
        "created_unix_ms": j.created_unix_ms,
    });
    if !j.waiting_for.is_empty() {
        value["waiting_for"] = j.waiting_for.clone().into();
    }
    if !j.error.is_empty() {
        value["error"] = j.error.clone().into();
    }
    value
}
