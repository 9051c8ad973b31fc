//! `irl submit`: a job file (its demos made first if they are missing)
//! submitted to a server.

use std::path::PathBuf;

use crate::cli::Submit;
use crate::remote::{Remote, connect, submit};
use crate::runfile::RunFile;

/// Prints the new job's id.
pub(crate) async fn command(args: &Submit, remote: &Remote) -> anyhow::Result<()> {
    let run_file = RunFile::load(&args.job, args.seed)?;
    let mut client = connect(remote).await?;
    // A missing demo file is made first, as `irl run` makes it (the
    // expert's artifacts in runs/<job name>/expert).
    crate::run::ensure_demos(remote, &run_file, &PathBuf::from("runs").join(&run_file.spec.name), false).await?;
    let id = submit(&mut client, remote, &run_file).await?;
    println!("{id}");
    Ok(())
}
