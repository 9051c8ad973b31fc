//! Talking to an irl-server: connecting (with its token and TLS), calls
//! whose failures say what usually causes them, submitting a job with its
//! uploads, and how a job ended.

use std::future::Future;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::{anyhow, bail};
use futures::StreamExt;
use irl_proto::v1 as pb;
use irl_proto::v1::job_service_client::JobServiceClient;
use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;

use crate::runfile::{JobUploads, RunFile};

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
    let hint = if broke(status) { " (the connection broke: if the server serves TLS, use an https:// address and --tls-ca)" } else { "" };
    format!("{:?}: {}{hint}", status.code(), status.message())
}

/// Whether the connection broke before an answer (what the transport says
/// depends on when the other end hung up).
fn broke(status: &tonic::Status) -> bool {
    const BROKE: [&str; 3] = ["h2 protocol error", "transport error", "operation was canceled"];
    let transport =
        matches!(status.code(), tonic::Code::Unknown | tonic::Code::Cancelled | tonic::Code::Internal | tonic::Code::Unavailable);
    transport && BROKE.iter().any(|m| status.message().contains(m))
}

/// A JobService client that sends the token on every call.
pub(crate) type Client = JobServiceClient<InterceptedService<Channel, irl_plumbing::auth::BearerToken>>;

pub(crate) async fn connect(remote: &Remote) -> anyhow::Result<Client> {
    let channel = channel(remote).await?;
    let token = irl_plumbing::auth::BearerToken::new(remote.token.as_deref()).map_err(|e| anyhow!("--token: {e}"))?;
    Ok(JobServiceClient::with_interceptor(channel, token)
        .max_decoding_message_size(irl_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(irl_proto::MAX_MESSAGE_BYTES))
}

/// A connection to the server (its TLS from --tls-ca); a server that is
/// not there says so in one line.
pub(crate) async fn channel(remote: &Remote) -> anyhow::Result<Channel> {
    let url = &remote.url;
    let tls = irl_plumbing::tls::ClientTls { ca: remote.tls_ca.clone(), ..Default::default() };
    let endpoint = tls.endpoint(url).map_err(|e| anyhow!("--server {url}: {e}"))?;
    match endpoint.connect_timeout(Duration::from_secs(5)).connect().await {
        Ok(channel) => Ok(channel),
        Err(e) => {
            let cause = irl_plumbing::root_cause(&e);
            let cause = cause.split(" (os error").next().unwrap_or_default();
            if cause == "Connection refused" {
                bail!("cannot reach irl-server at {url}: {cause}; is irl-server running there?");
            }
            if speaks_http1(url).await {
                bail!("{}", console_port(url));
            }
            bail!("cannot reach irl-server at {url}: {cause}")
        }
    }
}

/// What a client told to use the web console's port hears.
fn console_port(url: &str) -> String {
    format!(
        "{url} answers HTTP/1.1: this is the web console's port (HTTP, for a browser), not the gRPC one; give --server the address of irl-server --listen"
    )
}

/// The answer of a call to `remote`, or an error that begins with `what`
/// and says what the status means (with [`explain`]).
pub(crate) async fn answer<T>(
    remote: &Remote,
    what: &str,
    call: impl Future<Output = Result<tonic::Response<T>, tonic::Status>>,
) -> anyhow::Result<T> {
    match call.await {
        Ok(response) => Ok(response.into_inner()),
        Err(status) => Err(anyhow!("{what}: {}", explain(remote, &status).await)),
    }
}

/// [`describe`], except that a connection that broke before any answer is
/// looked into: an HTTP/1.1 server on that port is the web console's
/// (irl-server --http-listen), not the gRPC one.
pub(crate) async fn explain(remote: &Remote, status: &tonic::Status) -> String {
    if broke(status) && speaks_http1(&remote.url).await {
        return console_port(&remote.url);
    }
    describe(status)
}

/// Whether a plaintext (http://) server at `url` answers a plain HTTP/1.1
/// request as an HTTP/1 server does. (A gRPC server answers with an
/// HTTP/2 frame, a TLS one with a TLS record or nothing.)
pub(crate) async fn speaks_http1(url: &str) -> bool {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let Ok(uri) = irl_plumbing::tls::with_scheme(url).parse::<tonic::codegen::http::Uri>() else { return false };
    let (Some(host), Some("http")) = (uri.host(), uri.scheme_str()) else { return false };
    let address = format!("{host}:{}", uri.port_u16().unwrap_or(80));
    let probe = async {
        let mut stream = tokio::net::TcpStream::connect(&address).await.ok()?;
        let request = format!("GET / HTTP/1.1\r\nHost: {address}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await.ok()?;
        let mut head = [0u8; 7];
        stream.read_exact(&mut head).await.ok()?;
        Some(&head == b"HTTP/1.")
    };
    tokio::time::timeout(Duration::from_secs(3), probe).await.ok().flatten().unwrap_or(false)
}

/// Submits the job, uploading its demo file (model, reward) if it has one.
pub(crate) async fn submit(client: &mut Client, remote: &Remote, run_file: &RunFile) -> anyhow::Result<String> {
    submit_toml(client, remote, run_file.spec_toml.clone(), run_file.uploads()?).await
}

/// Submits a job with UploadJob (its uploads streamed in chunks after
/// their sizes, so that a server refuses one over its limit before it is
/// sent); a server older than UploadJob gets SubmitJob.
pub(crate) async fn submit_toml(client: &mut Client, remote: &Remote, spec_toml: String, uploads: JobUploads) -> anyhow::Result<String> {
    let uploads = std::sync::Arc::new(uploads);
    let answer = match client.upload_job(upload_messages(spec_toml.clone(), uploads.clone())).await {
        Err(s) if s.code() == tonic::Code::Unimplemented => {
            let JobUploads { demos, env_model, reward } = std::sync::Arc::try_unwrap(uploads).unwrap_or_else(|shared| (*shared).clone());
            client.submit_job(pb::SubmitJobRequest { spec_toml, demos, env_model, reward }).await
        }
        answer => answer,
    };
    match answer {
        Ok(response) => Ok(response.into_inner().job_id),
        Err(s) => {
            let hint =
                if s.message().contains("message length too large") { " (the server's limit: irl-server --max-message-mb)" } else { "" };
            bail!("job refused: {}{hint}", explain(remote, &s).await)
        }
    }
}

/// Bytes of an upload per UploadJob message: well under the smallest
/// message limit a server may have (irl-server --max-message-mb 1).
const UPLOAD_CHUNK: usize = 256 << 10;

/// UploadJob's messages: the job file and the sizes, then the demos', the
/// model's and the reward's bytes, a chunk at a time (each copied out only
/// when sent).
fn upload_messages(
    spec_toml: String,
    uploads: std::sync::Arc<JobUploads>,
) -> impl futures::Stream<Item = pb::UploadJobRequest> + Send + 'static {
    let [demos_bytes, env_model_bytes, reward_bytes] = uploads.parts().map(|part| part.len() as u64);
    let first = pb::UploadJobRequest { spec_toml, demos_bytes, env_model_bytes, reward_bytes, data: Vec::new() };
    let ranges: Vec<(usize, usize)> =
        (0..3).flat_map(|part| (0..uploads.parts()[part].len()).step_by(UPLOAD_CHUNK).map(move |start| (part, start))).collect();
    let chunks = futures::stream::iter(ranges).map(move |(part, start)| {
        let bytes = uploads.parts()[part];
        let data = bytes[start..bytes.len().min(start + UPLOAD_CHUNK)].to_vec();
        pb::UploadJobRequest { data, ..Default::default() }
    });
    futures::stream::once(async move { first }).chain(chunks)
}

/// Text from a server, with control characters (a newline that would forge
/// a row, an ANSI escape) shown as escapes.
pub(crate) fn printable(text: &str) -> String {
    text.chars().flat_map(|c| if c.is_control() { c.escape_default().collect::<Vec<_>>() } else { vec![c] }).collect()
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

#[cfg(test)]
mod tests {
    use super::*;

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
