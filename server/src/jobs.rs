//! The job manager: submission and validation, one training thread per
//! job, progress fan-out to watchers, cancellation, and the artifact
//! directory of every job (`<data-dir>/jobs/<id>/`). Its gRPC face,
//! JobService, is `services::job_api`.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use dashmap::DashMap;
use irl_core::demos::Demos;
use irl_core::device::DeviceChoice;
use irl_core::dynamics::DynamicsModel;
use irl_jobfile::{AlgoKind, JobKind, JobSpec, SpecError};
use irl_proto::v1 as pb;
use tokio::sync::watch;
use tokio_util::sync::CancellationToken;
use tonic::Status;
use tracing::{error, info};

use self::hub_rollouts::HubRollouts;
use crate::export::Artifact;
use crate::hub::Hub;
use crate::interventions::Interventions;
use crate::record::{JobProgress, JobRecord, JobState};
use crate::store::{Store, StoreError};
use crate::training::{self, JobContext, TrainError};

mod hub_rollouts;
pub(crate) mod upload;

pub(crate) use self::upload::Staged;

pub(crate) struct Job {
    pub(crate) id: String,
    pub(crate) dir: PathBuf,
    info: watch::Sender<JobRecord>,
    cancel: CancellationToken,
    /// A client cancelled it (as opposed to the server shutting down): the
    /// store says so at once, so a server that crashes before the job has
    /// stopped does not resume it.
    cancel_requested: AtomicBool,
    /// What people flew of it (Pilot), for the jobs that learn from it.
    interventions: std::sync::OnceLock<Arc<Interventions>>,
}

impl Job {
    fn new(id: String, dir: PathBuf, record: JobRecord, cancel: CancellationToken) -> Self {
        let (info, cancel_requested) = (watch::Sender::new(record), AtomicBool::new(false));
        Self { id, dir, info, cancel, cancel_requested, interventions: std::sync::OnceLock::new() }
    }

    /// Its interventions, if it is a job that learns from them.
    pub(crate) fn interventions(&self) -> Option<Arc<Interventions>> {
        self.interventions.get().cloned()
    }

    pub(crate) fn info(&self) -> JobRecord {
        self.info.borrow().clone()
    }

    /// Its info now, and every change from here on.
    pub(crate) fn subscribe(&self) -> watch::Receiver<JobRecord> {
        self.info.subscribe()
    }

    /// What the store keeps of it: its info, cancelled once a client has
    /// cancelled it, whatever its training thread has got to.
    fn stored(&self) -> JobRecord {
        let mut record = self.info();
        if self.cancel_requested.load(Ordering::SeqCst) && !record.state.is_final() {
            record.state = JobState::Cancelled;
        }
        record
    }
}

/// What the server refuses to take on, each refusal naming its limit.
#[derive(Clone, Debug)]
pub struct Limits {
    /// Demo file (or logs) plus model uploaded with one job.
    pub max_upload_bytes: usize,
    /// Jobs queued or running at once.
    pub max_jobs: usize,
    /// A job's `train.max_env_steps` at most.
    pub max_job_env_steps: u64,
    /// A job is stopped (failed) after this long.
    pub max_job_wall: Option<std::time::Duration>,
    /// The largest gRPC message this server takes (irl-server
    /// --max-message-mb): a job whose episodes make larger trajectory
    /// messages is refused at submission, not when its workers send them.
    pub max_message_bytes: usize,
    /// Connections open at once (clients, workers, probes); lowered to
    /// what the file-descriptor limit leaves room for.
    pub max_connections: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_upload_bytes: 128 << 20,
            max_jobs: 16,
            max_job_env_steps: 1_000_000_000,
            max_job_wall: None,
            max_message_bytes: irl_proto::MAX_MESSAGE_BYTES,
            max_connections: 4096,
        }
    }
}

/// Why a job was not taken: its spec (the client's mistake), a limit of
/// this server, or the server's own failure (its disk, its threads).
#[derive(Debug, thiserror::Error)]
pub(crate) enum SubmitError {
    #[error("{0}")]
    Spec(#[from] SpecError),
    #[error("{0}")]
    Limit(String),
    /// An upload that is not what its sender declared.
    #[error("{0}")]
    Upload(String),
    #[error("the server cannot write {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    #[error("the server's {0}")]
    Store(#[from] StoreError),
    #[error("the server cannot start the training thread: {0}")]
    Thread(std::io::Error),
}

impl From<SubmitError> for Status {
    fn from(e: SubmitError) -> Self {
        match &e {
            SubmitError::Spec(_) | SubmitError::Upload(_) => Status::invalid_argument(e.to_string()),
            SubmitError::Limit(_) => Status::resource_exhausted(e.to_string()),
            // A full disk is a resource this server ran out of, not a bug.
            SubmitError::Io { source, .. } if source.kind() == std::io::ErrorKind::StorageFull => Status::resource_exhausted(e.to_string()),
            SubmitError::Io { .. } | SubmitError::Store(_) | SubmitError::Thread(_) => Status::internal(e.to_string()),
        }
    }
}

pub(crate) struct JobManager {
    jobs: DashMap<String, Arc<Job>>,
    hub: Arc<Hub>,
    data_dir: PathBuf,
    store: Arc<Store>,
    next_id: AtomicU64,
    runtime: tokio::runtime::Handle,
    limits: Limits,
    /// `irl-server --device`: where a job without `[learner] device` trains.
    device: DeviceChoice,
    /// Cancelled on server shutdown; every job's `cancel` is its child.
    shutdown: CancellationToken,
    trainers: Mutex<Vec<std::thread::JoinHandle<()>>>,
    /// Submissions admitted under --max-jobs and not yet listed in `jobs`:
    /// counted with the active jobs, so concurrent submits cannot all pass
    /// the check before any of them is listed.
    admitting: Mutex<usize>,
    /// This process's hold on the data directory: a second server (or
    /// `irl run`) on it is refused.
    _lock: irl_plumbing::lock::DirLock,
    /// Held while a submission's demos are parsed: parsing is what an
    /// upload costs in memory (about 0.6 times the file), so concurrent
    /// submissions parse one after another (docs/DEMOS.md).
    parsing: Mutex<()>,
}

/// A job's uploads, each received whole into its file.
#[derive(Debug, Default)]
pub(crate) struct Uploads {
    /// The demo file (or logs, for a dynamics job).
    pub(crate) demos: Option<Staged>,
    /// The learned environment's model.
    pub(crate) model: Option<Staged>,
    /// `[reward] path`: the reward file an `rl` job trains on.
    pub(crate) reward: Option<Staged>,
}

impl Uploads {
    fn bytes(&self) -> u64 {
        self.demos.iter().chain(&self.model).chain(&self.reward).map(Staged::len).sum()
    }
}

/// A job's uploads, parsed and checked against its spec.
struct Prepared {
    env_model: Option<Arc<DynamicsModel>>,
    demos: Option<Demos>,
    /// `[reward] from` or `path`: the other job's reward.safetensors, or
    /// the uploaded one, which this job keeps as its own and trains on.
    transferred_reward: Option<Vec<u8>>,
    /// `demos.episodes` kept fewer episodes than the file holds: the job
    /// directory's copy is written from them, not linked from the upload.
    demos_truncated: bool,
    /// The largest trajectory message its workers will send (0: none).
    episode_message_bytes: u64,
}

impl JobManager {
    /// Opens the data directory's job store: finished jobs are listed as they
    /// ended; queued or running ones (interrupted by a shutdown or a crash)
    /// resume from their newest checkpoint, or with `resume` false are
    /// marked failed.
    pub(crate) fn open(
        hub: Arc<Hub>,
        data_dir: PathBuf,
        runtime: tokio::runtime::Handle,
        (limits, device): (Limits, DeviceChoice),
        resume: bool,
    ) -> Result<Arc<Self>, StoreError> {
        let holder = std::env::args().next().map(|a| a.rsplit('/').next().unwrap_or_default().to_string()).unwrap_or_default();
        let lock = irl_plumbing::lock::DirLock::acquire(&data_dir, &holder)?;
        let jobs_dir = data_dir.join("jobs");
        let io = |source| StoreError::Io { path: jobs_dir.clone(), source };
        std::fs::create_dir_all(&jobs_dir).map_err(io)?;
        let uploads = data_dir.join("uploads");
        std::fs::create_dir_all(&uploads).map_err(|source| StoreError::Io { path: uploads, source })?;
        remove_temporaries(&data_dir, 4);
        let store = Arc::new(Store::open(&data_dir)?);
        // Job ids continue after those already in the data directory, so a
        // restarted server never reuses an artifact directory.
        let highest = std::fs::read_dir(&jobs_dir)
            .map_err(io)?
            .filter_map(|e| e.ok()?.file_name().to_str()?.strip_prefix("job-")?.parse::<u64>().ok())
            .max()
            .unwrap_or(0)
            .max(store.highest_job_number()?);
        let manager = Arc::new(Self {
            jobs: DashMap::new(),
            hub,
            data_dir,
            store: store.clone(),
            next_id: AtomicU64::new(highest),
            runtime,
            limits,
            device,
            shutdown: CancellationToken::new(),
            trainers: Mutex::new(Vec::new()),
            admitting: Mutex::new(0),
            _lock: lock,
            parsing: Mutex::new(()),
        });
        for stored in store.jobs()? {
            manager.reopen(stored, resume);
        }
        Ok(manager)
    }

    /// Lists a stored job; one that was interrupted (by a shutdown or a
    /// crash) is rebuilt from its stored spec and uploads and resumed.
    fn reopen(&self, stored: crate::store::StoredJob, resume: bool) {
        let id = stored.record.job_id.clone();
        let dir = self.data_dir.join("jobs").join(&id);
        let mut listed = stored.record.clone();
        if listed.state == JobState::Succeeded && !listed.progress.eval_is_final {
            // Ended under a server that showed the last periodic evaluation.
            let summary = std::fs::read(dir.join("summary.json")).ok().and_then(|b| serde_json::from_slice(&b).ok());
            if let Some(summary) = summary {
                listed.progress = listed.progress.with_final_evaluation(&summary);
            }
        }
        let job = Arc::new(Job::new(id.clone(), dir, listed, self.shutdown.child_token()));
        self.jobs.insert(id.clone(), job.clone());
        if stored.record.state.is_final() {
            return;
        }
        let resumed = if resume {
            self.resume(&stored, job.clone()).map_err(|e| e.to_string())
        } else {
            Err("this server was started without resuming jobs (irl run's embedded server never resumes; irl-server does)".to_string())
        };
        if let Err(message) = resumed {
            error!(job_id = %id, %message, "cannot resume job");
            job.info.send_modify(|i| {
                i.state = JobState::Failed;
                i.error = format!("could not be resumed after a server restart: {message}");
            });
            record(&self.store, &job.info(), &job.dir, true);
        }
    }

    fn resume(&self, stored: &crate::store::StoredJob, job: Arc<Job>) -> Result<(), SubmitError> {
        let spec = JobSpec::parse(&stored.record.spec_toml)?;
        // The demos are parsed from their blob's file, the model read whole
        // (the job sends it to its workers).
        let demos = stored.demos_sha256.as_deref().map(|d| self.store.blob_file(d)).transpose()?;
        let model_bytes = stored.model_sha256.as_deref().map(|d| self.store.blob(d)).transpose()?.unwrap_or_default();
        let prepared = prepare(&spec, demos.as_deref(), &model_bytes)?;
        info!(job_id = %job.id, "resuming job after a restart");
        self.start_thread(job, spec, prepared, model_bytes, true)
    }

    pub(crate) fn get(&self, id: &str) -> Option<Arc<Job>> {
        self.jobs.get(id).map(|j| j.value().clone())
    }

    pub(crate) fn list(&self) -> Vec<JobRecord> {
        let mut jobs: Vec<_> = self.jobs.iter().map(|j| j.info()).collect();
        jobs.sort_by(|a, b| a.job_id.cmp(&b.job_id));
        jobs
    }

    /// A job as the wire has it, with what it waits for at this moment.
    pub(crate) fn wire(&self, record: &JobRecord) -> pb::JobInfo {
        let mut info = record.to_wire();
        if record.state == JobState::Running {
            info.waiting_for = self.hub.waiting_for(&record.job_id).unwrap_or_default();
            info.workers = self.hub.workers_running(&record.job_id);
        }
        info
    }

    /// Cancels a job that has not ended (the store says so first: a server
    /// that crashes before the job has stopped does not resume it); one
    /// that has ended is left as it is.
    pub(crate) fn cancel(&self, job: &Job) -> Result<(), StoreError> {
        if !job.info().state.is_final() {
            info!(job_id = %job.id, "cancel requested");
            job.cancel_requested.store(true, Ordering::SeqCst);
            self.store.update_job(&job.stored())?;
            job.cancel.cancel();
        }
        Ok(())
    }

    pub(crate) fn hub(&self) -> &Arc<Hub> {
        &self.hub
    }

    /// Cancelled when the server shuts down.
    pub(crate) fn closing(&self) -> CancellationToken {
        self.shutdown.clone()
    }

    /// The artifacts of a finished job, from the store's index with their
    /// digests (or its directory, for a job the server did not see end:
    /// cancelled just before a crash).
    pub(crate) fn artifacts(&self, job: &Job) -> Result<Vec<Artifact>, StoreError> {
        let indexed = self.store.artifacts(&job.id)?;
        if !indexed.is_empty() {
            return Ok(indexed.into_iter().map(|(name, sha256)| Artifact { name, sha256: Some(sha256) }).collect());
        }
        Ok(crate::store::artifact_files(&job.dir)?.into_iter().map(|name| Artifact { name, sha256: None }).collect())
    }

    /// The largest upload this server takes (irl-server --max-upload-mb).
    pub(crate) fn max_upload_bytes(&self) -> usize {
        self.limits.max_upload_bytes
    }

    /// Where uploads are received (`<data-dir>/uploads/`).
    pub(crate) fn uploads_dir(&self) -> PathBuf {
        self.data_dir.join("uploads")
    }

    /// Validates a job and starts its training thread.
    pub(crate) fn submit(&self, spec_toml: &str, uploads: Uploads) -> Result<String, SubmitError> {
        if self.shutdown.is_cancelled() {
            return Err(SubmitError::Limit("the server is shutting down; submit to its successor".into()));
        }
        let _admitted = self.admit(uploads.bytes())?;
        let spec = JobSpec::parse(spec_toml)?;
        for warning in spec.warnings() {
            tracing::warn!(job_name = %spec.name, %warning, "a submitted job file looks wrong");
        }
        if spec.max_env_steps() > self.limits.max_job_env_steps {
            return Err(SubmitError::Limit(format!(
                "train.max_env_steps: {} is over this server's limit of {} (irl-server --max-job-env-steps)",
                spec.max_env_steps(),
                self.limits.max_job_env_steps
            )));
        }
        let model_bytes = uploads.model.as_ref().map(Staged::read).transpose()?.unwrap_or_default();
        let mut prepared = {
            let _parsing = self.parsing.lock().unwrap_or_else(|e| e.into_inner());
            prepare(&spec, uploads.demos.as_ref().map(Staged::path), &model_bytes)?
        };
        prepared.transferred_reward = self.transferred_reward(&spec, uploads.reward.as_ref(), prepared.env_model.as_ref())?;
        self.learner_device(&spec)?;
        if prepared.episode_message_bytes > self.limits.max_message_bytes as u64 {
            return Err(SubmitError::Limit(format!(
                "env.max_episode_steps: an episode is a trajectory message of up to {:.1} MB, over this server's limit of {:.1} MB (irl-server --max-message-mb)",
                prepared.episode_message_bytes as f64 / (1 << 20) as f64,
                mb(self.limits.max_message_bytes)
            )));
        }
        self.start(spec, prepared, &uploads, model_bytes)
    }

    /// Where the job's networks train: its `[learner] device`, else the
    /// server's `--device`, on this machine; refused naming the field when
    /// the machine has no such device (a GPU job on a CPU server).
    fn learner_device(&self, spec: &JobSpec) -> Result<tch::Device, SubmitError> {
        let asked = spec.policy().and_then(|p| p.learner.device);
        let (field, choice) = match asked {
            Some(choice) => ("learner.device", choice),
            None => ("--device", self.device),
        };
        choice.resolve().map_err(|e| SubmitError::Spec(SpecError::new(field, format!("\"{choice}\": {e}"))))
    }

    /// Refuses an upload of `bytes` over this server's limit (from its
    /// declared size: before its bytes are received).
    pub(crate) fn check_upload(&self, bytes: u64) -> Result<(), SubmitError> {
        let limit = self.limits.max_upload_bytes;
        if bytes > limit as u64 {
            return Err(SubmitError::Limit(format!(
                "the upload ({:.1} MB) is over this server's limit of {:.1} MB (irl-server --max-upload-mb)",
                bytes as f64 / (1 << 20) as f64,
                mb(limit)
            )));
        }
        Ok(())
    }

    /// `[reward] from = "job-..."`: that job's reward.safetensors, once it
    /// has ended; `[reward] path`: the uploaded file. Either if it is a
    /// reward whose spaces are this job's (a learned environment's: its
    /// uploaded `model`'s).
    fn transferred_reward(
        &self,
        spec: &JobSpec,
        upload: Option<&Staged>,
        model: Option<&Arc<DynamicsModel>>,
    ) -> Result<Option<Vec<u8>>, SubmitError> {
        let Some((from, policy)) = spec.policy().and_then(|p| p.transferred_reward().map(|f| (f, p))) else {
            return match upload {
                Some(_) => Err(SubmitError::Spec(SpecError::new("reward", "a reward file came with the job, and it has no [reward] path"))),
                None => Ok(None),
            };
        };
        let (field, file) = match (&from.from, upload) {
            (Some(job), None) => ("reward.from", self.finished_jobs_reward(job)?),
            (None, Some(upload)) => ("reward.path", upload.read()?),
            (None, None) => {
                return Err(SubmitError::Spec(SpecError::new(
                    "reward.path",
                    "the reward file did not come with the job (irl submit uploads it)",
                )));
            }
            (Some(_), Some(_)) => {
                return Err(SubmitError::Spec(SpecError::new("reward", "a reward file came with a job whose reward is from a job")));
            }
        };
        let refuse = |message: String| SubmitError::Spec(SpecError::new(field, message));
        let source = from.source();
        let arch = irl_jobfile::reward_arch(&file)
            .ok_or_else(|| refuse(format!("{source} is no reward.safetensors: it has no readable reward architecture")))?;
        let env = policy.env.make("env", model)?;
        let (obs_dim, action_space) = (env.observation_space().flat_dim(), env.action_space().clone());
        if let Some((misfit, why)) = from.misfit(&arch, obs_dim, &action_space) {
            let why = if misfit == field { format!("{source}'s reward does not fit {}: {why}", spec.env_label()) } else { why };
            return Err(SubmitError::Spec(SpecError::new(misfit, why)));
        }
        Ok(Some(file))
    }

    /// The reward.safetensors of job `id` on this server, once it has ended.
    fn finished_jobs_reward(&self, id: &str) -> Result<Vec<u8>, SubmitError> {
        let refuse = |message: String| SubmitError::Spec(SpecError::new("reward.from", message));
        let Some(source) = self.jobs.get(id).map(|j| j.clone()) else {
            return Err(refuse(format!("no job {id} on this server (irl jobs lists them)")));
        };
        let info = source.info();
        if !info.state.is_final() {
            return Err(refuse(
                format!("{id} is still {:?}: its reward is not final; submit once it has ended", info.state).to_lowercase(),
            ));
        }
        std::fs::read(source.dir.join("reward.safetensors")).map_err(|_| {
            refuse(format!("{id} ({}) has no reward.safetensors: gail, airl, gcl, dac and iq_learn jobs learn one", info.algo))
        })
    }

    /// The upload size and the number of active jobs this server takes; an
    /// admitted submission counts as active until it is listed (or refused).
    fn admit(&self, upload: u64) -> Result<Admission<'_>, SubmitError> {
        let limits = &self.limits;
        self.check_upload(upload)?;
        let mut admitting = self.admitting.lock().unwrap_or_else(|e| e.into_inner());
        let active = self.jobs.iter().filter(|j| !j.info().state.is_final()).count() + *admitting;
        if active >= limits.max_jobs {
            return Err(SubmitError::Limit(format!(
                "{active} jobs are queued or running, this server's limit (irl-server --max-jobs); cancel one or wait"
            )));
        }
        *admitting += 1;
        Ok(Admission(&self.admitting))
    }

    /// Writes the job directory and the store's record, then starts the
    /// training thread.
    fn start(&self, spec: JobSpec, prepared: Prepared, uploads: &Uploads, model_bytes: Vec<u8>) -> Result<String, SubmitError> {
        let id = format!("job-{:06}", self.next_id.fetch_add(1, Ordering::Relaxed) + 1);
        let dir = self.data_dir.join("jobs").join(&id);
        // A submission refused half-way (a full disk) leaves no directory.
        let record = self.write_job(&id, &dir, &spec, &prepared, uploads).inspect_err(|_| {
            let _ = std::fs::remove_dir_all(&dir);
        })?;
        let job = Arc::new(Job::new(id.clone(), dir, record, self.shutdown.child_token()));
        self.jobs.insert(id.clone(), job.clone());
        info!(job_id = %id, name = %spec.name, algo = spec.algo().name(), env = %spec.env_label(), "job submitted");
        self.start_thread(job, spec, prepared, model_bytes, false)?;
        Ok(id)
    }

    /// The job's directory (its resolved job file and uploads) and its
    /// record in the store.
    fn write_job(
        &self,
        id: &str,
        dir: &std::path::Path,
        spec: &JobSpec,
        prepared: &Prepared,
        uploads: &Uploads,
    ) -> Result<JobRecord, SubmitError> {
        let resolved_toml = spec.to_toml();
        let write = |name: &str, bytes: &[u8]| {
            let path = dir.join(name);
            irl_core::write_atomically(&path, bytes).map_err(|source| SubmitError::Io { path, source })
        };
        std::fs::create_dir_all(dir).map_err(|source| SubmitError::Io { path: dir.to_path_buf(), source })?;
        write("spec.toml", resolved_toml.as_bytes())?;
        // The uploads are linked from their files, not written from memory;
        // demos cut to `demos.episodes` are written from the episodes kept.
        let link = |name: &str, upload: &Staged| {
            let path = dir.join(name);
            crate::store::link_or_copy(upload.path(), &path).map_err(|source| SubmitError::Io { path, source })
        };
        if let (Some(d), Some(upload)) = (&prepared.demos, &uploads.demos) {
            let name = if spec.algo() == AlgoKind::Dynamics { "logs.safetensors" } else { "demos.safetensors" };
            if prepared.demos_truncated {
                write(name, &d.to_bytes().map_err(|e| SubmitError::Spec(SpecError::new("demos", e.to_string())))?)?;
            } else {
                link(name, upload)?;
            }
        }
        if let (Some(_), Some(upload)) = (&prepared.env_model, &uploads.model) {
            link("env_model.safetensors", upload)?;
        }
        if let Some(reward) = &prepared.transferred_reward {
            write(crate::training::TRANSFERRED_REWARD_FILE, reward)?;
        }
        let blob = |u: &Staged| self.store.put_blob_file(u.path(), u.sha256(), u.len());
        let demos_sha256 = uploads.demos.as_ref().map(blob).transpose()?;
        let model_sha256 = uploads.model.as_ref().map(blob).transpose()?;
        let record = JobRecord {
            job_id: id.to_string(),
            name: spec.name.clone(),
            algo: spec.algo().name().into(),
            env_id: spec.env_label(),
            state: JobState::Queued,
            error: String::new(),
            spec_toml: resolved_toml,
            progress: JobProgress { max_iterations: spec.max_iterations(), max_env_steps: spec.max_env_steps(), ..Default::default() },
            created_unix_ms: crate::tasks::unix_ms(),
        };
        // Recorded before anything runs: from here on a crash resumes it.
        self.store.insert_job(&record, demos_sha256.as_deref(), model_sha256.as_deref())?;
        Ok(record)
    }

    fn start_thread(
        &self,
        job: Arc<Job>,
        spec: JobSpec,
        prepared: Prepared,
        model_bytes: Vec<u8>,
        resume: bool,
    ) -> Result<(), SubmitError> {
        let id = job.id.clone();
        let device = self.learner_device(&spec)?;
        let interventions = open_interventions(&spec, &job.dir, prepared.env_model.as_ref())?;
        if let Some(i) = &interventions {
            let _ = job.interventions.set(i.clone());
        }
        let ctx = JobContext {
            id: id.clone(),
            spec,
            demos: training::DemoSlot::new(prepared.demos),
            env_model: prepared.env_model.map(|model| (model, Arc::new(pb::EnvModel { job_id: id.clone(), safetensors: model_bytes }))),
            max_wall: self.limits.max_job_wall,
            dir: job.dir.clone(),
            cancel: job.cancel.clone(),
            shutdown: self.shutdown.clone(),
            resume,
            device,
            report: reporter(job.clone(), self.store.clone()),
            interventions,
            baselines: Some(training::baselines::Baselines::new(self.data_dir.join("baselines"))),
        };
        let rollouts = HubRollouts { hub: self.hub.clone(), runtime: self.runtime.clone() };
        let store = self.store.clone();
        let handle = std::thread::Builder::new()
            .name(format!("train-{id}"))
            .spawn(move || train(job, ctx, rollouts, store))
            .map_err(SubmitError::Thread)?;
        let mut trainers = self.trainers.lock().unwrap_or_else(|e| e.into_inner());
        trainers.retain(|h| !h.is_finished());
        trainers.push(handle);
        Ok(())
    }

    /// Server shutdown: refuses new jobs, has every running job write its
    /// checkpoint and stop, and waits (up to `grace`) for them to.
    pub(crate) fn shutdown(&self, grace: std::time::Duration) {
        self.shutdown.cancel();
        let deadline = std::time::Instant::now() + grace;
        let handles: Vec<_> = std::mem::take(&mut *self.trainers.lock().unwrap_or_else(|e| e.into_inner()));
        for handle in handles {
            while !handle.is_finished() && std::time::Instant::now() < deadline {
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
            if handle.is_finished() {
                let _ = handle.join();
            } else {
                error!(
                    "a training thread did not stop within the shutdown grace period; its job resumes from its last periodic checkpoint"
                );
            }
        }
    }
}

/// Removes the temporary files of atomic writes a crash interrupted, down
/// to `depth` levels (job directories, their checkpoints): with the data
/// directory locked, no write is in progress, and after a full disk they
/// would keep it full.
fn remove_temporaries(dir: &std::path::Path, depth: usize) {
    for entry in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = entry.path();
        match entry.file_type() {
            Ok(t) if t.is_dir() && depth > 1 => remove_temporaries(&path, depth - 1),
            Ok(t) if t.is_file() && entry.file_name().to_str().is_some_and(|n| n.contains(".tmp.")) => {
                info!(file = %path.display(), "removing the temporary file of an interrupted write");
                let _ = std::fs::remove_file(&path);
            }
            _ => {}
        }
    }
}

/// A submission counted against --max-jobs while it is being prepared.
struct Admission<'a>(&'a Mutex<usize>);

impl Drop for Admission<'_> {
    fn drop(&mut self) {
        *self.0.lock().unwrap_or_else(|e| e.into_inner()) -= 1;
    }
}

/// Progress goes to watchers at once and to the store at most once a
/// second (a restarted server shows it until the job reports again).
fn reporter(job: Arc<Job>, store: Arc<Store>) -> Box<dyn Fn(&JobProgress) + Send> {
    let last_stored = Mutex::new(std::time::Instant::now());
    Box::new(move |p: &JobProgress| {
        job.info.send_modify(|i| i.progress = *p);
        let mut last = last_stored.lock().unwrap_or_else(|e| e.into_inner());
        if last.elapsed() >= std::time::Duration::from_secs(1) {
            *last = std::time::Instant::now();
            let _ = store.update_job(&job.stored());
        }
    })
}

/// A job's training thread: runs it, then records how it ended (the store
/// first: a watcher told the job ended can rely on a restarted server
/// saying so too).
fn train(job: Arc<Job>, ctx: JobContext, rollouts: HubRollouts, store: Arc<Store>) {
    job.info.send_modify(|i| i.state = JobState::Running);
    record(&store, &job.stored(), &job.dir, false);
    let outcome = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| training::run(&ctx, &rollouts)));
    rollouts.hub.forget_job(&job.id);
    let (state, message) = match outcome {
        Ok(Ok(())) => (JobState::Succeeded, String::new()),
        Ok(Err(TrainError::Cancelled)) if ctx.shutdown.is_cancelled() => (JobState::Running, String::new()),
        Ok(Err(TrainError::Interrupted)) => (JobState::Running, String::new()),
        Ok(Err(TrainError::Cancelled)) => (JobState::Cancelled, String::new()),
        Ok(Err(e)) => (JobState::Failed, e.to_string()),
        Err(panic) => {
            let m = panic.downcast_ref::<String>().cloned().or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()));
            (JobState::Failed, format!("internal error: {}", m.unwrap_or_default()))
        }
    };
    if state == JobState::Running {
        // Left running in the store: the next server resumes it.
        info!(job_id = %job.id, "job interrupted by shutdown; it resumes when the server restarts");
        record(&store, &job.stored(), &job.dir, false);
        return;
    }
    if message.is_empty() {
        info!(job_id = %job.id, state = ?state, "job finished");
    } else {
        error!(job_id = %job.id, %message, "job failed");
    }
    let mut info = job.info();
    info.state = state;
    info.error = message;
    settle(&job.dir, &mut info);
    // Clients hear of the end only once the store holds it: a job shown as
    // failed must not be running again after a restart.
    if let Err(e) = try_record(&store, &info, &job.dir, true) {
        let ended = format!("{state:?}").to_lowercase();
        let waiting = format!("the job has ended ({ended}), but the store cannot record that yet ({e}); retrying");
        job.info.send_modify(|i| i.error = waiting);
        if !record_when_possible(&store, &info, &job.dir, &ctx.shutdown) {
            return;
        }
    }
    job.info.send_modify(|i| {
        i.state = state;
        i.error = info.error.clone();
        i.progress = info.progress;
    });
}

/// What an ended job leaves for every view (JobInfo.progress, the store,
/// the export): with a summary.json, its final evaluation in place of the
/// last periodic one; without one (cancelled, failed), a summary.json of
/// what is known, so that an export has one.
fn settle(dir: &std::path::Path, info: &mut JobRecord) {
    let path = dir.join("summary.json");
    match std::fs::read(&path).ok().and_then(|bytes| serde_json::from_slice::<serde_json::Value>(&bytes).ok()) {
        Some(summary) => info.progress = info.progress.with_final_evaluation(&summary),
        None => {
            let text = serde_json::to_string_pretty(&info.ended_summary()).unwrap_or_default();
            if let Err(e) = irl_core::write_atomically(&path, text.as_bytes()) {
                error!(job_id = %info.job_id, error = %e, "cannot write the summary of the ended job");
            }
        }
    }
}

/// How often a job's end is tried again while the store cannot take it.
const RECORD_RETRY: std::time::Duration = std::time::Duration::from_secs(2);

/// Tries to record a job's end until the store takes it (a full disk
/// freed), true then; false if the server shuts down first (the job then
/// resumes when it restarts, as the store says it still runs).
fn record_when_possible(store: &Store, info: &JobRecord, dir: &std::path::Path, shutdown: &CancellationToken) -> bool {
    while !shutdown.is_cancelled() {
        std::thread::sleep(RECORD_RETRY);
        if try_record(store, info, dir, true).is_ok() {
            info!(job_id = %info.job_id, "recorded the job's end in the store after all");
            return true;
        }
    }
    false
}

/// Saves a job's info in the store, and with `ended` indexes its artifacts;
/// a store that cannot be written is logged, not fatal to the job.
fn record(store: &Store, info: &JobRecord, dir: &std::path::Path, ended: bool) {
    let _ = try_record(store, info, dir, ended);
}

fn try_record(store: &Store, info: &JobRecord, dir: &std::path::Path, ended: bool) -> Result<(), StoreError> {
    let result = store.update_job(info).and_then(|_| if ended { store.index_artifacts(&info.job_id, dir) } else { Ok(()) });
    if let Err(e) = &result {
        error!(job_id = %info.job_id, error = %e, "cannot record the job in the store");
    }
    result
}

/// Parses a job's uploads and checks them against its spec (the model
/// against `env`, the demos against the environment it builds).
fn prepare(spec: &JobSpec, demos: Option<&std::path::Path>, model_bytes: &[u8]) -> Result<Prepared, SpecError> {
    let learned = spec.env().is_some_and(|e| e.is_learned());
    let env_model = match (learned, model_bytes.is_empty()) {
        (true, false) => Some(Arc::new(DynamicsModel::from_bytes(model_bytes).map_err(|e| SpecError::new("env.id", e.to_string()))?)),
        (false, false) => {
            return Err(SpecError::new(
                "env.id",
                format!("a model was uploaded, but '{}' is not a learned: environment", spec.env_label()),
            ));
        }
        (_, true) => None,
    };
    let mut episode_message_bytes = 0;
    let mut demos_truncated = false;
    let demos = match &spec.kind {
        JobKind::Dynamics(_) => {
            let Some(path) = demos else {
                return Err(SpecError::new("logs", "a dynamics job fits logged episodes, and none were uploaded"));
            };
            Some(Demos::load(path).map_err(|e| demo_file_error("logs", &e))?)
        }
        JobKind::Policy(policy) => {
            let env = policy.check_model(env_model.as_ref())?;
            let eval_env = policy.eval.env.as_ref().map(|e| e.make("eval.env", None)).transpose()?;
            episode_message_bytes = std::iter::once(env.as_ref())
                .chain(eval_env.as_deref())
                .map(irl_jobfile::work::episode_message_bytes)
                .max()
                .unwrap_or_default();
            match (policy.demos.is_some(), demos) {
                (true, None) => return Err(SpecError::new("demos", "this job learns from demonstrations, and none were uploaded")),
                (true, Some(path)) => {
                    let demos = Demos::load(path).map_err(|e| demo_file_error("demos", &e))?;
                    let in_file = demos.episodes.len();
                    let demos = policy.check_demos(demos, env.as_ref())?;
                    demos_truncated = demos.episodes.len() < in_file;
                    Some(demos)
                }
                (false, _) => None,
            }
        }
        JobKind::Maxent(_) => None,
    };
    Ok(Prepared { env_model, demos, transferred_reward: None, demos_truncated, episode_message_bytes })
}

/// An uploaded demo file's error as the error of `field` (a DemoError's
/// text begins with "demos: " already, which would say it twice).
fn demo_file_error(field: &str, e: &irl_core::demos::DemoError) -> SpecError {
    let text = e.to_string();
    SpecError::new(field, text.strip_prefix("demos: ").unwrap_or(&text))
}

/// The interventions of an on-policy adversarial job (GAIL, AIRL: their
/// discriminators take any transitions; GCL's importance weights need whole
/// episodes): the ones stored in its directory, if any.
fn open_interventions(
    spec: &JobSpec,
    dir: &std::path::Path,
    model: Option<&Arc<DynamicsModel>>,
) -> Result<Option<Arc<Interventions>>, SubmitError> {
    let adversarial = |p: &&irl_jobfile::PolicySpec| {
        p.online().is_some_and(|o| matches!(o.reward, irl_jobfile::Reward::Gail(_) | irl_jobfile::Reward::Airl(_)))
    };
    let Some(policy) = spec.policy().filter(adversarial) else { return Ok(None) };
    // A learned environment is made from its model.
    let env = policy.env.make("env", model)?;
    let spaces = (env.observation_space().clone(), env.action_space().clone());
    let opened =
        Interventions::open(dir, &policy.env.id, spaces).map_err(|e| SubmitError::Spec(SpecError::new("interventions", e.to_string())))?;
    Ok(Some(Arc::new(opened)))
}

fn mb(bytes: usize) -> f64 {
    bytes as f64 / (1 << 20) as f64
}
