//! `irl cancel`: a job cancelled, and waited for until it has stopped.

use anyhow::bail;
use irl_proto::v1 as pb;

use crate::remote::{Remote, answer, connect, state_name};
use crate::watch;

/// Asks for the cancel, then waits for the job to stop. A job that had
/// already ended is left as it was, and that is no error: the server
/// answers with its final state, and this says so.
pub(crate) async fn command(job_id: &str, remote: &Remote) -> anyhow::Result<()> {
    let mut client = connect(remote).await?;
    let request = pb::CancelJobRequest { job_id: job_id.to_string() };
    let before = answer(remote, &format!("cancel {job_id}"), client.cancel_job(request)).await?;
    if watch::is_final(before.state) {
        println!("{}", already_ended(job_id, before.state));
        return Ok(());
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

/// What the cancel of an ended job says (the console's and Python's words too).
fn already_ended(job_id: &str, state: i32) -> String {
    format!("job {job_id} had already ended ({}); nothing to cancel", state_name(state))
}
