//! `GET /metrics`: the registry's counters, with the gauges of state read
//! off the hub and the job manager at scrape time.

use crate::hub::Hub;
use crate::jobs::JobManager;
use crate::metrics::{METRICS, oldest_checkpoint_age};
use crate::record::JobState;

/// Sets the gauges read off the server's state, then renders every metric
/// in the text exposition format.
pub(crate) fn render(hub: &Hub, jobs: &JobManager) -> String {
    let m = &*METRICS;
    let (workers, slots, queued, in_flight) = hub.load();
    m.workers.set(workers as i64);
    m.worker_slots.set(slots as i64);
    m.tasks_queued.set(queued as i64);
    m.tasks_in_flight.set(in_flight as i64);
    let list = jobs.list();
    for (state, label) in [
        (JobState::Queued, "queued"),
        (JobState::Running, "running"),
        (JobState::Succeeded, "succeeded"),
        (JobState::Failed, "failed"),
        (JobState::Cancelled, "cancelled"),
    ] {
        let n = list.iter().filter(|j| j.state == state).count();
        m.jobs.with_label_values(&[label]).set(n as i64);
    }
    m.checkpoint_age.set(oldest_checkpoint_age());
    let mut out = String::new();
    prometheus::TextEncoder::new().encode_utf8(&METRICS.registry.gather(), &mut out).expect("text encoding");
    out
}
