//! What JobService shows of a job beyond its record: its metrics.csv as it
//! grows (GetMetrics) and its figures drawn by irl-plot (RenderPlot), from
//! the job's own directory. The web console shows the same through these.

use std::io::{Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use dashmap::DashMap;
use irl_proto::v1 as pb;
use tokio::sync::Semaphore;
use tonic::Status;

/// The most metrics.csv one GetMetrics answer carries.
const MAX_METRICS_BYTES: u64 = 1 << 20;

/// Figures drawn at once; one more is ResourceExhausted (drawing a reward
/// map evaluates the network on a grid: CPU the learner needs).
const MAX_RENDERS: usize = 2;

/// Figures kept, by what they show; the oldest half goes past this.
const MAX_CACHED: usize = 64;

/// metrics.csv of `dir` from `offset`: whole lines only, at most
/// MAX_METRICS_BYTES, and where the next read starts. A file shorter than
/// `offset` was rewritten (a resumed job cuts its rows back): it is read
/// again from its start, and `from_start` says so.
pub(crate) fn metrics_since(dir: &Path, offset: u64) -> Result<pb::GetMetricsResponse, Status> {
    let path = dir.join("metrics.csv");
    let unreadable = |e: std::io::Error| Status::internal(format!("cannot read {}: {e}", path.display()));
    let mut file = match std::fs::File::open(&path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(pb::GetMetricsResponse::default()),
        Err(e) => return Err(unreadable(e)),
    };
    let len = file.metadata().map_err(unreadable)?.len();
    let (start, from_start) = if offset > len { (0, true) } else { (offset, offset == 0) };
    file.seek(SeekFrom::Start(start)).map_err(unreadable)?;
    let mut bytes = Vec::new();
    file.take(MAX_METRICS_BYTES).read_to_end(&mut bytes).map_err(unreadable)?;
    let whole = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    bytes.truncate(whole);
    let csv = String::from_utf8(bytes).map_err(|_| Status::internal(format!("{}: not UTF-8", path.display())))?;
    Ok(pb::GetMetricsResponse { csv, next_offset: start + whole as u64, from_start })
}

/// What a figure shows, as asked for.
#[derive(Clone, Debug, Hash, PartialEq, Eq)]
struct FigureKey {
    job_id: String,
    kind: i32,
    x: String,
    y: String,
    fix: Vec<String>,
}

/// Draws figures for RenderPlot, a few at a time, and keeps each until the
/// files it was drawn from change.
pub(crate) struct Figures {
    drawing: Arc<Semaphore>,
    cache: DashMap<FigureKey, (Drawn, Arc<Vec<u8>>)>,
}

impl Default for Figures {
    fn default() -> Self {
        Self { drawing: Arc::new(Semaphore::new(MAX_RENDERS)), cache: DashMap::new() }
    }
}

/// The sizes and times of the files a figure is drawn from.
type Stamp = Vec<Option<(u64, std::time::SystemTime)>>;

/// What a kept figure was drawn from: the job's state (its title) and files.
type Drawn = (String, Stamp);

fn stamp(dir: &Path) -> Stamp {
    ["metrics.csv", "reward.safetensors", "summary.json"]
        .iter()
        .map(|f| std::fs::metadata(dir.join(f)).ok().and_then(|m| Some((m.len(), m.modified().ok()?))))
        .collect()
}

impl Figures {
    /// The PNG of `request` for the job in `dir`, which is now as `live` says.
    pub(crate) async fn render(&self, dir: PathBuf, live: irl_plot::Live, request: pb::RenderPlotRequest) -> Result<Arc<Vec<u8>>, Status> {
        let kind = pb::PlotKind::try_from(request.kind).unwrap_or(pb::PlotKind::Unspecified);
        if kind == pb::PlotKind::Unspecified {
            return Err(Status::invalid_argument("kind: PLOT_KIND_CURVES or PLOT_KIND_REWARD"));
        }
        if request.fix.len() > 64 || [&request.x, &request.y].into_iter().chain(&request.fix).any(|s| s.len() > 64) {
            return Err(Status::invalid_argument("x, y, fix: at most 64 dimensions of at most 64 characters each"));
        }
        let key = FigureKey { job_id: request.job_id, kind: request.kind, x: request.x, y: request.y, fix: request.fix };
        let now = (live.state.clone(), stamp(&dir));
        if let Some(hit) = self.cache.get(&key).filter(|c| c.0 == now) {
            return Ok(hit.1.clone());
        }
        let _permit = self
            .drawing
            .clone()
            .try_acquire_owned()
            .map_err(|_| Status::resource_exhausted(format!("RenderPlot: {MAX_RENDERS} figures are being drawn; try again shortly")))?;
        let drawn = key.clone();
        let png = tokio::task::spawn_blocking(move || draw(&dir, kind, &drawn, &live))
            .await
            .map_err(|e| Status::internal(format!("RenderPlot: {e}")))??;
        let png = Arc::new(png);
        if self.cache.len() >= MAX_CACHED {
            let stale: Vec<FigureKey> = self.cache.iter().take(MAX_CACHED / 2).map(|e| e.key().clone()).collect();
            stale.iter().for_each(|k| drop(self.cache.remove(k)));
        }
        self.cache.insert(key, (now, png.clone()));
        Ok(png)
    }
}

/// Draws into a temporary file (irl-plot writes files) and reads it back.
fn draw(dir: &Path, kind: pb::PlotKind, key: &FigureKey, live: &irl_plot::Live) -> Result<Vec<u8>, Status> {
    static NEXT: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let out = std::env::temp_dir().join(format!("irl-figure-{}-{n}.png", std::process::id()));
    let drawn = match kind {
        pb::PlotKind::Reward => {
            let axis = |a: &str, default: &'static str| if a.is_empty() { default.to_string() } else { a.to_string() };
            irl_plot::reward(dir, Some(&axis(&key.x, "s0")), Some(&axis(&key.y, "s1")), &key.fix, &out)
        }
        _ => irl_plot::curves_of(dir, &out, Some(live)),
    };
    let result = drawn
        .map_err(|e| Status::failed_precondition(format!("{e:#}")))
        .and_then(|()| std::fs::read(&out).map_err(|e| Status::internal(format!("cannot read the figure {}: {e}", out.display()))));
    let _ = std::fs::remove_file(&out);
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metrics_are_read_in_whole_lines_from_an_offset_and_again_after_a_rewrite() {
        let dir = std::env::temp_dir().join(format!("irl-figures-metrics-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        assert_eq!(metrics_since(&dir, 0).unwrap(), pb::GetMetricsResponse::default());
        std::fs::write(dir.join("metrics.csv"), "iteration,x\n1,0.5\n2,0.").unwrap();
        let first = metrics_since(&dir, 0).unwrap();
        assert_eq!((first.csv.as_str(), first.next_offset, first.from_start), ("iteration,x\n1,0.5\n", 18, true));
        std::fs::write(dir.join("metrics.csv"), "iteration,x\n1,0.5\n2,0.75\n").unwrap();
        let next = metrics_since(&dir, first.next_offset).unwrap();
        assert_eq!((next.csv.as_str(), next.next_offset, next.from_start), ("2,0.75\n", 25, false));
        std::fs::write(dir.join("metrics.csv"), "iteration,x\n").unwrap();
        let rewritten = metrics_since(&dir, next.next_offset).unwrap();
        assert_eq!((rewritten.csv.as_str(), rewritten.next_offset, rewritten.from_start), ("iteration,x\n", 12, true));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
