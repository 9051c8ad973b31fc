//! `irl export`: a finished job's artifact files written into a folder,
//! each once it has arrived whole, and the folder marked as that job's.

use std::path::Path;

use anyhow::{Context, anyhow, bail};
use futures::StreamExt;
use irl_proto::v1 as pb;

use crate::cli::Export;
use crate::remote::{Client, Remote, connect};

/// Refuses a folder that holds another job's files, then exports.
pub(crate) async fn command(args: &Export, remote: &Remote) -> anyhow::Result<()> {
    check_export_folder(&args.out, &args.job_id, &remote.url)?;
    let mut client = connect(remote).await?;
    let mut files = export_marked(&mut client, remote, &args.job_id, &args.out).await?;
    if args.onnx {
        files.push(write_policy_onnx(&args.out, &args.job_id)?);
        files.extend(write_reward_onnx(&args.out)?);
    }
    println!("wrote {} files to {}", files.len(), args.out.display());
    Ok(())
}

/// reward.onnx beside an exported reward.safetensors, when the job learned
/// a reward and it has a graph (an IQ-Learn reward of continuous actions
/// has none: said on stderr, the export goes on).
fn write_reward_onnx(out: &Path) -> anyhow::Result<Option<String>> {
    let Ok(bytes) = std::fs::read(out.join("reward.safetensors")) else { return Ok(None) };
    let model = match irl_core::onnx::reward_graph(&bytes) {
        Ok(model) => model,
        Err(e) => {
            eprintln!("reward.onnx not written: {e}");
            return Ok(None);
        }
    };
    let name = "reward.onnx";
    irl_core::write_atomically(&out.join(name), &model).with_context(|| format!("cannot write {}", out.join(name).display()))?;
    Ok(Some(name.to_string()))
}

/// policy.onnx beside the exported policy.safetensors.
fn write_policy_onnx(out: &Path, job_id: &str) -> anyhow::Result<String> {
    let policy = out.join("policy.safetensors");
    let Ok(bytes) = std::fs::read(&policy) else {
        bail!("--onnx: {job_id} has no policy (no policy.safetensors among its artifacts), so there is nothing to write as ONNX");
    };
    let model = irl_core::onnx::policy_graph(&bytes).with_context(|| format!("--onnx: {}", policy.display()))?;
    let name = "policy.onnx";
    irl_core::write_atomically(&out.join(name), &model).with_context(|| format!("cannot write {}", out.join(name).display()))?;
    Ok(name.to_string())
}

/// `irl export --out DIR` takes a new or empty folder, or one holding an
/// earlier export of the same job: another job's files there would mix
/// with this one's (two TensorBoard runs read as one, a summary that is
/// not the policy's). Job ids restart with each data directory, so a job
/// is its id and its server.
pub(crate) fn check_export_folder(out: &Path, job_id: &str, server: &str) -> anyhow::Result<()> {
    let Ok(entries) = std::fs::read_dir(out) else { return Ok(()) };
    if entries.count() == 0 {
        return Ok(());
    }
    let this = export_mark(job_id, server);
    let marked = std::fs::read_to_string(out.join(EXPORT_MARKER)).ok().map(|s| s.trim().to_string());
    // Folders exported before the mark existed say their job in summary.json.
    let summary = || std::fs::read(out.join("summary.json")).ok().and_then(|b| serde_json::from_slice::<serde_json::Value>(&b).ok());
    let unmarked = || summary().and_then(|s| s["job_id"].as_str().map(|id| if id == job_id { this.clone() } else { id.to_string() }));
    match marked.or_else(unmarked) {
        Some(holder) if holder == this => Ok(()),
        Some(other) => bail!("--out {}: it holds the export of {other}; export each job into its own folder", out.display()),
        None => bail!("--out {}: it holds other files; export into a new or empty folder", out.display()),
    }
}

/// The file `irl export` leaves in its folder, naming the job exported.
const EXPORT_MARKER: &str = ".irl-job";

fn export_mark(job_id: &str, server: &str) -> String {
    format!("{job_id} from {}", irl_plumbing::tls::with_scheme(server))
}

/// [`export`], then the folder marked as this job's.
pub(crate) async fn export_marked(client: &mut Client, remote: &Remote, job_id: &str, out: &Path) -> anyhow::Result<Vec<String>> {
    let files = export(client, remote, job_id, out).await?;
    let mark = export_mark(job_id, &remote.url) + "\n";
    std::fs::write(out.join(EXPORT_MARKER), mark).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(files)
}

/// Writes every artifact file of a finished job into `out`, each once it
/// has arrived whole (a file the server finds damaged is never written).
pub(crate) async fn export(client: &mut Client, remote: &Remote, job_id: &str, out: &Path) -> anyhow::Result<Vec<String>> {
    let request = pb::GetArtifactsRequest { job_id: job_id.to_string() };
    let mut stream = crate::remote::answer(remote, &format!("export {job_id}"), client.get_artifacts(request)).await?;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let write = |name: &str, data: &[u8]| {
        irl_core::write_atomically(&out.join(name), data).with_context(|| format!("cannot write {}", out.join(name).display()))
    };
    let mut written = Vec::new();
    let mut current: Option<(String, Vec<u8>)> = None;
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|s| anyhow!("export {job_id}: {}", crate::remote::describe(&s)))?;
        if chunk.file_name.contains('/') || chunk.file_name.contains("..") || chunk.file_name.is_empty() {
            bail!("export {job_id}: the server sent a bad file name '{}'", chunk.file_name);
        }
        match &mut current {
            Some((name, data)) if *name == chunk.file_name => data.extend_from_slice(&chunk.data),
            _ => {
                if let Some((name, data)) = current.replace((chunk.file_name, chunk.data)) {
                    write(&name, &data)?;
                    written.push(name);
                }
            }
        }
    }
    if let Some((name, data)) = current {
        write(&name, &data)?;
        written.push(name);
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_export_folder_takes_only_the_same_job_of_the_same_server() {
        let dir = std::env::temp_dir().join(format!("irl-export-folder-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        assert!(check_export_folder(&dir, "job-000001", "127.0.0.1:1").is_ok(), "a folder that is not there yet");
        std::fs::create_dir_all(&dir).unwrap();
        std::fs::write(dir.join(EXPORT_MARKER), export_mark("job-000001", "127.0.0.1:1") + "\n").unwrap();
        assert!(check_export_folder(&dir, "job-000001", "http://127.0.0.1:1").is_ok(), "the same job again");
        let other = check_export_folder(&dir, "job-000001", "http://127.0.0.1:2").unwrap_err().to_string();
        assert!(other.contains("holds the export of job-000001 from http://127.0.0.1:1"), "{other}");
        // A folder exported before the mark: its summary names the job.
        std::fs::remove_file(dir.join(EXPORT_MARKER)).unwrap();
        std::fs::write(dir.join("summary.json"), br#"{"job_id": "job-000007"}"#).unwrap();
        assert!(check_export_folder(&dir, "job-000007", "x:1").is_ok());
        assert!(check_export_folder(&dir, "job-000001", "x:1").unwrap_err().to_string().contains("holds the export of job-000007"));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn onnx_of_an_export_without_a_policy_names_the_job() {
        let dir = std::env::temp_dir().join(format!("irl-onnx-none-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let error = write_policy_onnx(&dir, "job-000007").unwrap_err().to_string();
        assert!(error.contains("job-000007 has no policy"), "{error}");
        std::fs::write(dir.join("policy.safetensors"), b"not safetensors").unwrap();
        let error = format!("{:#}", write_policy_onnx(&dir, "job-000007").unwrap_err());
        assert!(error.contains("policy.safetensors") && error.contains("not a safetensors file"), "{error}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
