//! Talking to an irl-server: connecting (with its token and TLS), submitting
//! a job with its uploads, exporting a job's artifacts, and how a job ended.

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, anyhow, bail};
use futures::StreamExt;
use irl_proto::v1 as pb;
use irl_proto::v1::job_service_client::JobServiceClient;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use crate::runfile::RunFile;

/// A server to talk to, and how.
#[derive(Clone, Debug)]
pub(crate) struct Remote {
    pub(crate) url: String,
    pub(crate) token: Option<String>,
    pub(crate) tls_ca: Option<PathBuf>,
}

impl Remote {
    /// A server of this process (the embedded mode): loopback, no token.
    pub(crate) fn embedded(url: &str) -> Self {
        Self { url: url.to_string(), token: None, tls_ca: None }
    }
}

/// A status as people read it: the code's name and the server's message
/// (`NotFound: job_id: no job 'job-000009'`).
/// A plaintext client talking to a TLS server sees only its connection
/// break (an HTTP/2 protocol error, or the call cancelled), so those say
/// what usually causes them.
pub(crate) fn describe(status: &tonic::Status) -> String {
    // What the transport says when the connection breaks before an
    // answer, depending on when the other end hung up.
    const BROKE: [&str; 3] = ["h2 protocol error", "transport error", "operation was canceled"];
    let transport =
        matches!(status.code(), tonic::Code::Unknown | tonic::Code::Cancelled | tonic::Code::Internal | tonic::Code::Unavailable);
    let broke = transport && BROKE.iter().any(|m| status.message().contains(m));
    let hint = if broke { " (the connection broke: if the server serves TLS, use an https:// address and --tls-ca)" } else { "" };
    format!("{:?}: {}{hint}", status.code(), status.message())
}

/// A JobService client that sends the token on every call.
pub(crate) type Client = JobServiceClient<InterceptedService<Channel, irl_plumbing::auth::BearerToken>>;

pub(crate) async fn connect(remote: &Remote) -> anyhow::Result<Client> {
    let (url, token) = (&remote.url, remote.token.as_deref());
    let tls = irl_plumbing::tls::ClientTls { ca: remote.tls_ca.clone(), ..Default::default() };
    let channel = tls
        .endpoint(url)
        .map_err(|e| anyhow!("--server {url}: {e}"))?
        .connect_timeout(Duration::from_secs(5))
        .connect()
        .await
        .map_err(|e| anyhow!("cannot reach irl-server at {url}: {}", irl_plumbing::root_cause(&e)))?;
    let token = irl_plumbing::auth::BearerToken::new(token).map_err(|e| anyhow!("--token: {e}"))?;
    Ok(JobServiceClient::with_interceptor(channel, token)
        .max_decoding_message_size(irl_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(irl_proto::MAX_MESSAGE_BYTES))
}

/// Submits the job, uploading its demo file if it has one.
pub(crate) async fn submit(client: &mut Client, run_file: &RunFile) -> anyhow::Result<String> {
    let (demos, env_model) = run_file.uploads()?;
    submit_toml(client, run_file.spec_toml.clone(), demos, env_model).await
}

pub(crate) async fn submit_toml(client: &mut Client, spec_toml: String, demos: Vec<u8>, env_model: Vec<u8>) -> anyhow::Result<String> {
    let response = client.submit_job(pb::SubmitJobRequest { spec_toml, demos, env_model }).await.map_err(|s| {
        let hint = if s.message().contains("message length too large") { " (the server's limit: irl-server --max-message-mb)" } else { "" };
        anyhow!("job refused: {}{hint}", describe(&s))
    })?;
    Ok(response.into_inner().job_id)
}

pub(crate) fn state_name(state: i32) -> &'static str {
    match pb::JobState::try_from(state).unwrap_or(pb::JobState::Unspecified) {
        pb::JobState::Unspecified => "unknown",
        pb::JobState::Queued => "queued",
        pb::JobState::Running => "running",
        pb::JobState::Succeeded => "succeeded",
        pb::JobState::Failed => "failed",
        pb::JobState::Cancelled => "cancelled",
    }
}

pub(crate) fn finish_message(info: &pb::JobInfo) -> anyhow::Result<()> {
    match pb::JobState::try_from(info.state) {
        Ok(pb::JobState::Succeeded) => Ok(()),
        Ok(pb::JobState::Failed) => bail!("job {} failed: {}", info.job_id, info.error),
        _ => bail!("job {} ended {}", info.job_id, state_name(info.state)),
    }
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
pub(crate) async fn export_marked(client: &mut Client, job_id: &str, server: &str, out: &Path) -> anyhow::Result<Vec<String>> {
    let files = export(client, job_id, out).await?;
    let mark = export_mark(job_id, server) + "\n";
    std::fs::write(out.join(EXPORT_MARKER), mark).with_context(|| format!("cannot write {}", out.display()))?;
    Ok(files)
}

/// Writes every artifact file of a finished job into `out`, each once it
/// has arrived whole (a file the server finds damaged is never written).
pub(crate) async fn export(client: &mut Client, job_id: &str, out: &Path) -> anyhow::Result<Vec<String>> {
    let mut stream = client
        .get_artifacts(pb::GetArtifactsRequest { job_id: job_id.to_string() })
        .await
        .map_err(|s| anyhow!("export {job_id}: {}", describe(&s)))?
        .into_inner();
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let write = |name: &str, data: &[u8]| {
        irl_core::write_atomically(&out.join(name), data).with_context(|| format!("cannot write {}", out.join(name).display()))
    };
    let mut written = Vec::new();
    let mut current: Option<(String, Vec<u8>)> = None;
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(|s| anyhow!("export {job_id}: {}", describe(&s)))?;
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
    fn a_broken_connection_says_what_usually_breaks_it_and_a_server_answer_does_not() {
        let hinted = |code, message: &str| describe(&tonic::Status::new(code, message)).contains("use an https:// address and --tls-ca");
        // The three ways a plaintext call to a TLS server has been seen to end.
        assert!(hinted(tonic::Code::Unknown, "transport error"));
        assert!(hinted(tonic::Code::Cancelled, "operation was canceled"));
        assert!(hinted(tonic::Code::Internal, "h2 protocol error: http2 error"));
        assert!(!hinted(tonic::Code::NotFound, "job_id: no job 'job-000009'"));
        assert_eq!(describe(&tonic::Status::not_found("job_id: no job 'job-000009'")), "NotFound: job_id: no job 'job-000009'");
    }
}
