//! The shared task queue and its policies: how often a task may miss
//! (retry), how long a worker may hold it (deadlines), and which worker
//! takes it (affinity: the worker that holds its environments first, a
//! worker it failed on last).

use std::collections::VecDeque;
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use irl_proto::v1 as pb;
use tokio::sync::{Notify, mpsc};
use tokio::time::Instant;
use tracing::warn;

use super::Hub;
use super::dispatch::{Inflight, Outcome};
use super::live::LiveLink;
use super::workers::WorkerInfo;
use crate::metrics::METRICS;
use crate::tasks::{ActorSegment, TaskShape};

/// Tries of one task, by kind of miss, and how many of each its job
/// tolerates: a TaskFailed, a missed deadline or a protocol violation is
/// likely the task's own fault and fails the job on the third, and so does
/// a third refusal (a worker that cannot make its environment, or serves
/// other spaces); a worker that went away (killed, restarted) is not, and
/// fails it only on the tenth.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Misses {
    pub(super) failed: u32,
    pub(super) lost: u32,
    pub(super) refused: u32,
}

pub(super) const MAX_FAILURES: u32 = 3;
pub(super) const MAX_LOSSES: u32 = 10;

/// How often in-flight tasks are checked against their deadlines.
pub(super) const DEADLINE_CHECK: Duration = Duration::from_millis(250);

/// A gap between two deadline checks this much longer than
/// [`DEADLINE_CHECK`] is a pause of the server's own (the process stopped
/// by SIGSTOP, a paused VM, a starved process), which is not counted
/// against the tasks in flight: their workers, embedded ones certainly,
/// may not have run either.
pub(super) const PAUSE_NOT_COUNTED: Duration = Duration::from_secs(2);

/// How long a task waits for its preferred worker's free slot before any
/// worker may take it (its episodes then start anew there).
pub(super) const AFFINITY_WAIT: Duration = Duration::from_secs(2);

/// How long a refused task waits for a worker that can run it before the
/// workers that refused it are asked again (and the refusals counted
/// towards MAX_FAILURES): a job no connected worker can run fails after
/// about twice this, not never.
pub(super) const REFUSAL_WAIT: Duration = Duration::from_secs(10);

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Miss {
    /// The worker said it failed, did not finish in time, or broke the
    /// protocol with it.
    Failed,
    /// The worker went away.
    Lost,
}

/// A task on the queue (or, inside [`Inflight`], on a worker).
pub(super) struct Queued {
    pub(super) task: pb::RolloutTask,
    pub(super) index: usize,
    pub(super) weights: Arc<pb::PolicyWeights>,
    pub(super) shape: Arc<TaskShape>,
    pub(super) reply: mpsc::UnboundedSender<Outcome>,
    /// When the job queued it (irl_policy_age_seconds measures from here).
    pub(super) queued_at: Instant,
    pub(super) timeout: Duration,
    pub(super) misses: Misses,
    /// Workers this task failed on: it goes to another worker first.
    pub(super) failed_on: Vec<String>,
    /// Its environment as workers make it ([`EnvOfTask`]), worked out once
    /// for the scheduler's every look at the queue.
    pub(super) env: EnvOfTask,
    /// An actor's: where its segments go as they arrive ([`super::actors`]).
    pub(super) stream: Option<std::sync::mpsc::SyncSender<ActorSegment>>,
    /// [`crate::tasks::HubTask::prefer`].
    pub(super) prefer: Option<String>,
    /// A live task's: where its frames go, and whose controls it obeys.
    pub(super) live: Option<LiveLink>,
    /// After a refusal: until when the workers that refused it leave it
    /// to others.
    pub(super) held_back_until: Option<Instant>,
}

impl Queued {
    /// A task just queued by its job.
    pub(super) fn new(
        task: pb::RolloutTask,
        index: usize,
        published: (&Arc<pb::PolicyWeights>, &Arc<TaskShape>),
        reply: &mpsc::UnboundedSender<Outcome>,
        timeout: Duration,
    ) -> Self {
        let env = EnvOfTask::of(&task);
        Queued {
            task,
            index,
            weights: published.0.clone(),
            shape: published.1.clone(),
            reply: reply.clone(),
            queued_at: Instant::now(),
            timeout,
            misses: Misses::default(),
            failed_on: vec![],
            env,
            stream: None,
            prefer: None,
            live: None,
            held_back_until: None,
        }
    }
}

/// A task's environment as a worker makes it.
#[derive(Clone, Debug)]
pub(super) struct EnvOfTask {
    /// Its id and options: what a worker that cannot run it is refused.
    pub(super) key: String,
    /// Made with no option but the time limit: the spaces a worker
    /// described (made without options) are the task's.
    pub(super) plain: bool,
}

impl EnvOfTask {
    pub(super) fn of(task: &pb::RolloutTask) -> Self {
        let options = serde_json::from_str::<serde_json::Map<String, serde_json::Value>>(&task.env_options_json);
        let plain = options.is_ok_and(|o| o.keys().all(|k| k == "max_episode_steps"));
        // A live task is its own kind: a worker that cannot run one (the
        // Python SDK's) still runs the job's other tasks.
        let live = if task.live { " (live)" } else { "" };
        Self { key: format!("{} {}{live}", task.env_id, task.env_options_json), plain }
    }
}

/// The queue; a poisoned lock (a thread that panicked holding it) is taken
/// over as the rest of the server does: the queue's every change is one
/// push, remove or retain, never half done.
#[derive(Default)]
pub(super) struct TaskQueue {
    items: Mutex<VecDeque<Queued>>,
    pub(super) changed: Notify,
}

impl TaskQueue {
    pub(super) fn items(&self) -> std::sync::MutexGuard<'_, VecDeque<Queued>> {
        self.items.lock().unwrap_or_else(PoisonError::into_inner)
    }

    pub(super) fn push_back(&self, q: Queued) {
        self.push_all(std::iter::once(q));
    }

    /// Queues a job's tasks at once, waking the idle dispatchers once
    /// rather than once a task: each wake-up is every waiting worker's
    /// look at the queue (a thousand workers, a thousand looks).
    pub(super) fn push_all(&self, tasks: impl IntoIterator<Item = Queued>) {
        self.items().extend(tasks);
        self.changed.notify_waiters();
    }

    pub(super) fn push_front(&self, q: Queued) {
        self.items().push_front(q);
        self.changed.notify_waiters();
    }

    /// The first task a worker `takes` whose job still waits for it (a
    /// cancelled job's tasks are dropped here). Tasks it does not take stay
    /// queued, in order, for other workers.
    pub(super) async fn pop(&self, takes: impl Fn(&Queued) -> bool) -> Queued {
        loop {
            let changed = self.changed.notified();
            if let Some(q) = Self::first_taken(&mut self.items(), &takes) {
                return q;
            }
            // A task waiting for its preferred worker is anyone's after
            // AFFINITY_WAIT: look again then even if nothing changed.
            let _ = tokio::time::timeout(AFFINITY_WAIT, changed).await;
        }
    }

    /// Removes and returns the first task `takes`, dropping the tasks of
    /// stopped jobs it passes on the way. It looks no further than that
    /// task: a scan of the whole queue at every pop made each dispatch
    /// cost the queue's length (a stopped job's tasks are dropped at
    /// once anyway, by [`Hub::take_back`]).
    fn first_taken(items: &mut VecDeque<Queued>, takes: impl Fn(&Queued) -> bool) -> Option<Queued> {
        let mut at = 0;
        while at < items.len() {
            if items[at].reply.is_closed() {
                items.remove(at);
            } else if takes(&items[at]) {
                return items.remove(at);
            } else {
                at += 1;
            }
        }
        None
    }
}

impl Hub {
    /// Puts a task that missed (`failed` or `lost`) on `worker_id` back at
    /// the head of the queue under a new id, or fails its job once it has
    /// missed too often.
    pub(super) fn retry(&self, mut queued: Queued, missed: Miss, worker_id: &str, reason: &str) {
        let old_id = queued.task.task_id;
        if missed == Miss::Failed {
            queued.failed_on.push(worker_id.to_string());
        }
        let (count, max, what) = match missed {
            Miss::Failed => (&mut queued.misses.failed, MAX_FAILURES, "failed or timed out"),
            Miss::Lost => (&mut queued.misses.lost, MAX_LOSSES, "lost its worker"),
        };
        *count += 1;
        self.troubles.insert(queued.task.job_id.clone(), reason.to_string());
        if *count >= max {
            let reason = format!("task {old_id} {what} {max} times; the last time: {reason}");
            let _ = queued.reply.send(Outcome::Failed { reason });
            return;
        }
        if missed == Miss::Lost {
            *self.reassigned.entry(queued.task.job_id.clone()).or_default() += 1;
            METRICS.tasks_reassigned.inc();
        }
        self.requeue(queued);
    }

    /// A worker refused a task (it cannot make its environment, or serves
    /// other spaces): the task waits for another worker, and the one that
    /// refused is asked again only after [`REFUSAL_WAIT`]; the third
    /// refusal fails the job with the last.
    pub(super) fn refused(&self, mut queued: Queued, reason: &str) {
        queued.misses.refused += 1;
        self.troubles.insert(queued.task.job_id.clone(), reason.to_string());
        if queued.misses.refused >= MAX_FAILURES {
            let reason = format!("task {} was refused {MAX_FAILURES} times; the last time: {reason}", queued.task.task_id);
            let _ = queued.reply.send(Outcome::Failed { reason });
            return;
        }
        queued.held_back_until = Some(Instant::now() + REFUSAL_WAIT);
        self.requeue(queued);
    }

    /// Puts a task back at the head of the queue under a new id (answers
    /// about the old one are then not mistaken for it).
    pub(super) fn requeue(&self, mut queued: Queued) {
        queued.task.task_id = self.new_task_id();
        self.queue.push_front(queued);
    }

    /// Takes back every in-flight task past its deadline and tries it
    /// elsewhere; runs until the server shuts down.
    pub(crate) async fn enforce_deadlines(self: Arc<Self>) {
        let mut tick = tokio::time::interval(DEADLINE_CHECK);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        let mut last = Instant::now();
        loop {
            tokio::select! {
                _ = self.closing.cancelled() => return,
                _ = tick.tick() => {}
            }
            let now = Instant::now();
            let gap = now - last;
            last = now;
            if gap > DEADLINE_CHECK + PAUSE_NOT_COUNTED {
                self.extend_deadlines(gap - DEADLINE_CHECK);
            }
            self.take_back_overdue(now);
        }
    }

    /// Moves every in-flight task's deadline `by` later: the time the
    /// server itself did not run.
    pub(super) fn extend_deadlines(&self, by: Duration) {
        warn!(paused_seconds = by.as_secs_f64(), "the server did not run for a while: task deadlines moved by as much");
        for mut task in self.inflight.iter_mut() {
            task.held.deadline += by;
        }
    }

    /// Takes back the in-flight tasks whose deadline is `now` or earlier.
    pub(super) fn take_back_overdue(&self, now: Instant) {
        let overdue: Vec<u64> = self.inflight.iter().filter(|e| e.held.deadline <= now).map(|e| *e.key()).collect();
        for id in overdue {
            let Some((_, Inflight { queued, held, .. })) = self.inflight.remove_if(&id, |_, i| i.held.deadline <= now) else {
                continue;
            };
            let reason = format!("worker {} did not finish it within {:.0} s", held.worker_id, queued.timeout.as_secs_f64());
            warn!(task_id = id, worker_id = %held.worker_id, "task past its deadline: taken back");
            let worker_id = held.worker_id.clone();
            self.abandon(id, held);
            self.retry(queued, Miss::Failed, &worker_id, &reason);
        }
    }

    /// Whether a worker takes a queued task: one it serves; and not one
    /// that failed on it or that it refused while another connected worker
    /// could take it, nor one it refused before [`REFUSAL_WAIT`] passed.
    pub(super) fn takes(&self, worker_id: &str, worker: &WorkerInfo, q: &Queued) -> bool {
        if worker.refusal(q).is_some() {
            return false;
        }
        let refuses = worker.objection(worker_id, q).is_some();
        let avoids = |id: &str, w: &WorkerInfo| q.failed_on.iter().any(|f| f == id) || w.objection(id, q).is_some();
        if avoids(worker_id, worker) && self.workers.iter().any(|w| w.refusal(q).is_none() && !avoids(w.key(), w.value())) {
            return false;
        }
        // A worker that refused asks again only after REFUSAL_WAIT, for
        // this task and for any other of that environment.
        let now = Instant::now();
        let held_back =
            q.held_back_until.is_some_and(|until| now < until) || worker.refused_at(q).is_some_and(|at| now < at + REFUSAL_WAIT);
        if refuses && held_back {
            return false;
        }
        // Another worker holds its environments: it waits a while for that one.
        let preferred_elsewhere = q.prefer.as_deref().is_some_and(|p| p != worker_id && self.workers.contains_key(p));
        !preferred_elsewhere || q.queued_at.elapsed() >= AFFINITY_WAIT
    }
}
