//! The console's JSON, PNG and event-stream calls: each one a JobService
//! method, called in-process, with its answer as JSON.

use std::collections::HashMap;
use std::convert::Infallible;
use std::time::Duration;

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::{StatusCode, header};
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Redirect, Response};
use base64::Engine;
use futures::{Stream, StreamExt};
use irl_proto::v1 as pb;
use irl_proto::v1::job_service_server::JobService;
use serde_json::{Value, json};
use tonic::{Code, Request};

use super::{Console, TOKEN_COOKIE};
use crate::auth::Role;

/// How often the jobs-and-workers stream looks for changes.
const EVENTS_EVERY: Duration = Duration::from_secs(1);

/// `{"error": message}` with `status`.
pub(super) fn error(status: StatusCode, message: &str) -> Response {
    (status, Json(json!({ "error": message }))).into_response()
}

/// A JobService error as the HTTP status that means the same.
pub(super) fn failed(status: tonic::Status) -> Response {
    let code = match status.code() {
        Code::InvalidArgument => StatusCode::BAD_REQUEST,
        Code::NotFound => StatusCode::NOT_FOUND,
        Code::FailedPrecondition => StatusCode::CONFLICT,
        Code::ResourceExhausted => StatusCode::TOO_MANY_REQUESTS,
        Code::Unauthenticated => StatusCode::UNAUTHORIZED,
        Code::PermissionDenied => StatusCode::FORBIDDEN,
        _ => StatusCode::INTERNAL_SERVER_ERROR,
    };
    error(code, status.message())
}

type Answer = Result<Response, Response>;

/// A job as the console's JSON has it.
pub(super) fn job_json(info: &pb::JobInfo) -> Value {
    let p = info.progress.unwrap_or_default();
    let state = pb::JobState::try_from(info.state).unwrap_or(pb::JobState::Unspecified);
    let state = state.as_str_name().trim_start_matches("JOB_STATE_").to_ascii_lowercase();
    json!({
        "job_id": info.job_id, "name": info.name, "algo": info.algo, "env_id": info.env_id, "state": state,
        "error": info.error, "waiting_for": info.waiting_for, "workers": info.workers,
        "created_unix_ms": info.created_unix_ms,
        "progress": {
            "iteration": p.iteration, "max_iterations": p.max_iterations,
            "env_steps": p.env_steps, "max_env_steps": p.max_env_steps,
            "eval_return_mean": p.has_eval.then_some(p.eval_return_mean),
            "eval_return_std": p.has_eval.then_some(p.eval_return_std),
            "normalized_return": (p.has_eval && p.has_normalized_return).then_some(p.normalized_return),
            "expert_return": p.has_normalized_return.then_some(p.expert_return),
            "random_return": p.has_eval.then_some(p.random_return),
            "reward_loss": p.reward_loss, "reward_accuracy": p.reward_accuracy,
            "policy_loss": p.policy_loss, "entropy": p.entropy,
            "wall_seconds": p.wall_seconds, "train_seconds": p.train_seconds,
            "target_reached_env_steps": (p.target_reached_env_steps > 0).then_some(p.target_reached_env_steps),
            "intervention_steps": p.intervention_steps,
        },
    })
}

pub(super) fn worker_json(w: &pb::WorkerStatus) -> Value {
    json!({
        "worker_id": w.worker_id, "name": w.name, "version": w.version, "slots": w.slots, "busy_slots": w.busy_slots,
        "env_ids": w.env_ids, "tasks_done": w.tasks_done,
        "connected_unix_ms": w.connected_unix_ms, "last_seen_unix_ms": w.last_seen_unix_ms,
    })
}

pub(super) async fn list_jobs(console: &Console) -> Result<Vec<pb::JobInfo>, tonic::Status> {
    Ok(console.api.list_jobs(Request::new(pb::ListJobsRequest {})).await?.into_inner().jobs)
}

pub(super) async fn get_job(console: &Console, job_id: &str) -> Result<pb::JobInfo, tonic::Status> {
    Ok(console.api.get_job(Request::new(pb::GetJobRequest { job_id: job_id.into() })).await?.into_inner())
}

pub(super) async fn list_workers(console: &Console) -> Result<Vec<pb::WorkerStatus>, tonic::Status> {
    Ok(console.api.list_workers(Request::new(pb::ListWorkersRequest {})).await?.into_inner().workers)
}

pub(super) async fn jobs(State(console): State<Console>) -> Answer {
    let jobs = list_jobs(&console).await.map_err(failed)?;
    Ok(Json(jobs.iter().map(job_json).collect::<Vec<_>>()).into_response())
}

pub(super) async fn job(State(console): State<Console>, Path(id): Path<String>) -> Answer {
    Ok(Json(job_json(&get_job(&console, &id).await.map_err(failed)?)).into_response())
}

pub(super) async fn workers(State(console): State<Console>) -> Answer {
    let workers = list_workers(&console).await.map_err(failed)?;
    Ok(Json(workers.iter().map(worker_json).collect::<Vec<_>>()).into_response())
}

#[derive(serde::Deserialize)]
pub(super) struct Submission<'a> {
    spec_toml: String,
    /// The demo file, base64 (standard alphabet); absent or empty: none.
    /// Borrowed from the request's body, not copied.
    #[serde(default, borrow)]
    demos_base64: std::borrow::Cow<'a, str>,
}

/// `POST /api/jobs?spec_bytes=N` with an `application/octet-stream` body:
/// the job file's N bytes, then the demo file's.
#[derive(serde::Deserialize)]
pub(super) struct Streamed {
    spec_bytes: Option<usize>,
}

/// A job file is at most this long (a larger one is surely not one).
const MAX_SPEC_BYTES: usize = 1 << 20;

/// Submits a job file and its demos. The page sends them as one stream
/// (`application/octet-stream`, `?spec_bytes=N`: the job file, then the
/// demo file), which is refused from its `content-length` if over the
/// upload limit and written to disk as it comes (docs/DEMOS.md, "What demos
/// cost in memory"); JSON with the demos in base64 (`spec_toml`,
/// `demos_base64`) is taken too, its body held whole while it is decoded.
pub(super) async fn submit(State(console): State<Console>, Query(q): Query<Streamed>, request: axum::extract::Request) -> Answer {
    let octets = request.headers().get(header::CONTENT_TYPE).is_some_and(|t| t.as_bytes().starts_with(b"application/octet-stream"));
    let (spec_toml, demos) = match (octets, q.spec_bytes) {
        (true, Some(spec_bytes)) => receive_stream(&console, spec_bytes, request).await?,
        (true, None) => {
            return Err(error(
                StatusCode::BAD_REQUEST,
                "spec_bytes: required with an application/octet-stream body (the job file's length in bytes)",
            ));
        }
        (false, _) => receive_json(&console, request).await?,
    };
    // The service would call `[expert]` an unknown field; say what it is for.
    if let Some(e) = irl_jobfile::client_tables::client_only_table(&spec_toml) {
        return Err(error(StatusCode::BAD_REQUEST, &e.to_string()));
    }
    let uploads = crate::jobs::Uploads { demos, model: None, reward: None };
    let job_id = console.api.submit_uploads(spec_toml, uploads).await.map_err(failed)?;
    Ok((StatusCode::CREATED, Json(json!({ "job_id": job_id }))).into_response())
}

/// An over-limit upload as the console answers it (413, naming the limit).
fn over_limit(e: crate::jobs::SubmitError) -> Response {
    error(StatusCode::PAYLOAD_TOO_LARGE, &e.to_string())
}

/// The job file and the demos of a streamed submission: the size checked
/// from `content-length` before anything is read, the demos written to a
/// file chunk by chunk.
async fn receive_stream(
    console: &Console,
    spec_bytes: usize,
    request: axum::extract::Request,
) -> Result<(String, Option<crate::jobs::Staged>), Response> {
    let bad = |m: &str| error(StatusCode::BAD_REQUEST, m);
    if spec_bytes > MAX_SPEC_BYTES {
        return Err(bad(&format!("spec_bytes: {spec_bytes} is over the {MAX_SPEC_BYTES} bytes a job file may have")));
    }
    let length = request.headers().get(header::CONTENT_LENGTH).and_then(|v| v.to_str().ok()?.parse::<u64>().ok());
    let Some(length) = length else {
        return Err(error(StatusCode::LENGTH_REQUIRED, "content-length: required (an upload's size is checked before it is read)"));
    };
    let demos_bytes = length
        .checked_sub(spec_bytes as u64)
        .ok_or_else(|| bad(&format!("spec_bytes: {spec_bytes} is more than the body's {length} bytes")))?;
    let jobs = &console.api.jobs;
    jobs.check_upload(demos_bytes).map_err(over_limit)?;
    let mut demos = match demos_bytes {
        0 => None,
        n => Some(crate::jobs::upload::Receiver::create(&jobs.uploads_dir(), "demos", n).await.map_err(|e| failed(e.into()))?),
    };
    let mut spec = Vec::with_capacity(spec_bytes);
    let mut body = request.into_body().into_data_stream();
    while let Some(chunk) = body.next().await {
        let chunk = chunk.map_err(|e| bad(&format!("the upload broke off: {e}")))?;
        let n = (spec_bytes - spec.len()).min(chunk.len());
        spec.extend_from_slice(&chunk[..n]);
        if let Some(d) = demos.as_mut() {
            d.write(&chunk[n..]).await.map_err(|e| failed(e.into()))?;
        }
    }
    let demos = match demos {
        Some(d) => Some(d.finish().await.map_err(|e| failed(e.into()))?),
        None => None,
    };
    let spec = String::from_utf8(spec).map_err(|e| bad(&format!("spec_bytes: the job file is not UTF-8: {e}")))?;
    Ok((spec, demos))
}

/// Base64 characters decoded at a time (a multiple of 4: whole groups).
const BASE64_CHUNK: usize = 4 << 20;

/// The job file and the demos of a JSON submission: the body is read (up to
/// the limit), and its demos decoded into a file straight from it a few MB
/// at a time; then the body goes, before the server parses the demos.
async fn receive_json(console: &Console, request: axum::extract::Request) -> Result<(String, Option<crate::jobs::Staged>), Response> {
    let limit = console.max_upload_bytes / 3 * 4 + (1 << 20);
    let body = axum::body::to_bytes(request.into_body(), limit).await.map_err(|e| {
        error(
            StatusCode::PAYLOAD_TOO_LARGE,
            &format!(
                "the submission is over this console's limit of {:.1} MB (base64 of irl-server --max-upload-mb, plus 1 MB): {e}",
                limit as f64 / (1 << 20) as f64
            ),
        )
    })?;
    let s: Submission<'_> = serde_json::from_slice(&body).map_err(|e| error(StatusCode::BAD_REQUEST, &format!("not a submission: {e}")))?;
    let text = s.demos_base64.trim().as_bytes();
    // The decoded size of canonical (padded) base64; other text is refused
    // by the decoder, at its last group at the latest.
    let padding = text.iter().rev().take(2).filter(|&&c| c == b'=').count();
    let decoded = (text.len() as u64 / 4 * 3).saturating_sub(padding as u64);
    let jobs = &console.api.jobs;
    jobs.check_upload(decoded).map_err(over_limit)?;
    let demos = if text.is_empty() {
        None
    } else {
        let mut r =
            crate::jobs::upload::Receiver::create(&jobs.uploads_dir(), "demos_base64", decoded).await.map_err(|e| failed(e.into()))?;
        for part in text.chunks(BASE64_CHUNK) {
            let bytes = base64::engine::general_purpose::STANDARD
                .decode(part)
                .map_err(|e| error(StatusCode::BAD_REQUEST, &format!("demos_base64: not base64: {e}")))?;
            r.write(&bytes).await.map_err(|e| failed(e.into()))?;
        }
        Some(r.finish().await.map_err(|e| failed(e.into()))?)
    };
    Ok((s.spec_toml, demos))
}

/// Cancels a job; one that had already ended is left as it is, and the
/// answer says so (`message`), as `irl cancel` does.
pub(super) async fn cancel(State(console): State<Console>, Path(id): Path<String>) -> Answer {
    let before = get_job(&console, &id).await.map_err(failed)?;
    let info = console.api.cancel_job(Request::new(pb::CancelJobRequest { job_id: id })).await.map_err(failed)?.into_inner();
    let mut answer = job_json(&info);
    if is_final(&before) {
        answer["message"] =
            json!(format!("job {} had already ended ({}); nothing to cancel", info.job_id, answer["state"].as_str().unwrap_or("ended")));
    }
    Ok(Json(answer).into_response())
}

pub(super) fn is_final(info: &pb::JobInfo) -> bool {
    matches!(pb::JobState::try_from(info.state), Ok(pb::JobState::Succeeded | pb::JobState::Failed | pb::JobState::Cancelled))
}

#[derive(serde::Deserialize)]
pub(super) struct Offset {
    #[serde(default)]
    offset: u64,
}

pub(super) async fn metrics(State(console): State<Console>, Path(id): Path<String>, Query(q): Query<Offset>) -> Answer {
    let request = pb::GetMetricsRequest { job_id: id, offset: q.offset };
    let m = console.api.get_metrics(Request::new(request)).await.map_err(failed)?.into_inner();
    Ok(Json(json!({ "csv": m.csv, "next_offset": m.next_offset, "from_start": m.from_start })).into_response())
}

#[derive(serde::Deserialize)]
pub(super) struct Axes {
    #[serde(default)]
    x: String,
    #[serde(default)]
    y: String,
    /// Fixed values, comma-separated ("s2=0.5,a0=1").
    #[serde(default)]
    fix: String,
}

pub(super) async fn plot(State(console): State<Console>, Path((id, kind)): Path<(String, String)>, Query(axes): Query<Axes>) -> Answer {
    let kind = match kind.as_str() {
        "curves.png" => pb::PlotKind::Curves,
        "reward.png" => pb::PlotKind::Reward,
        other => return Err(error(StatusCode::NOT_FOUND, &format!("no figure '{other}': curves.png or reward.png"))),
    };
    let fix = axes.fix.split(',').map(str::trim).filter(|f| !f.is_empty()).map(String::from).collect();
    let request = pb::RenderPlotRequest { job_id: id, kind: kind as i32, x: axes.x, y: axes.y, fix };
    let png = console.api.render_plot(Request::new(request)).await.map_err(failed)?.into_inner().png;
    Ok(([(header::CONTENT_TYPE, "image/png"), (header::CACHE_CONTROL, "no-store")], png).into_response())
}

/// GetArtifacts's chunks of the job's artifacts, one at a time.
async fn artifact_chunks(console: &Console, job_id: String) -> Result<crate::export::ChunkStream, Response> {
    Ok(console.api.get_artifacts(Request::new(pb::GetArtifactsRequest { job_id })).await.map_err(failed)?.into_inner())
}

pub(super) async fn artifacts(State(console): State<Console>, Path(id): Path<String>) -> Answer {
    let mut sizes: Vec<(String, u64)> = Vec::new();
    let mut stream = artifact_chunks(&console, id).await?;
    while let Some(chunk) = stream.next().await {
        let chunk = chunk.map_err(failed)?;
        match sizes.last_mut() {
            Some((name, size)) if *name == chunk.file_name => *size += chunk.data.len() as u64,
            _ => sizes.push((chunk.file_name, chunk.data.len() as u64)),
        }
    }
    Ok(Json(sizes.iter().map(|(name, bytes)| json!({ "name": name, "bytes": bytes })).collect::<Vec<_>>()).into_response())
}

/// One artifact, streamed chunk by chunk as GetArtifacts reads it (a
/// download holds one chunk in memory, not the file). A file whose bytes
/// turn out not to match their recorded digest ends the download broken
/// rather than complete.
pub(super) async fn artifact(State(console): State<Console>, Path((id, file)): Path<(String, String)>) -> Answer {
    let mut stream = artifact_chunks(&console, id.clone()).await?;
    let first = loop {
        match stream.next().await {
            Some(chunk) => {
                let chunk = chunk.map_err(failed)?;
                if chunk.file_name == file {
                    break chunk;
                }
            }
            None => return Err(error(StatusCode::NOT_FOUND, &format!("job '{id}' has no artifact '{file}'"))),
        }
    };
    // Its chunks come one after the other; its errors name it.
    let name = file.clone();
    let ours = move |chunk: &Result<pb::ArtifactChunk, tonic::Status>| match chunk {
        Ok(chunk) => chunk.file_name == name,
        Err(status) => status.message().starts_with(&format!("{name}: ")),
    };
    let rest = stream.take_while(move |chunk| std::future::ready(ours(chunk)));
    let bytes = futures::stream::once(std::future::ready(Ok(first)))
        .chain(rest)
        .map(|chunk| chunk.map(|c| axum::body::Bytes::from(c.data)).map_err(|status| std::io::Error::other(status.message().to_string())));
    let disposition = format!("attachment; filename=\"{}-{}\"", id, file.replace('"', ""));
    let headers = [(header::CONTENT_TYPE, "application/octet-stream".to_string()), (header::CONTENT_DISPOSITION, disposition)];
    Ok((headers, axum::body::Body::from_stream(bytes)).into_response())
}

/// A slot for one more live stream, or 429.
fn stream_slot(console: &Console) -> Result<tokio::sync::OwnedSemaphorePermit, Response> {
    console
        .streams
        .clone()
        .try_acquire_owned()
        .map_err(|_| error(StatusCode::TOO_MANY_REQUESTS, &format!("{} live streams are open: close a console tab", super::MAX_STREAMS)))
}

pub(super) type Events = Sse<axum::response::sse::KeepAliveStream<std::pin::Pin<Box<dyn Stream<Item = Result<Event, Infallible>> + Send>>>>;

/// One job's changes as `job` events (WatchJob's stream), until it ends.
pub(super) async fn job_events(State(console): State<Console>, Path(id): Path<String>) -> Result<Events, Response> {
    let slot = stream_slot(&console)?;
    let watch = console.api.watch_job(Request::new(pb::WatchJobRequest { job_id: id })).await.map_err(failed)?.into_inner();
    let events = watch
        .take_while(|info| std::future::ready(info.is_ok()))
        .filter_map(|info| std::future::ready(info.ok()))
        .map(move |info| {
            let _held = &slot;
            Ok(Event::default().event("job").data(job_json(&info).to_string()))
        })
        .take_until(console.closing.clone().cancelled_owned());
    Ok(Sse::new(events.boxed()).keep_alive(KeepAlive::default()))
}

/// Every job and worker as one `jobs` event, again each time either changes.
pub(super) async fn events(State(console): State<Console>) -> Result<Events, Response> {
    let slot = stream_slot(&console)?;
    let closing = console.closing.clone();
    let start = (console, None::<String>, slot);
    let events = futures::stream::unfold(start, |(console, sent, slot)| async move {
        loop {
            let (jobs, workers) = match (list_jobs(&console).await, list_workers(&console).await) {
                (Ok(j), Ok(w)) => (j, w),
                _ => return None,
            };
            let now = json!({
                "jobs": jobs.iter().map(job_json).collect::<Vec<_>>(),
                "workers": workers.iter().map(worker_json).collect::<Vec<_>>(),
            })
            .to_string();
            if sent.as_deref() != Some(now.as_str()) {
                let event = Event::default().event("jobs").data(now.clone());
                return Some((Ok(event), (console, Some(now), slot)));
            }
            tokio::time::sleep(EVENTS_EVERY).await;
        }
    });
    Ok(Sse::new(events.take_until(closing.cancelled_owned()).boxed()).keep_alive(KeepAlive::default()))
}

/// Where the sign-in form may send the browser next: a plain path of this
/// site only. Not "//host" nor "/\\host" (which browsers take for another
/// site), and nothing but printable ASCII: browsers drop tabs and newlines
/// from a URL, so "/\t/host" would become "//host".
pub(super) fn same_site(next: &str) -> String {
    let printable = next.bytes().all(|b| b.is_ascii_graphic());
    let ours = printable && next.starts_with('/') && !next.starts_with("//") && !next.contains('\\');
    if ours { next.to_string() } else { "/".to_string() }
}

/// The login form's post: the token as a cookie, then the page it came from.
pub(super) async fn login(State(console): State<Console>, axum::Form(form): axum::Form<HashMap<String, String>>) -> Response {
    let token = form.get("token").map(|t| t.trim().to_string()).unwrap_or_default();
    let next = same_site(form.get("next").map(String::as_str).unwrap_or_default());
    if let Err(status) = console.tokens.check_token(Some(&token), Role::Client) {
        return super::pages::login_failed(status.message(), &next);
    }
    let secure = if console.secure_cookie { "; Secure" } else { "" };
    let cookie = format!("{TOKEN_COOKIE}={token}; HttpOnly; SameSite=Strict; Path=/{secure}");
    ([(header::SET_COOKIE, cookie)], Redirect::to(&next)).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sign_in_sends_the_browser_on_to_paths_of_this_site_only() {
        assert_eq!(same_site("/jobs/job-000001"), "/jobs/job-000001");
        for elsewhere in [
            "//evil.example/x",
            "/\\evil.example",
            "https://evil.example/",
            "jobs",
            "",
            "/\t/evil.example:8080/x",
            "/\n/evil.example",
            "/\r/evil.example",
            "/\u{0}/evil.example",
            "/ /evil.example",
            "/\u{7f}/evil.example",
            "/\u{2028}/evil.example",
        ] {
            assert_eq!(same_site(elsewhere), "/", "{elsewhere}");
        }
    }
}
