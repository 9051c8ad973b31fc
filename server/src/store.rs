//! The durable job store: one SQLite file (`<data-dir>/irl.sqlite`, WAL,
//! synchronous writes) holding every job's spec, state, progress and
//! artifact index, and uploaded demonstrations and models stored once each,
//! content-addressed by SHA-256 under `<data-dir>/blobs/`.
//!
//! A restarted server reads it to list finished jobs as they ended and to
//! resume the ones that were queued or running.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use irl_proto::v1 as pb;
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

/// A job as the store keeps it.
pub struct StoredJob {
    pub info: pb::JobInfo,
    pub demos_sha256: Option<String>,
    pub model_sha256: Option<String>,
}

pub struct Store {
    db: Mutex<Connection>,
    blob_dir: PathBuf,
}

fn now_ms() -> i64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}

pub type Result<T> = std::result::Result<T, String>;

fn db_err(e: rusqlite::Error) -> String {
    format!("job store: {e}")
}

impl Store {
    /// Opens (creating if needed) the store of `data_dir`.
    pub fn open(data_dir: &Path) -> Result<Self> {
        let blob_dir = data_dir.join("blobs");
        std::fs::create_dir_all(&blob_dir).map_err(|e| format!("{}: {e}", blob_dir.display()))?;
        let path = data_dir.join("irl.sqlite");
        let db = Connection::open(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        // WAL: readers never wait for the writer; FULL: a committed state
        // change survives a crash of the machine, not only of the process.
        db.execute_batch("PRAGMA journal_mode = WAL; PRAGMA synchronous = FULL; PRAGMA foreign_keys = ON; PRAGMA busy_timeout = 5000;")
            .map_err(db_err)?;
        db.execute_batch(SCHEMA).map_err(db_err)?;
        Ok(Self { db: Mutex::new(db), blob_dir })
    }

    fn db(&self) -> std::sync::MutexGuard<'_, Connection> {
        self.db.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Stores `bytes` once under their SHA-256 (written atomically, then
    /// indexed); returns the hex digest.
    pub fn put_blob(&self, bytes: &[u8]) -> Result<String> {
        let digest = hex(&Sha256::digest(bytes));
        let path = self.blob_path(&digest);
        if !path.exists() {
            irl_core::write_atomically(&path, bytes).map_err(|e| format!("{}: {e}", path.display()))?;
        }
        self.db()
            .execute("INSERT OR IGNORE INTO blobs (sha256, bytes) VALUES (?1, ?2)", params![digest, bytes.len() as i64])
            .map_err(db_err)?;
        Ok(digest)
    }

    /// The bytes stored under `digest`, checked against it.
    pub fn blob(&self, digest: &str) -> Result<Vec<u8>> {
        let path = self.blob_path(digest);
        let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        if hex(&Sha256::digest(&bytes)) != digest {
            return Err(format!("{}: its contents no longer match their SHA-256", path.display()));
        }
        Ok(bytes)
    }

    fn blob_path(&self, digest: &str) -> PathBuf {
        self.blob_dir.join(&digest[..2.min(digest.len())]).join(digest)
    }

    pub fn insert_job(&self, info: &pb::JobInfo, demos_sha256: Option<&str>, model_sha256: Option<&str>) -> Result<()> {
        let progress = serde_json::to_string(&info.progress.clone().unwrap_or_default()).expect("progress serializes");
        self.db()
            .execute(
                "INSERT INTO jobs (id, name, algo, env_id, state, error, spec_toml, demos_sha256, model_sha256, progress_json, created_unix_ms, updated_unix_ms)
                 VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, ?8, ?9, ?10, ?11, ?12)",
                params![info.job_id, info.name, info.algo, info.env_id, info.state, info.error, info.spec_toml, demos_sha256, model_sha256, progress, info.created_unix_ms, now_ms()],
            )
            .map_err(db_err)?;
        Ok(())
    }

    /// Records a job's state, error and progress.
    pub fn update_job(&self, info: &pb::JobInfo) -> Result<()> {
        let progress = serde_json::to_string(&info.progress.clone().unwrap_or_default()).expect("progress serializes");
        self.db()
            .execute(
                "UPDATE jobs SET state = ?2, error = ?3, progress_json = ?4, updated_unix_ms = ?5 WHERE id = ?1",
                params![info.job_id, info.state, info.error, progress, now_ms()],
            )
            .map_err(db_err)?;
        Ok(())
    }

    /// Indexes the files at the top of a finished job's directory (name,
    /// size, SHA-256), replacing any earlier index of the job.
    pub fn index_artifacts(&self, job_id: &str, dir: &Path) -> Result<()> {
        let mut rows = Vec::new();
        for name in artifact_files(dir)? {
            let bytes = std::fs::read(dir.join(&name)).map_err(|e| format!("{name}: {e}"))?;
            rows.push((name, bytes.len() as i64, hex(&Sha256::digest(&bytes))));
        }
        let mut db = self.db();
        let tx = db.transaction().map_err(db_err)?;
        tx.execute("DELETE FROM artifacts WHERE job_id = ?1", params![job_id]).map_err(db_err)?;
        for (name, bytes, digest) in rows {
            tx.execute("INSERT INTO artifacts (job_id, name, bytes, sha256) VALUES (?1, ?2, ?3, ?4)", params![job_id, name, bytes, digest])
                .map_err(db_err)?;
        }
        tx.commit().map_err(db_err)
    }

    /// A finished job's indexed artifact names, in order.
    pub fn artifacts(&self, job_id: &str) -> Result<Vec<String>> {
        let db = self.db();
        let mut stmt = db.prepare("SELECT name FROM artifacts WHERE job_id = ?1 ORDER BY name").map_err(db_err)?;
        let names = stmt
            .query_map(params![job_id], |row| row.get(0))
            .map_err(db_err)?
            .collect::<rusqlite::Result<Vec<String>>>()
            .map_err(db_err)?;
        Ok(names)
    }

    /// Every job, in id order.
    pub fn jobs(&self) -> Result<Vec<StoredJob>> {
        let db = self.db();
        let mut stmt = db
            .prepare("SELECT id, name, algo, env_id, state, error, spec_toml, progress_json, created_unix_ms, demos_sha256, model_sha256 FROM jobs ORDER BY id")
            .map_err(db_err)?;
        let rows = stmt
            .query_map([], |row| {
                let progress: String = row.get(7)?;
                Ok(StoredJob {
                    info: pb::JobInfo {
                        job_id: row.get(0)?,
                        name: row.get(1)?,
                        algo: row.get(2)?,
                        env_id: row.get(3)?,
                        state: row.get(4)?,
                        error: row.get(5)?,
                        spec_toml: row.get(6)?,
                        progress: Some(serde_json::from_str(&progress).unwrap_or_default()),
                        created_unix_ms: row.get(8)?,
                    },
                    demos_sha256: row.get(9)?,
                    model_sha256: row.get(10)?,
                })
            })
            .map_err(db_err)?;
        rows.collect::<rusqlite::Result<Vec<_>>>().map_err(db_err)
    }

    /// The highest job number in the store (0 if none).
    pub fn highest_job_number(&self) -> Result<u64> {
        let id: Option<String> =
            self.db().query_row("SELECT MAX(id) FROM jobs", [], |row| row.get(0)).optional().map_err(db_err)?.flatten();
        Ok(id.and_then(|id| id.strip_prefix("job-")?.parse().ok()).unwrap_or(0))
    }
}

/// The files at the top of a job directory, sorted: its artifacts
/// (checkpoints live in a subdirectory; half-written temporary files are
/// left out).
pub fn artifact_files(dir: &Path) -> Result<Vec<String>> {
    let mut names: Vec<String> = std::fs::read_dir(dir)
        .map_err(|e| format!("{}: {e}", dir.display()))?
        .flatten()
        .filter(|e| e.file_type().map(|t| t.is_file()).unwrap_or(false))
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| !n.contains(".tmp."))
        .collect();
    names.sort();
    Ok(names)
}

fn hex(bytes: &[u8]) -> String {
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
            let mut info = pb::JobInfo { job_id: "job-000007".into(), name: "n".into(), state: 1, ..Default::default() };
            store.insert_job(&info, Some(&digest), None).unwrap();
            info.state = 3;
            info.progress = Some(pb::Progress { iteration: 12, ..Default::default() });
            store.update_job(&info).unwrap();
            store.index_artifacts("job-000007", &dir.join("job")).unwrap();
        }
        let store = Store::open(&dir).unwrap();
        let jobs = store.jobs().unwrap();
        assert_eq!(jobs.len(), 1);
        assert_eq!((jobs[0].info.state, jobs[0].info.progress.as_ref().unwrap().iteration), (3, 12));
        assert_eq!(store.blob(jobs[0].demos_sha256.as_ref().unwrap()).unwrap(), b"demos");
        assert_eq!(store.artifacts("job-000007").unwrap(), vec!["summary.json".to_string()]);
        assert_eq!(store.highest_job_number().unwrap(), 7);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
