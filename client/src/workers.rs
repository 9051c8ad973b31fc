//! `irl workers`: the rollout workers connected to the server.

use irl_proto::v1 as pb;

use crate::cli::Listing;
use crate::remote::{Remote, answer, connect, printable};

pub(crate) async fn command(args: &Listing, remote: &Remote) -> anyhow::Result<()> {
    let mut client = connect(remote).await?;
    let workers = answer(remote, "workers", client.list_workers(pb::ListWorkersRequest {})).await?.workers;
    if args.json {
        println!("{}", serde_json::Value::Array(workers.iter().map(json).collect()));
        return Ok(());
    }
    let now = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0);
    let ago = |ms: i64| format!("{}s ago", (now - ms).max(0) / 1000);
    println!("{:<8} {:<20} {:>9} {:>10} {:>12} {:>12}  ENVIRONMENTS", "WORKER", "NAME", "BUSY", "TASKS", "CONNECTED", "LAST SEEN");
    for w in workers {
        println!(
            "{:<8} {:<20} {:>9} {:>10} {:>12} {:>12}  {}",
            printable(&w.worker_id),
            printable(&w.name),
            format!("{}/{}", w.busy_slots, w.slots),
            w.tasks_done,
            ago(w.connected_unix_ms),
            ago(w.last_seen_unix_ms),
            printable(&w.env_ids.join(","))
        );
    }
    Ok(())
}

fn json(w: &pb::WorkerStatus) -> serde_json::Value {
    serde_json::json!({
        "worker_id": w.worker_id, "name": w.name, "version": w.version, "slots": w.slots, "busy_slots": w.busy_slots, "tasks_done": w.tasks_done,
        "env_ids": w.env_ids, "connected_unix_ms": w.connected_unix_ms, "last_seen_unix_ms": w.last_seen_unix_ms,
    })
}
