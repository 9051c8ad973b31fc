//! `irl plot ...`: figures of an exported job directory, or of a job id
//! exported first (the drawing itself is irl-plot's).

use std::path::{Path, PathBuf};

use anyhow::bail;

use crate::cli::PlotCommand;
use crate::remote::{Remote, connect};

pub(crate) async fn command(command: PlotCommand, remote: &Remote) -> anyhow::Result<()> {
    let (job, out) = command.job_and_out();
    // A directory is plotted as it is; anything else is a job id to export first.
    let local = PathBuf::from(job);
    let dir = if local.is_dir() {
        local
    } else if looks_like_a_path(job) {
        bail!("{job}: no such directory (give an exported job directory, or a job id such as job-000001)");
    } else {
        let mut client = connect(remote).await?;
        let dir = std::env::temp_dir().join(format!("irl-plot-{job}-{}", std::process::id()));
        crate::export::export(&mut client, remote, job, &dir).await?;
        dir
    };
    match &command {
        PlotCommand::Curves { .. } => irl_plot::curves(&dir, out)?,
        PlotCommand::Dynamics { .. } => irl_plot::dynamics(&dir, out)?,
        PlotCommand::Reward { x, y, fix, .. } => irl_plot::reward(&dir, x.as_deref(), y.as_deref(), fix, out)?,
    }
    println!("{}", out.display());
    Ok(())
}

/// Whether a job argument was meant as a directory (`runs/x`, `./x`, an
/// existing file) rather than a job id, which never has a path separator.
fn looks_like_a_path(job: &str) -> bool {
    job.contains(std::path::MAIN_SEPARATOR) || job.starts_with('.') || Path::new(job).exists()
}
