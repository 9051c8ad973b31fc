//! JobService.Pilot: mixed-initiative training. A session flies episodes of
//! a running job's newest policy as live tasks on a worker, on the
//! environment's clock, streams every step to the caller, and passes the
//! caller's controls on; the stretches the caller flew are stored with the
//! job (`interventions`) and join its expert data from its next iteration.

use std::collections::HashMap;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures::Stream;
use irl_jobfile::JobSpec;
use irl_proto::v1 as pb;
use tokio::sync::{Semaphore, mpsc};
use tokio_util::sync::CancellationToken;
use tonic::{Status, Streaming};
use tracing::{info, warn};

use crate::hub::live::LiveLink;
use crate::interventions::{Interventions, Record, stretches_of};
use crate::jobs::{Job, JobManager};
use crate::tasks::{HubTask, TaskShape};

/// Pilot sessions at once (each holds a worker slot); one more is
/// ResourceExhausted.
const MAX_SESSIONS: usize = 8;

/// The slowest and fastest clocks a session may ask for (a person flies at
/// 0.5-1; a scripted pilot in a benchmark, faster).
const CLOCK_SPEEDS: std::ops::RangeInclusive<f64> = 0.05..=100.0;

/// How long a session waits for its job's first policy to fly.
const FIRST_POLICY_WAIT: Duration = Duration::from_secs(120);

/// A session whose caller sends no control for this long is taken for gone
/// and ends (docs/CONSOLE.md): an idle session would hold a worker slot for
/// ever. A caller that only watches sends a give-back control (`take =
/// false`) now and then; the console's live page does while it is shown.
pub(crate) const IDLE_LIMIT: Duration = Duration::from_secs(60);

pub(crate) type FrameStream = Pin<Box<dyn Stream<Item = Result<pb::PilotFrame, Status>> + Send>>;

/// The sessions open.
pub(crate) struct Sessions {
    open: Arc<Semaphore>,
    next: AtomicU64,
    /// Sessions open, by job.
    per_job: Arc<Mutex<HashMap<String, usize>>>,
    idle_limit: Duration,
}

impl Default for Sessions {
    fn default() -> Self {
        Self { open: Arc::new(Semaphore::new(MAX_SESSIONS)), next: AtomicU64::new(0), per_job: Default::default(), idle_limit: IDLE_LIMIT }
    }
}

/// How many sessions a job may have open when the workers that can run its
/// tasks have `slots` slots: at most half of them, so that training keeps
/// the rest (at least one); one while no such worker is connected (the
/// session then waits, as the job does).
fn sessions_allowed(slots: u32) -> usize {
    if slots == 0 { 1 } else { (slots / 2) as usize }
}

/// A job's seat for one session, given back when the session ends.
struct Seat {
    job_id: String,
    per_job: Arc<Mutex<HashMap<String, usize>>>,
}

impl Sessions {
    /// A seat for one more session of `job_id`, or why not.
    fn seat(&self, job_id: &str, allowed: usize, slots: u32) -> Result<Seat, Status> {
        let mut open = self.per_job.lock().unwrap_or_else(|e| e.into_inner());
        let count = open.entry(job_id.to_string()).or_default();
        if *count >= allowed {
            return Err(Status::resource_exhausted(format!(
                "Pilot: job '{job_id}' has {count} session(s) open, and live episodes may hold at most half of the {slots} slot(s) \
                 of the workers that can run it (training keeps the rest): close one, or connect a worker"
            )));
        }
        *count += 1;
        Ok(Seat { job_id: job_id.to_string(), per_job: self.per_job.clone() })
    }
}

impl Drop for Seat {
    fn drop(&mut self) {
        let mut open = self.per_job.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(count) = open.get_mut(&self.job_id) {
            *count = count.saturating_sub(1);
            if *count == 0 {
                open.remove(&self.job_id);
            }
        }
    }
}

/// The slots of the connected workers that serve `env` (an id, or a
/// prefix ending in `*`, as a worker's hello lists them).
fn slots_serving(workers: &[pb::WorkerStatus], env: &str) -> u32 {
    let serves = |id: &String| match id.strip_suffix('*') {
        Some(prefix) => env.starts_with(prefix),
        None => id == env,
    };
    workers.iter().filter(|w| w.env_ids.iter().any(serves)).map(|w| w.slots).sum()
}

/// The caller's controls, and when the session ends for want of one.
struct Controls {
    inbound: mpsc::Receiver<pb::PilotControl>,
    idle_limit: Duration,
    idle_at: tokio::time::Instant,
}

/// What a session heard from its caller.
enum Heard {
    Control(pb::PilotControl),
    /// The caller closed its stream.
    Gone,
    /// No control within the idle limit.
    Idle,
}

impl Controls {
    fn new(inbound: mpsc::Receiver<pb::PilotControl>, idle_limit: Duration) -> Self {
        Self { inbound, idle_limit, idle_at: tokio::time::Instant::now() + idle_limit }
    }

    /// The next control, or why none comes (cancel-safe).
    async fn next(&mut self) -> Heard {
        tokio::select! {
            // A control (or the end) already there counts, however late.
            biased;
            control = self.inbound.recv() => match control {
                Some(control) => {
                    self.idle_at = tokio::time::Instant::now() + self.idle_limit;
                    Heard::Control(control)
                }
                None => Heard::Gone,
            },
            _ = tokio::time::sleep_until(self.idle_at) => Heard::Idle,
        }
    }

    fn idle_error(&self) -> Status {
        Status::deadline_exceeded(format!(
            "no control for {} s: the session ended (a caller that only watches sends a give-back control, take = false, now and then)",
            self.idle_limit.as_secs()
        ))
    }
}

/// What a session flies: the job's evaluation environment on the asked clock.
struct Flight {
    job: Arc<Job>,
    interventions: Arc<Interventions>,
    env: irl_jobfile::EnvSpec,
    shape: Arc<TaskShape>,
    /// Pacing for an environment without a clock option (0: its own clock).
    live_step_seconds: f64,
    timeout: Duration,
    labels: (Vec<String>, Vec<String>),
    start: pb::PilotStart,
}

/// A gRPC Pilot stream: its first message starts the session, the others
/// are its controls.
pub(crate) async fn open_stream(
    jobs: Arc<JobManager>,
    sessions: &Sessions,
    mut inbound: Streaming<pb::PilotInput>,
) -> Result<FrameStream, Status> {
    let start = match inbound.message().await? {
        Some(pb::PilotInput { msg: Some(pb::pilot_input::Msg::Start(start)) }) => start,
        _ => return Err(Status::invalid_argument("start: the first message of a Pilot stream must be a PilotStart")),
    };
    let (controls_tx, controls) = mpsc::channel(64);
    let (_, frames) = open(jobs, sessions, start, controls).await?;
    // The caller's messages, read on their own so that none is lost while
    // the session waits on something else.
    tokio::spawn(async move {
        while let Ok(Some(input)) = inbound.message().await {
            if let Some(pb::pilot_input::Msg::Control(control)) = input.msg
                && controls_tx.send(control).await.is_err()
            {
                break;
            }
        }
    });
    Ok(frames)
}

/// Checks `start` and begins flying, taking the controls from `controls`
/// (the gRPC stream's, or the web console's); the session's number and its
/// frames. The session ends when `controls` closes, or sends nothing
/// for the idle limit.
pub(crate) async fn open(
    jobs: Arc<JobManager>,
    sessions: &Sessions,
    start: pb::PilotStart,
    controls: mpsc::Receiver<pb::PilotControl>,
) -> Result<(u64, FrameStream), Status> {
    if start.job_id.is_empty() {
        return Err(Status::invalid_argument("start.job_id: must not be empty"));
    }
    let job = jobs.get(&start.job_id).ok_or_else(|| Status::not_found(format!("start.job_id: no job '{}'", start.job_id)))?;
    let flight = flight(job, start)?;
    let slots = slots_serving(&jobs.hub().workers(), flight.env.served_id());
    let seat = sessions.seat(&flight.job.id, sessions_allowed(slots), slots)?;
    let permit = sessions.open.clone().try_acquire_owned().map_err(|_| {
        Status::resource_exhausted(format!("Pilot: {MAX_SESSIONS} sessions are open (each holds a worker slot); try again later"))
    })?;
    let controls = Controls::new(controls, sessions.idle_limit);
    let session = sessions.next.fetch_add(1, Ordering::Relaxed) + 1;
    let (out, frames) = mpsc::channel(256);
    let closing = jobs.closing();
    tokio::spawn(async move {
        let (_permit, _seat) = (permit, seat);
        let who = flight.start.who.clone();
        info!(job_id = %flight.job.id, session, %who, "pilot session opened");
        let why = fly(jobs, &flight, session, controls, &out, closing).await;
        info!(job_id = %flight.job.id, session, %who, why, "pilot session ended");
    });
    Ok((session, Box::pin(tokio_stream::wrappers::ReceiverStream::new(frames))))
}

/// The session's flight plan, or why the job cannot be flown.
fn flight(job: Arc<Job>, mut start: pb::PilotStart) -> Result<Flight, Status> {
    let record = job.info();
    if record.state.is_final() {
        return Err(Status::failed_precondition(format!("start.job_id: job '{}' has ended: only a running job can be flown", job.id)));
    }
    let interventions = job.interventions().ok_or_else(|| {
        Status::failed_precondition(format!(
            "start.job_id: job '{}' is a {} job: interventions join the expert data of on-policy GAIL and AIRL jobs",
            job.id, record.algo
        ))
    })?;
    if start.clock_speed == 0.0 {
        start.clock_speed = 1.0;
    }
    if !CLOCK_SPEEDS.contains(&start.clock_speed) {
        return Err(Status::invalid_argument(format!(
            "start.clock_speed: from {} to {} times real time, got {}",
            CLOCK_SPEEDS.start(),
            CLOCK_SPEEDS.end(),
            start.clock_speed
        )));
    }
    start.who = start.who.chars().filter(|c| !c.is_control()).take(128).collect();
    let spec = JobSpec::parse(&record.spec_toml).map_err(|e| Status::internal(format!("job '{}': its stored job file: {e}", job.id)))?;
    let policy = spec.policy().ok_or_else(|| Status::failed_precondition("start.job_id: not a policy job"))?;
    // The environment's own clock where it has one; else the worker paces
    // the steps at the simulated time each one stands for.
    let mut env = policy.eval_env().clone();
    if env.is_learned() {
        return Err(Status::failed_precondition(
            "start.job_id: the job trains in a learned model, which has no live view: fly the real one",
        ));
    }
    env.options.insert("clock_speed".into(), start.clock_speed.into());
    let (made, live_step_seconds) = match env.make("env", None) {
        Ok(made) if made.real_time_step().is_some() => (made, 0.0),
        _ => {
            env.options.remove("clock_speed");
            let made = env.make("env", None).map_err(|e| Status::internal(e.to_string()))?;
            let step = irl_core::envs::simulated_step_seconds(&env.id).unwrap_or(0.05);
            (made, step / start.clock_speed)
        }
    };
    let step_seconds = made.real_time_step().map_or(live_step_seconds, |d| d.as_secs_f64());
    let episode_steps = made.max_episode_steps().unwrap_or(10_000).min(100_000) as f64;
    let timeout = Duration::from_secs(120) + Duration::from_secs_f64(2.0 * episode_steps * step_seconds);
    let labels = (irl_core::envs::observation_labels(made.as_ref()), irl_core::envs::action_labels(made.as_ref()));
    let shape = Arc::new(TaskShape::new(made.observation_space(), made.action_space().clone(), None));
    Ok(Flight { job, interventions, env, shape, live_step_seconds, timeout, labels, start })
}

/// Flies episodes until the caller goes, the job ends or the server shuts
/// down; says why it stopped.
async fn fly(
    jobs: Arc<JobManager>,
    flight: &Flight,
    session: u64,
    mut controls: Controls,
    out: &mpsc::Sender<Result<pb::PilotFrame, Status>>,
    closing: CancellationToken,
) -> String {
    let mut holding: Option<Vec<f32>> = None;
    for episode in 0u32.. {
        if flight.start.episodes > 0 && episode >= flight.start.episodes {
            return "its episodes are flown".into();
        }
        if flight.job.info().state.is_final() {
            return "the job ended".into();
        }
        let Some(weights) = newest_policy(&jobs, &flight.job.id, &closing).await else {
            let _ = out.send(Err(Status::unavailable("the job has sent out no policy to fly yet"))).await;
            return "no policy".into();
        };
        let flown = fly_episode(&jobs, flight, (session, episode), weights, (&mut controls, &mut holding), out, &closing).await;
        match flown {
            Ok(true) => {}
            Ok(false) => return "the caller went away".into(),
            Err(status) => {
                let why = status.message().to_string();
                let _ = out.send(Err(status)).await;
                return why;
            }
        }
    }
    unreachable!("the loop returns")
}

async fn newest_policy(jobs: &JobManager, job_id: &str, closing: &CancellationToken) -> Option<Arc<pb::PolicyWeights>> {
    let deadline = tokio::time::Instant::now() + FIRST_POLICY_WAIT;
    loop {
        if let Some(weights) = jobs.hub().newest_policy(job_id) {
            return Some(weights);
        }
        if tokio::time::Instant::now() > deadline || closing.is_cancelled() {
            return None;
        }
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

/// One live episode; Ok(false) if the caller went away.
async fn fly_episode(
    jobs: &JobManager,
    flight: &Flight,
    (session, episode): (u64, u32),
    weights: Arc<pb::PolicyWeights>,
    (controls, holding): (&mut Controls, &mut Option<Vec<f32>>),
    out: &mpsc::Sender<Result<pb::PilotFrame, Status>>,
    closing: &CancellationToken,
) -> Result<bool, Status> {
    let hub = jobs.hub();
    // Every episode starts with the policy flying (controls still on their
    // way for the last one name it, and are ignored).
    *holding = None;
    let seed = flight.start.seed.wrapping_add(episode as u64);
    let wire = pb::RolloutTask {
        job_id: flight.job.id.clone(),
        policy_version: weights.version,
        env_id: flight.env.served_id().to_string(),
        env_options_json: serde_json::Value::Object(flight.env.options.clone()).to_string(),
        seed,
        num_envs: 1,
        episodes_per_env: 1,
        deterministic: true,
        live: true,
        live_step_seconds: flight.live_step_seconds,
        ..Default::default()
    };
    let version = weights.version;
    let (frames_tx, mut frames) = mpsc::channel(1 << 16);
    let link = LiveLink { session, frames: frames_tx };
    let cancel = closing.child_token();
    let _stop_on_exit = cancel.clone().drop_guard();
    let task = HubTask { wire, timeout: flight.timeout, prefer: None };
    let run = hub.run_live(task, weights, flight.shape.clone(), link, &cancel);
    tokio::pin!(run);
    let mut human: Vec<bool> = Vec::new();
    let result = loop {
        tokio::select! {
            result = &mut run => break result,
            Some(frame) = frames.recv() => {
                if !on_frame(frame, (session, episode, version), holding, &mut human, flight, out, hub) {
                    return Ok(false);
                }
            }
            heard = controls.next() => match heard {
                Heard::Control(control) if control.episode != episode => {}
                Heard::Control(control) => {
                    *holding = checked_control(control, &flight.shape.action_space)?;
                    hub.control(session, holding.is_some(), holding.as_deref().unwrap_or_default());
                }
                Heard::Gone => return Ok(false),
                Heard::Idle => return Err(controls.idle_error()),
            },
        }
    };
    // Frames come before their task's result: whatever is left is this episode's.
    while let Ok(frame) = frames.try_recv() {
        if !on_frame(frame, (session, episode, version), holding, &mut human, flight, out, hub) {
            return Ok(false);
        }
    }
    let segment = match result {
        Ok(mut task) if !task.segments.is_empty() => task.segments.remove(0),
        Ok(_) => return Err(Status::internal("the live episode came back empty")),
        Err(crate::tasks::RunError::Cancelled) => return Ok(false),
        Err(e) => return Err(Status::unavailable(format!("the live episode: {e}"))),
    };
    let human_steps = keep_interventions(flight, &segment, &human, seed)?;
    let end = pb::PilotFrame {
        episode,
        step: segment.len() as u32,
        episode_end: true,
        episode_return: segment.env_return(),
        episode_metrics: segment.episode_metrics.iter().cloned().collect(),
        human_steps: human_steps as u32,
        intervention_steps: flight.interventions.steps() as u64,
        policy_version: version,
        ..Default::default()
    };
    Ok(out.send(Ok(end)).await.is_ok())
}

/// Passes a frame on, notes whose step it was, and re-sends the controls to
/// a new episode's worker; false if the caller went away.
fn on_frame(
    frame: pb::LiveFrame,
    (session, episode, version): (u64, u32, u64),
    holding: &Option<Vec<f32>>,
    human: &mut Vec<bool>,
    flight: &Flight,
    out: &mpsc::Sender<Result<pb::PilotFrame, Status>>,
    hub: &crate::hub::Hub,
) -> bool {
    let step = frame.step as usize;
    if step < 100_000 {
        if human.len() <= step {
            human.resize(step + 1, false);
        }
        human[step] = frame.human;
    }
    // A control sent between two episodes reached no worker: again now.
    if frame.human != holding.is_some() {
        hub.control(session, holding.is_some(), holding.as_deref().unwrap_or_default());
    }
    let first = frame.step == 0;
    let shown = pb::PilotFrame {
        episode,
        step: frame.step,
        observation: frame.observation,
        action: frame.action,
        human: frame.human,
        observation_labels: if first { flight.labels.0.clone() } else { vec![] },
        action_labels: if first { flight.labels.1.clone() } else { vec![] },
        policy_version: version,
        ..Default::default()
    };
    match out.try_send(Ok(shown)) {
        Ok(()) => true,
        // A caller that reads slowly misses frames, not the episode.
        Err(mpsc::error::TrySendError::Full(_)) => true,
        Err(mpsc::error::TrySendError::Closed(_)) => false,
    }
}

/// The caller's control, checked against the action space: the action a
/// take applies, None for give-back.
fn checked_control(control: pb::PilotControl, space: &irl_core::Space) -> Result<Option<Vec<f32>>, Status> {
    if !control.take {
        return Ok(None);
    }
    let action = control.action;
    let bad = |why: String| Err(Status::invalid_argument(format!("control.action: {why}")));
    if action.len() != space.flat_dim() {
        return bad(format!("{} numbers, the action space {} has {}", action.len(), space.describe(), space.flat_dim()));
    }
    match space {
        irl_core::Space::Discrete { n } if action[0].fract() != 0.0 || action[0] < 0.0 || action[0] as usize >= *n => {
            bad(format!("{} is not an action of Discrete({n})", action[0]))
        }
        _ if action.iter().any(|v| !v.is_finite()) => bad("must be finite".into()),
        // A box action is applied as the environment applies any: clipped.
        irl_core::Space::Box { low, high, .. } => {
            Ok(Some(action.iter().zip(low.iter().zip(high)).map(|(a, (l, h))| a.clamp(*l, *h)).collect()))
        }
        irl_core::Space::Discrete { .. } | irl_core::Space::Dict { .. } => Ok(Some(action)),
    }
}

/// Stores the stretches of `episode` the caller flew; their steps.
fn keep_interventions(flight: &Flight, episode: &irl_core::Segment, human: &[bool], seed: u64) -> Result<usize, Status> {
    let (obs_dim, act_dim) = (flight.shape.obs_dim, flight.shape.action_space.flat_dim());
    let mut kept = 0;
    for (first_step, stretch) in stretches_of(episode, human, obs_dim, act_dim) {
        let record = Record {
            who: flight.start.who.clone(),
            unix_ms: crate::tasks::unix_ms(),
            steps: stretch.len(),
            episode_seed: seed,
            first_step,
        };
        kept += stretch.len();
        match flight.interventions.add(stretch, record) {
            Ok(total) => info!(job_id = %flight.job.id, steps = kept, total, "intervention stored"),
            Err(e) => {
                warn!(job_id = %flight.job.id, error = %e, "intervention not stored");
                return Err(Status::resource_exhausted(format!("interventions: {e}")));
            }
        }
    }
    Ok(kept)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn take(action: Vec<f32>) -> pb::PilotControl {
        pb::PilotControl { take: true, action, episode: 0 }
    }

    #[test]
    fn a_control_is_checked_against_the_action_space_and_a_box_action_clipped() {
        let discrete = irl_core::Space::Discrete { n: 4 };
        assert_eq!(checked_control(take(vec![2.0]), &discrete).unwrap(), Some(vec![2.0]));
        for bad in [vec![4.0], vec![1.5], vec![-1.0], vec![1.0, 2.0]] {
            let e = checked_control(take(bad.clone()), &discrete).unwrap_err();
            assert!(e.code() == tonic::Code::InvalidArgument && e.message().starts_with("control.action"), "{bad:?}: {e}");
        }
        let lean = irl_core::Space::vector(vec![-1.0, -1.0], vec![1.0, 1.0]);
        assert_eq!(checked_control(take(vec![0.6, -3.0]), &lean).unwrap(), Some(vec![0.6, -1.0]));
        assert!(checked_control(take(vec![f32::NAN, 0.0]), &lean).is_err());
        assert!(checked_control(take(vec![0.5]), &lean).is_err());
        // Giving the controls back needs no action.
        assert_eq!(checked_control(pb::PilotControl { take: false, action: vec![9.0; 7], episode: 0 }, &lean).unwrap(), None);
    }

    #[tokio::test]
    async fn a_session_whose_caller_sends_no_control_within_the_idle_limit_ends() {
        let limit = Duration::from_millis(300);
        let (tx, rx) = mpsc::channel(4);
        let mut controls = Controls::new(rx, limit);
        let started = std::time::Instant::now();
        tx.send(take(vec![1.0])).await.unwrap();
        assert!(matches!(controls.next().await, Heard::Control(_)));
        // Each control moves the limit on: this one comes after most of it.
        tokio::time::sleep(limit * 2 / 3).await;
        tx.send(take(vec![0.0])).await.unwrap();
        assert!(matches!(controls.next().await, Heard::Control(_)));
        let last = std::time::Instant::now();
        assert!(matches!(controls.next().await, Heard::Idle));
        assert!(last.elapsed() >= limit && started.elapsed() >= limit * 5 / 3, "ended {:?} after the last control", last.elapsed());
        assert!(controls.idle_error().message().starts_with("no control for"));
        drop(tx);
        assert!(matches!(controls.next().await, Heard::Gone));
        assert_eq!(IDLE_LIMIT, Duration::from_secs(60), "docs/CONSOLE.md names it");
    }

    #[test]
    fn live_sessions_hold_at_most_half_of_a_jobs_slots_and_training_keeps_one() {
        for (slots, allowed) in [(0, 1), (1, 0), (2, 1), (3, 1), (8, 4), (9, 4)] {
            assert_eq!(sessions_allowed(slots), allowed, "{slots} slots");
        }
        let worker = |slots, env_ids: &[&str]| pb::WorkerStatus {
            slots,
            env_ids: env_ids.iter().map(|s| s.to_string()).collect(),
            ..Default::default()
        };
        let workers = [worker(3, &["uav-landing"]), worker(2, &["CartPole-v1"]), worker(4, &["uav-*"])];
        assert_eq!(slots_serving(&workers, "uav-landing"), 7);
        assert_eq!(slots_serving(&workers, "Pendulum-v1"), 0);

        let sessions = Sessions::default();
        let first = sessions.seat("job-1", 2, 4).unwrap();
        let _second = sessions.seat("job-1", 2, 4).unwrap();
        let refused = sessions.seat("job-1", 2, 4).err().unwrap();
        assert_eq!(refused.code(), tonic::Code::ResourceExhausted);
        assert!(refused.message().contains("half of the 4 slot(s)"), "{}", refused.message());
        let _other_job = sessions.seat("job-2", 2, 4).unwrap();
        drop(first);
        assert!(sessions.seat("job-1", 2, 4).is_ok(), "a session that ended gives its seat back");
    }
}
