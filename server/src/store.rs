//! The durable job store: one SQLite file (`<data-dir>/irl.sqlite`, WAL,
//! synchronous writes) holding every job's spec, state, progress and
//! artifact index, and uploaded demonstrations and models stored once each,
//! content-addressed by SHA-256 under `<data-dir>/blobs/`.
//!
//! A restarted server reads it to list finished jobs as they ended and to
//! resume the ones that were queued or running.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rusqlite::{Connection, OptionalExtension, params};
use sha2::{Digest, Sha256};

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    name TEXT NOT NULL,
    algo TEXT NOT NULL,
    env_id TEXT NOT NULL,
    state INTEGER NOT NULL,
    error TEXT NOT NULL,
    spec_toml TEXT NOT NULL,
    demos_sha256 TEXT,
    model_sha256 TEXT,
    progress_json TEXT NOT NULL,
    created_unix_ms INTEGER NOT NULL,
    updated_unix_ms INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS artifacts (
    job_id TEXT NOT NULL REFERENCES jobs(id),
    name TEXT NOT NULL,
    bytes INTEGER NOT NULL,
    sha256 TEXT NOT NULL,
    PRIMARY KEY (job_id, name)
);
CREATE TABLE IF NOT EXISTS blobs (
    sha256 TEXT PRIMARY KEY,
    bytes INTEGER NOT NULL
);
";

use crate::record::{JobProgress, JobRecord, JobState};

/// A job as the store keeps it.
pub(crate) struct StoredJob {
    pub(crate) record: JobRecord,
    pub(crate) demos_sha256: Option<String>,
    pub(crate) model_sha256: Option<String>,
}

/// Why the store could not be read or written.
#[derive(Debug, thiserror::Error)]
pub(crate) enum StoreError {
    #[error("job store: {0}")]
    Db(#[from] rusqlite::Error),
    #[error("{}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
    /// A stored upload whose bytes no longer match their digest.
    #[error("{}: its contents no longer match their SHA-256", path.display())]
    Corrupt { path: PathBuf },
    #[error("job store: job {job_id} has state {state}, which no version of irl writes")]
    BadState { job_id: String, state: i32 },
    #[error(
        "{}: the job store is empty (0 bytes) while {jobs} job directories are in {}: it was truncated or lost; \
         restore it from a backup, or move the jobs directory aside to start afresh",
        path.display(),
        jobs_dir.display()
    )]
    Lost { path: PathBuf, jobs_dir: PathBuf, jobs: usize },
    #[error("--data-dir: {0}")]
    Locked(#[from] irl_plumbing::lock::LockError),
}

fn io_error(path: &Path) -> impl FnOnce(std::io::Error) -> StoreError + '_ {
    move |source| StoreError::Io { path: path.to_path_buf(), source }
}

pub(crate) struct Store {
    db: Mutex<Connection>,
    blob_dir: PathBuf,
}

fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

pub(crate) type Result<T> = std::result::Result<T, StoreError>;

impl Store {
    /// Opens (creating if needed) the store of `data_dir`.
    pub(crate) fn open(data_dir: &Path) -> Result<Self> {
        let blob_dir = data_dir.join("blobs");
        std::fs::create_dir_all(&blob_dir).map_err(io_error(&blob_dir))?;
        let path = data_dir.join("irl.sqlite");
        // SQLite takes a 0-byte file for a new, empty database: opened so,
        // every job of the directory would silently vanish from the list.
        if std::fs::metadata(&path).is_ok_and(|m| m.len() == 0) {
            let jobs_dir = data_dir.join("jobs");
            let jobs = std::fs::read_dir(&jobs_dir)
                .into_iter()
                .flatten()
                .flatten()
                .filter(|e| e.file_name().to_str().is_some_and(|n| n.starts_with("job-")))
                .count();
            if jobs > 0 {
                return Err(StoreError::Lost { path, jobs_dir, jobs });
            }
        }
        let db = Connection::open(&path)?;
        // WAL: readers never wait for the writer; FULL: a committed state
        // change survives a crash of the machine, not only of the process.
        db.execute_batch("PRAGMA journal_mode = WAL; PRAGMA synchronous = FULL; PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 5000;")?;
        db.execute_batch(SCHEMA)?;
        Ok(Self { db: Mutex::new(db), blob_dir })
    }

    fn db(&self) -> std::sync::MutexGuard<'_, Connection> {
        self.db.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stores `bytes` once under their SHA-256 (written atomically, then
    /// indexed); returns the hex digest. A stored copy that no longer
    /// matches its digest (a bit flipped on disk, a truncated file) is
    /// written again: the job about to use it must resume from good bytes.
    /// (The tests' way: uploads come as files, [`Store::put_blob_file`].)
    #[cfg(test)]
    pub(crate) fn put_blob(&self, bytes: &[u8]) -> Result<String> {
        let digest = hex(&Sha256::digest(bytes));
        let path = self.blob_path(&digest);
        if self.blob_file(&digest).is_err() {
            irl_core::write_atomically(&path, bytes).map_err(io_error(&path))?;
        }
        self.db().execute("INSERT OR IGNORE INTO blobs (sha256, bytes) VALUES (?1, ?2)", params![digest, bytes.len() as i64])?;
        Ok(digest)
    }

    /// Stores an upload received into the file `upload` (`len` bytes,
    /// hashed as they came: `sha256`): linked into the blobs, not read (a
    /// blob already there and intact is kept).
    pub(crate) fn put_blob_file(&self, upload: &Path, sha256: &str, len: u64) -> Result<String> {
        let path = self.blob_path(sha256);
        if self.blob_file(sha256).is_err() {
            let dir = path.parent().unwrap_or(&self.blob_dir);
            std::fs::create_dir_all(dir).map_err(io_error(dir))?;
            link_or_copy(upload, &path).map_err(io_error(&path))?;
        }
        self.db().execute("INSERT OR IGNORE INTO blobs (sha256, bytes) VALUES (?1, ?2)", params![sha256, len as i64])?;
        Ok(sha256.to_string())
    }

    /// The bytes stored under `digest`, checked against it.
    pub(crate) fn blob(&self, digest: &str) -> Result<Vec<u8>> {
        let path = self.blob_path(digest);
        let bytes = std::fs::read(&path).map_err(io_error(&path))?;
        if hex(&Sha256::digest(&bytes)) != digest {
            return Err(StoreError::Corrupt { path });
        }
        Ok(bytes)
    }

    /// The file of the blob `digest`, its contents checked against it as
    /// they are read (a few KB at a time: a resumed job's demos are then
    /// parsed from the file, never held whole).
    pub(crate) fn blob_file(&self, digest: &str) -> Result<PathBuf> {
        let path = self.blob_path(digest);
        let mut hasher = Sha256::new();
        std::fs::File::open(&path).and_then(|mut f| std::io::copy(&mut f, &mut hasher)).map_err(io_error(&path))?;
        if hex(&hasher.finalize()) != digest {
            return Err(StoreError::Corrupt { path });
        }
        Ok(path)
    }

    fn blob_path(&self, digest: &str) -> PathBuf {
        self.blob_dir.join(&digest[..2.min(digest.len())]).join(digest)
    }

    pub(crate) fn insert_job(&self, info: &JobRecord, demos_sha256: Option<&str>, model_sha256: Option<&str>) -> Result<()> {
        let progress = serde_json::to_string(&info.progress).expect("progress serializes");
        self.db()
            .execute(
                "INSERT INTO jobs (id, name, algo, env_id, state, error, spec_toml, demos_sha256, model_sha256, progress_json, created_unix_ms, updated_unix_ms)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
                params![
                    info.job_id,
                    info.name,
                    info.algo,
                    info.env_id,
                    info.state.to_wire(),
                    info.error,
                    info.spec_toml,
                    demos_sha256,
                    model_sha256,
                    progress,
                    info.created_unix_ms,
                    now_ms()
                ],
            )
            ?;
        Ok(())
    }

    /// Records a job's state, error and progress.
    pub(crate) fn update_job(&self, info: &JobRecord) -> Result<()> {
        let progress = serde_json::to_string(&info.progress).expect("progress serializes");
        self.db().execute(
            "UPDATE jobs SET state = ?2, error = ?3, progress_json = ?4, updated_unix_ms = ?5 WHERE id = ?1",
            params![info.job_id, info.state.to_wire(), info.error, progress, now_ms()],
        )?;
        Ok(())
    }

    /// Indexes the files at the top of a finished job's directory (name,
    /// size, SHA-256), replacing any earlier index of the job.
    pub(crate) fn index_artifacts(&self, job_id: &str, dir: &Path) -> Result<()> {
        let mut rows = Vec::new();
        for name in artifact_files(dir)? {
            let path = dir.join(&name);
            let bytes = std::fs::read(&path).map_err(io_error(&path))?;
            rows.push((name, bytes.len() as i64, hex(&Sha256::digest(&bytes))));
        }
        let mut db = self.db();
        let tx = db.transaction()?;
        tx.execute("DELETE FROM artifacts WHERE job_id = ?1", params![job_id])?;
        for (name, bytes, digest) in rows {
            tx.execute(
                "INSERT INTO artifacts (job_id, name, bytes, sha256) VALUES (?1, ?2, ?3, ?4)",
                params![job_id, name, bytes, digest],
            )?;
        }
        Ok(tx.commit()?)
    }

    /// A finished job's indexed artifacts (name, SHA-256), in name order.
    pub(crate) fn artifacts(&self, job_id: &str) -> Result<Vec<(String, String)>> {
        let db = self.db();
        let mut stmt = db.prepare("SELECT name, sha256 FROM artifacts WHERE job_id = ?1 ORDER BY name")?;
        let rows = stmt.query_map(params![job_id], |row| Ok((row.get(0)?, row.get(1)?)))?;
        Ok(rows.collect::<rusqlite::Result<Vec<(String, String)>>>()?)
    }

    /// Every job, in id order.
    pub(crate) fn jobs(&self) -> Result<Vec<StoredJob>> {
        let db = self.db();
        let mut stmt = db.prepare(
            "SELECT id, name, algo, env_id, state, error, spec_toml, progress_json, created_unix_ms, demos_sha256, model_sha256 FROM jobs ORDER BY id",
        )?;
        let rows = stmt.query_map([], |row| {
            let progress: String = row.get(7)?;
            let state: i32 = row.get(4)?;
            let record = JobRecord {
                job_id: row.get(0)?,
                name: row.get(1)?,
                algo: row.get(2)?,
                env_id: row.get(3)?,
                state: JobState::Queued,
                error: row.get(5)?,
                spec_toml: row.get(6)?,
                progress: serde_json::from_str::<JobProgress>(&progress).unwrap_or_default(),
                created_unix_ms: row.get(8)?,
            };
            Ok((state, StoredJob { record, demos_sha256: row.get(9)?, model_sha256: row.get(10)? }))
        })?;
        let mut jobs = Vec::new();
        for row in rows {
            let (state, mut job) = row?;
            job.record.state =
                JobState::from_wire(state).ok_or_else(|| StoreError::BadState { job_id: job.record.job_id.clone(), state })?;
            jobs.push(job);
        }
        Ok(jobs)
    }

    /// The highest job number in the store (0 if none).
    pub(crate) fn highest_job_number(&self) -> Result<u64> {
        let id: Option<String> = self.db().query_row("SELECT MAX(id) FROM jobs", [], |row| row.get(0)).optional()?.flatten();
        Ok(id.and_then(|id| id.strip_prefix("job-")?.parse().ok()).unwrap_or(0))
    }
}

/// The files at the top of a job directory, sorted: its artifacts
/// (checkpoints live in a subdirectory; half-written temporary files are
/// left out).
pub(crate) fn artifact_files(dir: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(io_error(dir))?
        .flatten()
        .filter(|e| e.file_type().map(|t| t.is_file()).unwrap_or(false))
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| !n.contains(".tmp."))
        .collect();
    names.sort();
    Ok(names)
}

/// `src` at `dst`, atomically (a temporary name beside it, then a rename):
/// a hard link where the file system allows one (no bytes copied), else a
/// copy, which the kernel makes (`std::fs::copy`) without the bytes passing
/// through this process's memory.
pub(crate) fn link_or_copy(src: &Path, dst: &Path) -> std::io::Result<()> {
    use std::sync::atomic::{AtomicU64, Ordering};
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let tmp = dst.with_extension(format!("tmp.{}.{}", std::process::id(), NEXT.fetch_add(1, Ordering::Relaxed)));
    if std::fs::hard_link(src, &tmp).is_err() {
        std::fs::copy(src, &tmp).and_then(|_| std::fs::File::open(&tmp)?.sync_all()).inspect_err(|_| {
            let _ = std::fs::remove_file(&tmp);
        })?;
    }
    std::fs::rename(&tmp, dst).inspect_err(|_| {
        let _ = std::fs::remove_file(&tmp);
    })
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn jobs_blobs_and_artifacts_survive_reopening() {
        let dir = std::env::temp_dir().join(format!("irl-store-test-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("job")).unwrap();
        std::fs::write(dir.join("job/summary.json"), b"{}").unwrap();
        {
            let store = Store::open(&dir).unwrap();
            let digest = store.put_blob(b"demos").unwrap();
            assert_eq!(store.put_blob(b"demos").unwrap(), digest, "the same bytes are stored once");
            assert_eq!(digest, "03bf7ed2e567521c28537c6098fdc329de9be921551984e4724d0ffb0a5dcb77");
            let mut info = JobRecord {
                job_id: "job-000007".into(),
                name: "n".into(),
                algo: "gail".into(),
                env_id: "CartPole-v1".into(),
                state: JobState::Queued,
                error: String::new(),
                spec_toml: String::new(),
                progress: JobProgress::default(),
                created_unix_ms: 0,
            };
            store.insert_job(&info, Some(&digest), None).unwrap();
            info.state = JobState::Succeeded;
            info.progress.iteration = 12;
            store.update_job(&info).unwrap();
            store.index_artifacts("job-000007", &dir.join("job")).unwrap();
        }
        let store = Store::open(&dir).unwrap();
        let jobs = store.jobs().unwrap();
        assert_eq!(jobs.len(), 1);
        assert_eq!((jobs[0].record.state, jobs[0].record.progress.iteration), (JobState::Succeeded, 12));
        assert_eq!(store.blob(jobs[0].demos_sha256.as_ref().unwrap()).unwrap(), b"demos");
        assert_eq!(store.artifacts("job-000007").unwrap(), vec![("summary.json".to_string(), hex(&Sha256::digest(b"{}")))]);
        assert_eq!(store.highest_job_number().unwrap(), 7);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_damaged_blob_is_repaired_by_the_next_upload_of_its_bytes() {
        let dir = std::env::temp_dir().join(format!("irl-store-repair-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        let store = Store::open(&dir).unwrap();
        let digest = store.put_blob(b"demos").unwrap();
        std::fs::write(store.blob_path(&digest), b"demoz").unwrap();
        assert!(matches!(store.blob(&digest), Err(StoreError::Corrupt { .. })));
        assert_eq!(store.put_blob(b"demos").unwrap(), digest);
        assert_eq!(store.blob(&digest).unwrap(), b"demos");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_empty_store_beside_job_directories_is_refused() {
        let dir = std::env::temp_dir().join(format!("irl-store-lost-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(dir.join("jobs/job-000001")).unwrap();
        std::fs::write(dir.join("irl.sqlite"), b"").unwrap();
        let refused = Store::open(&dir).err().expect("refused").to_string();
        assert!(refused.contains("irl.sqlite") && refused.contains("0 bytes") && refused.contains("1 job directories"), "{refused}");
        // A new data directory (no jobs) starts with an empty file as well.
        std::fs::remove_dir_all(dir.join("jobs")).unwrap();
        assert!(Store::open(&dir).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
