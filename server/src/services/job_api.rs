//! JobService, the gRPC face of the job manager (the console calls the
//! same methods in-process).

use std::pin::Pin;
use std::sync::Arc;

use futures::{Stream, StreamExt};
use irl_proto::v1 as pb;
use tokio::sync::watch;
use tonic::{Request, Response, Status, Streaming};

use crate::export::Exports;
use crate::jobs::upload::Receiver;
use crate::jobs::{Job, JobManager, Staged, SubmitError, Uploads};
use crate::record::{JobRecord, JobState};

/// The gRPC face of the job manager.
#[derive(Clone)]
pub(crate) struct JobApi {
    pub(crate) jobs: Arc<JobManager>,
    pub(crate) exports: Exports,
    pub(crate) figures: Arc<crate::figures::Figures>,
    pub(crate) pilots: Arc<crate::pilot::Sessions>,
}

/// A receiver of `declared` bytes of `field`, none for none.
async fn receiver(dir: &std::path::Path, field: &'static str, declared: u64) -> Result<Option<Receiver>, SubmitError> {
    if declared == 0 {
        return Ok(None);
    }
    Ok(Some(Receiver::create(dir, field, declared).await?))
}

impl JobApi {
    /// Submits a job whose uploads are in their files (SubmitJob,
    /// UploadJob, the console's form): parsing them and writing the job
    /// directory is blocking work.
    pub(crate) async fn submit_uploads(&self, spec_toml: String, uploads: Uploads) -> Result<String, Status> {
        let jobs = self.jobs.clone();
        let submitted = tokio::task::spawn_blocking(move || jobs.submit(&spec_toml, uploads))
            .await
            .map_err(|e| Status::internal(format!("submit: {e}")))?;
        Ok(submitted?)
    }

    fn job(&self, id: &str) -> Result<Arc<Job>, Status> {
        if id.is_empty() {
            return Err(Status::invalid_argument("job_id: must not be empty"));
        }
        self.jobs.get(id).ok_or_else(|| Status::not_found(format!("job_id: no job '{id}'")))
    }
}

type InfoStream = Pin<Box<dyn Stream<Item = Result<pb::JobInfo, Status>> + Send>>;

/// How often a watch looks at what its job waits for (that changes with the
/// workers, not with the job's progress).
const WAITING_CHECK: std::time::Duration = std::time::Duration::from_secs(1);

/// A job's current state, then every change, up to and including its first
/// final state; it ends early when the server shuts down (so that no
/// watcher holds the shutdown open).
fn watch_stream(jobs: Arc<JobManager>, job: Arc<Job>) -> InfoStream {
    struct Watching {
        rx: watch::Receiver<JobRecord>,
        sent: Option<pb::JobInfo>,
        ended: bool,
    }
    let closing = jobs.closing();
    let start = Watching { rx: job.subscribe(), sent: None, ended: false };
    let stream = futures::stream::unfold(start, move |mut w| {
        let jobs = jobs.clone();
        async move {
            if w.ended {
                return None;
            }
            loop {
                let info = jobs.wire(&w.rx.borrow_and_update().clone());
                if w.sent.as_ref() != Some(&info) {
                    w.ended = JobState::from_wire(info.state).is_some_and(JobState::is_final);
                    w.sent = Some(info.clone());
                    return Some((Ok(info), w));
                }
                tokio::select! {
                    changed = w.rx.changed() => if changed.is_err() { return None },
                    _ = tokio::time::sleep(WAITING_CHECK) => {}
                }
            }
        }
    });
    stream.take_until(closing.cancelled_owned()).boxed()
}

#[tonic::async_trait]
impl pb::job_service_server::JobService for JobApi {
    async fn submit_job(&self, request: Request<pb::SubmitJobRequest>) -> Result<Response<pb::SubmitJobResponse>, Status> {
        let pb::SubmitJobRequest { spec_toml, demos, env_model, reward } = request.into_inner();
        let jobs = self.jobs.clone();
        // The uploads go to files, and their bytes out of memory, before
        // the demos are parsed (from the file), as UploadJob's do.
        let uploads = tokio::task::spawn_blocking(move || -> Result<Uploads, SubmitError> {
            jobs.check_upload((demos.len() + env_model.len() + reward.len()) as u64)?;
            let dir = jobs.uploads_dir();
            let stage = |bytes: Vec<u8>| (!bytes.is_empty()).then(|| Staged::write(&dir, &bytes)).transpose();
            Ok(Uploads { demos: stage(demos)?, model: stage(env_model)?, reward: stage(reward)? })
        })
        .await
        .map_err(|e| Status::internal(format!("submit: {e}")))??;
        Ok(Response::new(pb::SubmitJobResponse { job_id: self.submit_uploads(spec_toml, uploads).await? }))
    }

    async fn upload_job(&self, request: Request<Streaming<pb::UploadJobRequest>>) -> Result<Response<pb::SubmitJobResponse>, Status> {
        let mut stream = request.into_inner();
        let first = stream.message().await?.ok_or_else(|| {
            Status::invalid_argument(
                "UploadJob: the stream ended before its first message (spec_toml, demos_bytes, env_model_bytes, reward_bytes)",
            )
        })?;
        // Refused from the declared sizes: an upload over the limit is never read.
        self.jobs.check_upload(first.demos_bytes.saturating_add(first.env_model_bytes).saturating_add(first.reward_bytes))?;
        let dir = self.jobs.uploads_dir();
        let mut demos = receiver(&dir, "demos_bytes", first.demos_bytes).await?;
        let mut model = receiver(&dir, "env_model_bytes", first.env_model_bytes).await?;
        let mut reward = receiver(&dir, "reward_bytes", first.reward_bytes).await?;
        let mut chunk = first.data;
        loop {
            let mut rest = &chunk[..];
            for r in [&mut demos, &mut model, &mut reward].into_iter().flatten() {
                let n = rest.len().min(usize::try_from(r.remaining()).unwrap_or(usize::MAX));
                r.write(&rest[..n]).await?;
                rest = &rest[n..];
            }
            if !rest.is_empty() {
                return Err(Status::invalid_argument(format!(
                    "data: more bytes were sent than demos_bytes + env_model_bytes + reward_bytes ({} + {} + {}) declared",
                    first.demos_bytes, first.env_model_bytes, first.reward_bytes
                )));
            }
            match stream.message().await? {
                Some(next) => chunk = next.data,
                None => break,
            }
        }
        let finish = |r: Option<Receiver>| async move {
            Ok::<_, SubmitError>(match r {
                Some(r) => Some(r.finish().await?),
                None => None,
            })
        };
        let uploads = Uploads { demos: finish(demos).await?, model: finish(model).await?, reward: finish(reward).await? };
        Ok(Response::new(pb::SubmitJobResponse { job_id: self.submit_uploads(first.spec_toml, uploads).await? }))
    }

    async fn get_job(&self, request: Request<pb::GetJobRequest>) -> Result<Response<pb::JobInfo>, Status> {
        Ok(Response::new(self.jobs.wire(&self.job(&request.into_inner().job_id)?.info())))
    }

    async fn list_jobs(&self, _request: Request<pb::ListJobsRequest>) -> Result<Response<pb::ListJobsResponse>, Status> {
        Ok(Response::new(pb::ListJobsResponse { jobs: self.jobs.list().iter().map(|r| self.jobs.wire(r)).collect() }))
    }

    type WatchJobStream = InfoStream;

    async fn watch_job(&self, request: Request<pb::WatchJobRequest>) -> Result<Response<Self::WatchJobStream>, Status> {
        let job = self.job(&request.into_inner().job_id)?;
        Ok(Response::new(watch_stream(self.jobs.clone(), job)))
    }

    async fn cancel_job(&self, request: Request<pb::CancelJobRequest>) -> Result<Response<pb::JobInfo>, Status> {
        let job = self.job(&request.into_inner().job_id)?;
        self.jobs.cancel(&job).map_err(|e| Status::internal(format!("cannot record the cancel: {e}")))?;
        Ok(Response::new(self.jobs.wire(&job.info())))
    }

    type GetArtifactsStream = crate::export::ChunkStream;

    async fn get_artifacts(&self, request: Request<pb::GetArtifactsRequest>) -> Result<Response<Self::GetArtifactsStream>, Status> {
        let job = self.job(&request.into_inner().job_id)?;
        if !job.info().state.is_final() {
            return Err(Status::failed_precondition(format!("job_id: job '{}' has not finished yet", job.id)));
        }
        let files = self.jobs.artifacts(&job).map_err(|e| Status::internal(e.to_string()))?;
        Ok(Response::new(self.exports.stream(job.dir.clone(), files)?))
    }

    async fn get_metrics(&self, request: Request<pb::GetMetricsRequest>) -> Result<Response<pb::GetMetricsResponse>, Status> {
        let request = request.into_inner();
        let dir = self.job(&request.job_id)?.dir.clone();
        let read = tokio::task::spawn_blocking(move || crate::figures::metrics_since(&dir, request.offset));
        Ok(Response::new(read.await.map_err(|e| Status::internal(format!("GetMetrics: {e}")))??))
    }

    async fn render_plot(&self, request: Request<pb::RenderPlotRequest>) -> Result<Response<pb::RenderPlotResponse>, Status> {
        let request = request.into_inner();
        let job = self.job(&request.job_id)?;
        let record = job.info();
        let p = record.progress;
        let live = irl_plot::Live {
            state: serde_json::to_value(record.state).ok().and_then(|v| v.as_str().map(String::from)).unwrap_or_default(),
            expert_return: p.has_normalized_return.then_some(p.expert_return),
            random_return: p.has_eval.then_some(p.random_return),
        };
        let png = self.figures.render(job.dir.clone(), live, request).await?;
        Ok(Response::new(pb::RenderPlotResponse { png: png.to_vec() }))
    }

    type PilotStream = crate::pilot::FrameStream;

    async fn pilot(&self, request: Request<Streaming<pb::PilotInput>>) -> Result<Response<Self::PilotStream>, Status> {
        Ok(Response::new(crate::pilot::open_stream(self.jobs.clone(), &self.pilots, request.into_inner()).await?))
    }

    async fn list_workers(&self, _request: Request<pb::ListWorkersRequest>) -> Result<Response<pb::ListWorkersResponse>, Status> {
        Ok(Response::new(pb::ListWorkersResponse { workers: self.jobs.hub().workers() }))
    }
}
