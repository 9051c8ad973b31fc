//! A job's curves: one metrics.csv row per iteration, and the same values
//! as TensorBoard scalars. A row is one serde struct, so the header and the
//! cells come from the same field list and cannot drift apart; evaluation
//! cells are filled only in the iterations that evaluated.

use std::collections::BTreeMap;
use std::fs::File;
use std::path::{Path, PathBuf};

use serde::Serialize;
use tracing::warn;

use super::TrainError;
use crate::tensorboard::EventWriter;

/// One evaluation's figures.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct Evaluation {
    pub(crate) return_mean: f64,
    pub(crate) return_std: f64,
    /// None without an expert return to normalize by.
    pub(crate) normalized_return: Option<f64>,
    /// The environment's per-episode metrics (uav-landing: success rate,
    /// touchdown error), averaged over the episodes.
    pub(crate) episode_metrics: BTreeMap<String, f64>,
}

/// One iteration, as metrics.csv has it (its columns, in this order).
#[derive(Clone, Debug, Default, Serialize)]
pub(crate) struct MetricsRow {
    pub(crate) iteration: u64,
    pub(crate) env_steps: u64,
    pub(crate) wall_seconds: f64,
    pub(crate) train_seconds: f64,
    pub(crate) eval_return_mean: Option<f64>,
    pub(crate) eval_return_std: Option<f64>,
    pub(crate) normalized_return: Option<f64>,
    pub(crate) reward_loss: f64,
    pub(crate) reward_accuracy: f64,
    pub(crate) learned_reward_mean: f64,
    pub(crate) policy_loss: f64,
    pub(crate) value_loss: f64,
    pub(crate) entropy: f64,
    pub(crate) approx_kl: f64,
    pub(crate) clip_fraction: f64,
    /// Episodes that ended in this iteration's rollouts.
    pub(crate) episodes: u64,
    /// Where the iteration's time went ([`crate::record::PhaseSeconds`];
    /// docs/ALGORITHMS.md, "metrics.csv"). Their sum is at most the
    /// difference of two rows' `wall_seconds`.
    pub(crate) collect_seconds: f64,
    pub(crate) reward_update_seconds: f64,
    pub(crate) policy_update_seconds: f64,
    pub(crate) evaluation_seconds: f64,
    /// The checkpoint written after the previous iteration (its row was
    /// written before it).
    pub(crate) checkpoint_seconds: f64,
    pub(crate) waiting_for_workers_seconds: f64,
    /// Off-policy jobs: the learner's gradient updates so far (SAC's, one
    /// minibatch each), and their rate over this iteration's train time
    /// (empty on a resumed job's first row). updates / (env_steps -
    /// learning_starts) is the update-to-data ratio the job kept.
    pub(crate) updates: Option<u64>,
    pub(crate) updates_per_second: Option<f64>,
}

/// The part of a row TensorBoard has and the CSV does not.
pub(crate) struct Extra<'a> {
    pub(crate) learned_reward_std: f64,
    pub(crate) evaluation: Option<&'a Evaluation>,
    /// Off-policy jobs: how far behind the learner's policy the one that
    /// acted was, in versions and seconds, averaged over the iteration's
    /// env steps.
    pub(crate) policy_lag: Option<(f64, f64)>,
}

/// metrics.csv and the TensorBoard event file of one job.
pub(crate) struct MetricsLog {
    path: PathBuf,
    csv: csv::Writer<File>,
    /// The environment's episode metrics, as `eval_<name>` columns after the row's.
    metric_names: Vec<String>,
    /// None once the event file could not be made or written: the CSV goes on.
    events: Option<EventWriter>,
    /// (env steps, train seconds, updates) at the previous row, for the
    /// rates (the updates unknown on a resumed job's first row).
    last: (u64, f64, Option<u64>),
}

/// The CSV header: the row's field names, then one column per episode metric.
fn header(metric_names: &[String]) -> Vec<String> {
    let mut writer = csv::Writer::from_writer(Vec::new());
    writer.serialize(MetricsRow::default()).expect("rows serialize");
    let text = String::from_utf8(writer.into_inner().expect("in memory")).expect("ASCII");
    let fields = text.lines().next().unwrap_or_default().split(',').map(str::to_string);
    fields.chain(metric_names.iter().map(|n| format!("eval_{n}"))).collect()
}

impl MetricsLog {
    /// A new metrics.csv in `dir` with its header; for a job resumed after
    /// `resumed_at`, the old one cut back to that iteration (later rows are
    /// trained again). Starts a TensorBoard event file beside it.
    pub(crate) fn open(dir: &Path, job_id: &str, metric_names: Vec<String>, resumed_at: Option<u64>) -> Result<Self, TrainError> {
        let path = dir.join("metrics.csv");
        let write_error = |source| TrainError::Write { what: "metrics", path: path.clone(), source };
        let mut kept = header(&metric_names).join(",") + "\n";
        if let Some(iteration) = resumed_at {
            let old = std::fs::read_to_string(&path).unwrap_or_default();
            let env_steps_column = header(&metric_names).iter().position(|c| c == "env_steps").expect("a column of every row");
            let mut last_step = 0;
            for row in old.lines().skip(1) {
                let cells: Vec<&str> = row.split(',').collect();
                if cells[0].parse::<u64>().is_ok_and(|i| i <= iteration) {
                    kept.extend([row, "\n"]);
                    last_step = cells.get(env_steps_column).and_then(|c| c.parse().ok()).unwrap_or(last_step);
                }
            }
            if let Err(e) = crate::tensorboard::cut_back(dir, last_step) {
                warn!(job_id, error = %e, "cannot cut the TensorBoard event files back to the checkpoint");
            }
        }
        irl_core::write_atomically(&path, kept.as_bytes()).map_err(write_error)?;
        let file = std::fs::OpenOptions::new().append(true).open(&path).map_err(write_error)?;
        let csv = csv::WriterBuilder::new().has_headers(false).from_writer(file);
        let events = EventWriter::create(dir)
            .inspect_err(|e| warn!(job_id, error = %e, "cannot create the TensorBoard event file; metrics.csv only"))
            .ok();
        Ok(Self { path, csv, metric_names, events, last: (0, 0.0, Some(0)) })
    }

    /// Where the step rate is measured from (a resumed job's checkpoint:
    /// the updates done by then are not known here, so its first row has
    /// no update rate).
    pub(crate) fn set_baseline(&mut self, env_steps: u64, train_seconds: f64) {
        self.last = (env_steps, train_seconds, None);
    }

    /// Appends a row, and its scalars to the event file.
    pub(crate) fn write(&mut self, row: &MetricsRow, extra: Extra) -> Result<(), TrainError> {
        let (steps_before, seconds_before, updates_before) = self.last;
        let seconds = (row.train_seconds - seconds_before).max(1e-9);
        let step_rate = row.env_steps.saturating_sub(steps_before) as f64 / seconds;
        let updates_per_second = row.updates.zip(updates_before).map(|(now, before)| now.saturating_sub(before) as f64 / seconds);
        self.last = (row.env_steps, row.train_seconds, row.updates);
        let row = MetricsRow { updates_per_second, ..row.clone() };
        let cells: Vec<Option<f64>> =
            self.metric_names.iter().map(|name| extra.evaluation.and_then(|e| e.episode_metrics.get(name).copied())).collect();
        let result = self.csv.serialize((&row, cells)).and_then(|()| Ok(self.csv.flush()?));
        result.map_err(|e| TrainError::Write { what: "metrics", path: self.path.clone(), source: e.into() })?;
        self.write_events(&row, &extra, step_rate);
        Ok(())
    }

    fn write_events(&mut self, row: &MetricsRow, extra: &Extra, rate: f64) {
        let Some(events) = &mut self.events else { return };
        let mut scalars: Vec<(String, f64)> = [
            ("reward/loss", row.reward_loss),
            ("reward/accuracy", row.reward_accuracy),
            ("reward/learned_mean", row.learned_reward_mean),
            ("reward/learned_std", extra.learned_reward_std),
            ("policy/loss", row.policy_loss),
            ("policy/value_loss", row.value_loss),
            ("policy/entropy", row.entropy),
            ("policy/approx_kl", row.approx_kl),
            ("policy/clip_fraction", row.clip_fraction),
            ("throughput/env_steps_per_second", rate),
            ("iteration", row.iteration as f64),
        ]
        .into_iter()
        .map(|(tag, v)| (tag.to_string(), v))
        .collect();
        scalars.extend(row.updates_per_second.map(|r| ("throughput/updates_per_second".to_string(), r)));
        if let Some((versions, seconds)) = extra.policy_lag {
            scalars.extend([("policy/lag_versions".to_string(), versions), ("policy/lag_seconds".to_string(), seconds)]);
        }
        if let Some(e) = extra.evaluation {
            scalars.extend([("eval/return_mean".to_string(), e.return_mean), ("eval/return_std".to_string(), e.return_std)]);
            scalars.extend(e.normalized_return.map(|n| ("eval/normalized_return".to_string(), n)));
            scalars.extend(e.episode_metrics.iter().map(|(name, v)| (format!("eval/{name}"), *v)));
        }
        let tagged: Vec<(&str, f64)> = scalars.iter().map(|(t, v)| (t.as_str(), *v)).collect();
        if let Err(e) = events.scalars(row.env_steps, &tagged) {
            warn!(file = %events.path().display(), error = %e, "TensorBoard event file: write failed; stopping it");
            self.events = None;
        }
    }

    /// Makes the rows written so far durable (before a checkpoint that counts them).
    pub(crate) fn sync(&mut self) -> Result<(), TrainError> {
        let write_error = |source| TrainError::Write { what: "metrics", path: self.path.clone(), source };
        self.csv.flush().map_err(write_error)?;
        self.csv.get_ref().sync_data().map_err(write_error)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_rows_have_the_same_columns_and_evaluations_only_where_they_happened() {
        let dir = std::env::temp_dir().join(format!("irl-metrics-csv-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut log = MetricsLog::open(&dir, "job", vec!["success".into()], None).unwrap();
        let row = |i| MetricsRow { iteration: i, env_steps: 100 * i, ..Default::default() };
        let evaluation = Evaluation { return_mean: 5.0, episode_metrics: [("success".to_string(), 0.5)].into(), ..Default::default() };
        log.write(&row(1), Extra { learned_reward_std: 0.0, evaluation: None, policy_lag: None }).unwrap();
        let evaluated = MetricsRow { eval_return_mean: Some(5.0), ..row(2) };
        log.write(&evaluated, Extra { learned_reward_std: 0.0, evaluation: Some(&evaluation), policy_lag: None }).unwrap();
        let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert!(lines[0].starts_with("iteration,env_steps,wall_seconds,train_seconds,eval_return_mean,"), "{}", lines[0]);
        assert!(lines[0].ends_with(",episodes,collect_seconds,reward_update_seconds,policy_update_seconds,evaluation_seconds,checkpoint_seconds,waiting_for_workers_seconds,updates,updates_per_second,eval_success"), "{}", lines[0]);
        let columns = lines[0].split(',').count();
        assert!(lines[1..].iter().all(|l| l.split(',').count() == columns), "{text}");
        let cell = |line: &str, name: &str| line.split(',').nth(lines[0].split(',').position(|c| c == name).unwrap()).unwrap().to_string();
        assert_eq!((cell(lines[1], "eval_return_mean"), cell(lines[1], "eval_success")), (String::new(), String::new()));
        assert_eq!((cell(lines[2], "eval_return_mean"), cell(lines[2], "eval_success")), ("5.0".into(), "0.5".into()));
        // Resumed at iteration 1: row 2 is dropped, to be trained again,
        // from metrics.csv and from the TensorBoard events (step 200).
        drop(log);
        MetricsLog::open(&dir, "job", vec!["success".into()], Some(1)).unwrap();
        assert_eq!(std::fs::read_to_string(dir.join("metrics.csv")).unwrap().lines().count(), 2);
        let events = std::fs::read_dir(&dir).unwrap().flatten().filter(|e| e.file_name().to_string_lossy().starts_with("events."));
        let steps: Vec<i64> = events.flat_map(|e| crate::tensorboard::steps_in(&e.path())).collect();
        assert!(steps.contains(&100) && steps.iter().all(|s| *s <= 100), "{steps:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_update_rate_is_measured_over_each_rows_train_seconds_and_not_across_a_resume() {
        let dir = std::env::temp_dir().join(format!("irl-metrics-csv-rate-test-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut log = MetricsLog::open(&dir, "job", vec![], None).unwrap();
        let row = |i, seconds, updates| MetricsRow { iteration: i, train_seconds: seconds, updates: Some(updates), ..Default::default() };
        let extra = || Extra { learned_reward_std: 0.0, evaluation: None, policy_lag: None };
        log.write(&row(1, 2.0, 100), extra()).unwrap();
        log.write(&row(2, 6.0, 300), extra()).unwrap();
        log.set_baseline(0, 6.0);
        log.write(&row(3, 7.0, 350), extra()).unwrap();
        log.write(&MetricsRow { iteration: 4, train_seconds: 8.0, ..Default::default() }, extra()).unwrap();
        let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let column = text.lines().next().unwrap().split(',').position(|c| c == "updates_per_second").unwrap();
        let rates: Vec<&str> = text.lines().skip(1).map(|l| l.split(',').nth(column).unwrap()).collect();
        // 100 in 2 s, 200 in 4 s; after a resume nothing to measure from;
        // an on-policy row has none.
        assert_eq!(rates, ["50.0", "50.0", "", ""], "{text}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
