//! What the UI and the metrics read off the hub: its load, the connected
//! workers, which workers work for a job, and why a job cannot progress.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::Ordering;
use std::time::Duration;

use irl_proto::v1 as pb;

use super::Hub;

/// A worker that sent a job a trajectory this recently counts as its
/// (JobInfo.workers).
const WORKED_RECENTLY: Duration = Duration::from_secs(10);

impl Hub {
    /// (connected workers, their slots, tasks queued, tasks in flight), for
    /// the metrics.
    pub(crate) fn load(&self) -> (usize, u64, usize, usize) {
        let slots = self.workers.iter().map(|w| w.slots as u64).sum();
        (self.workers.len(), slots, self.queue.items().len(), self.inflight.len())
    }

    /// How many workers work for `job_id`: hold one of its tasks now, or
    /// sent it a trajectory within WORKED_RECENTLY (a job between two
    /// iterations holds no task, yet its workers are its).
    pub(crate) fn workers_running(&self, job_id: &str) -> u32 {
        self.worked_for.retain(|_, at| at.elapsed() < WORKED_RECENTLY * 6);
        let mut holders: HashSet<String> =
            self.inflight.iter().filter(|t| t.queued.task.job_id == job_id).map(|t| t.held.worker_id.clone()).collect();
        let recent = self.worked_for.iter().filter(|e| e.key().0 == job_id && e.value().elapsed() < WORKED_RECENTLY);
        holders.extend(recent.filter(|e| self.workers.contains_key(&e.key().1)).map(|e| e.key().1.clone()));
        holders.len() as u32
    }

    /// The connected workers, in the order they connected (ListWorkers).
    pub(crate) fn workers(&self) -> Vec<pb::WorkerStatus> {
        let mut busy: HashMap<String, u32> = HashMap::new();
        for task in self.inflight.iter() {
            *busy.entry(task.held.worker_id.clone()).or_default() += 1;
        }
        let mut workers: Vec<pb::WorkerStatus> = self
            .workers
            .iter()
            .map(|w| pb::WorkerStatus {
                worker_id: w.key().clone(),
                name: w.name.clone(),
                version: w.version.clone(),
                slots: w.slots,
                busy_slots: busy.get(w.key()).copied().unwrap_or(0),
                env_ids: w.serves.clone(),
                tasks_done: w.tasks_done.load(Ordering::Relaxed),
                connected_unix_ms: w.connected_unix_ms,
                last_seen_unix_ms: w.last_seen_unix_ms.load(Ordering::Relaxed),
            })
            .collect();
        workers.sort_by_key(|w| (w.connected_unix_ms, w.worker_id[1..].parse::<u64>().unwrap_or(0)));
        workers
    }

    /// What a running job's status says besides its progress: why it
    /// cannot progress right now, if it cannot (it has tasks queued and no
    /// connected worker would take them), and what its workers last did
    /// wrong with its tasks, until one of them is done again.
    pub(crate) fn waiting_for(&self, job_id: &str) -> Option<String> {
        let waiting = self.why_waiting(job_id);
        let trouble = self.troubles.get(job_id).map(|t| t.clone());
        match (waiting, trouble) {
            (Some(waiting), Some(trouble)) => Some(format!("{waiting}; last trouble: {trouble}")),
            (waiting, trouble) => waiting.or(trouble),
        }
    }

    /// Why `job_id` cannot progress right now, if it cannot.
    fn why_waiting(&self, job_id: &str) -> Option<String> {
        let items = self.queue.items();
        let queued = items.iter().find(|q| q.task.job_id == job_id && !q.reply.is_closed())?;
        if self.workers.is_empty() {
            return Some("waiting for workers: none is connected".to_string());
        }
        let mut refusals = Vec::new();
        let mut takers = Vec::new();
        for worker in self.workers.iter() {
            match worker.refusal(queued).or_else(|| worker.objection(worker.key(), queued)) {
                None => takers.push((worker.key().clone(), worker.slots)),
                Some(why) => refusals.push(format!("{}: {why}", worker.key())),
            }
        }
        if !takers.is_empty() {
            return self.held_by_own_actors(job_id, &takers);
        }
        refusals.sort();
        let env = &queued.task.env_id;
        let what = if self.workers.iter().any(|w| w.serves(env)) { "can run" } else { "serves" };
        Some(format!("waiting for a worker that {what} {env} (connected: {})", refusals.join("; ")))
    }

    /// Why a job's task waits although workers would take it: the job's own
    /// actors hold every slot of theirs (an off-policy job's evaluations
    /// need a slot beyond its actors). None otherwise: some slot runs other
    /// work (another job's, or this job's own evaluation), which ends.
    fn held_by_own_actors(&self, job_id: &str, takers: &[(String, u32)]) -> Option<String> {
        let busy = |worker: &str| {
            self.inflight.iter().filter(|e| e.held.worker_id == worker).count()
                + self.abandoned.iter().filter(|a| a.worker_id == worker).count()
        };
        if takers.iter().any(|(worker, slots)| busy(worker) < *slots as usize) {
            return None;
        }
        let actors = self.inflight.iter().filter(|e| e.queued.stream.is_some() && e.queued.task.job_id == job_id).count();
        let slots: u32 = takers.iter().map(|(_, slots)| slots).sum();
        (actors > 0 && actors >= slots as usize).then(|| {
            format!(
                "waiting for a free slot: its {actors} actor task(s) run while all {slots} slot(s) of the workers that can run this \
                 task are busy, and its evaluations need one more (connect a worker, or give one more --slots)"
            )
        })
    }

    /// Tasks of `job_id` requeued because their worker went away.
    pub(crate) fn reassigned(&self, job_id: &str) -> u64 {
        self.reassigned.get(job_id).map(|n| *n).unwrap_or(0)
    }
}
