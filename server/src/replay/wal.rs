//! The replay's write-ahead log: every transition an off-policy job accepted, appended to
//! disk as it arrives, so a restarted server rebuilds the replay buffer
//! instead of losing env steps that cost real time.
//!
//! On disk, `<job dir>/replay/000001.log`, `000002.log`, ...: each file is a
//! run of records, each record
//!
//! ```text
//! [payload length: u32 LE][CRC-32C of the payload: u32 LE][payload]
//! ```
//!
//! where the payload is one [`ReplaySegment`] ([`ReplaySegment::encode`]).
//! A file is closed for appends once it passes `file_bytes`; the next
//! record starts a new file. Appends are buffered: [`ReplayLog::sync`]
//! writes and fsyncs them (the caller decides the cadence), so a crash
//! loses at most what came after the last sync.
//!
//! [`ReplayLog::open`] reads every file back in order. A record that is cut
//! short or fails its CRC at the end of the newest file is a torn tail (the
//! crash happened while it was written): the file is truncated there and
//! appends continue. The same in an older file is corruption: the rest of
//! that file is skipped, with a warning, and the count reported. A record
//! whose CRC holds but whose observation or action width is not the job's
//! (a file from another job, or written by a bug) is bad the same way: it
//! is no transition of this job, and the buffer could not hold it.
//!
//! Disk use is bounded by [`ReplayLog::compact`]: whole files whose every
//! transition is older than what the buffer keeps are deleted.

use std::collections::VecDeque;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use tracing::warn;

use super::{ObsLayout, ReplaySegment};

const HEADER: usize = 8;
/// No record is larger: a length past it is a torn or corrupt header, not
/// an allocation to attempt.
const MAX_RECORD_BYTES: usize = 256 << 20;

#[derive(Debug, thiserror::Error)]
pub(crate) enum ReplayLogError {
    #[error("replay log {}: {source}", path.display())]
    Io { path: PathBuf, source: std::io::Error },
}

/// Why the bytes at some offset of a log file are no record of this job.
#[derive(Debug, thiserror::Error, PartialEq)]
pub(crate) enum BadRecord {
    #[error("{0} bytes, short of a header")]
    ShortHeader(usize),
    #[error("length {0} past the {MAX_RECORD_BYTES}-byte limit")]
    TooLong(usize),
    #[error("payload cut short: {got} of {len} bytes")]
    ShortPayload { got: usize, len: usize },
    #[error("CRC mismatch")]
    Crc,
    #[error("undecodable: {0}")]
    Undecodable(#[from] super::DecodeError),
    #[error("a record of {obs_dim}-wide observations and {action_dim}-wide actions, where the job's are {want:?}")]
    Dimensions { obs_dim: u32, action_dim: u32, want: (usize, usize) },
}

/// One log file: its number and the first transition it holds.
#[derive(Clone, Copy, Debug, PartialEq)]
struct LogFile {
    number: u64,
    first_seq: u64,
}

/// Where the log ends after a sync: a checkpoint records it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub(crate) struct LogPosition {
    /// Transitions written and fsynced so far (the next record's `seq`).
    pub(crate) transitions: u64,
    pub(crate) file: u64,
    pub(crate) offset: u64,
}

/// What reading the log back found.
#[derive(Debug, Default)]
pub(crate) struct Recovered {
    /// Every readable record, oldest first.
    pub(crate) segments: Vec<ReplaySegment>,
    /// Bytes cut off the newest file's torn tail.
    pub(crate) torn_bytes: u64,
    /// Records skipped as corrupt in older files.
    pub(crate) corrupt_records: usize,
}

pub(crate) struct ReplayLog {
    dir: PathBuf,
    file_bytes: u64,
    files: VecDeque<LogFile>,
    writer: BufWriter<File>,
    /// Bytes in the current file, buffered ones included.
    written: u64,
    /// The next transition's sequence number.
    next_seq: u64,
    synced: LogPosition,
    /// How records hold observations (a frame's pixels as bytes).
    layout: ObsLayout,
}

/// The observations (in their layout) and the action width of a job's records.
pub(crate) type RecordShape<'a> = (&'a ObsLayout, usize);

impl ReplayLog {
    /// Opens (or creates) the log in `dir` and reads back what it holds of
    /// a job whose records have this `shape`.
    pub(crate) fn open(dir: &Path, file_bytes: u64, shape: RecordShape) -> Result<(Self, Recovered), ReplayLogError> {
        std::fs::create_dir_all(dir).map_err(|source| ReplayLogError::Io { path: dir.to_path_buf(), source })?;
        let numbers = file_numbers(dir)?;
        let mut recovered = Recovered::default();
        let mut files = VecDeque::new();
        let mut end_of_last = 0;
        for (i, &number) in numbers.iter().enumerate() {
            let path = file_path(dir, number);
            let newest = i + 1 == numbers.len();
            let read = read_file(&path, shape)?;
            if let Some(bad) = &read.bad {
                if newest {
                    recovered.torn_bytes = read.file_len - read.good_bytes;
                    warn!(path = %path.display(), offset = read.good_bytes, reason = %bad, "replay log: torn tail cut off");
                    truncate(&path, read.good_bytes)?;
                } else {
                    recovered.corrupt_records += 1;
                    warn!(path = %path.display(), offset = read.good_bytes, reason = %bad, "replay log: corrupt record, rest of file skipped");
                }
            }
            let first_seq = read.segments.first().map(|s| s.seq).unwrap_or_else(|| next_seq(&recovered.segments));
            files.push_back(LogFile { number, first_seq });
            end_of_last = read.good_bytes;
            recovered.segments.extend(read.segments);
        }
        let seq = next_seq(&recovered.segments);
        let number = match files.back() {
            Some(last) => last.number,
            None => {
                files.push_back(LogFile { number: 1, first_seq: 0 });
                1
            }
        };
        let writer = BufWriter::new(open_append(&file_path(dir, number))?);
        let synced = LogPosition { transitions: seq, file: number, offset: end_of_last };
        let layout = shape.0.clone();
        let log = Self { dir: dir.to_path_buf(), file_bytes, files, writer, written: end_of_last, next_seq: seq, synced, layout };
        Ok((log, recovered))
    }

    /// Appends one segment (buffered until the next [`sync`](Self::sync));
    /// gives it its sequence number and returns it.
    pub(crate) fn append(&mut self, segment: &mut ReplaySegment) -> Result<u64, ReplayLogError> {
        if self.written >= self.file_bytes {
            self.start_file()?;
        }
        segment.seq = self.next_seq;
        let payload = segment.encode(&self.layout);
        let mut record = Vec::with_capacity(HEADER + payload.len());
        record.extend_from_slice(&(payload.len() as u32).to_le_bytes());
        record.extend_from_slice(&crc32c::crc32c(&payload).to_le_bytes());
        record.extend_from_slice(&payload);
        let path = self.current_path();
        self.writer.write_all(&record).map_err(|source| ReplayLogError::Io { path, source })?;
        self.written += record.len() as u64;
        self.next_seq += segment.len() as u64;
        Ok(segment.seq)
    }

    /// Writes what is buffered and fsyncs it: everything appended so far
    /// survives a crash from here on.
    pub(crate) fn sync(&mut self) -> Result<LogPosition, ReplayLogError> {
        let path = self.current_path();
        let io = |source| ReplayLogError::Io { path: path.clone(), source };
        self.writer.flush().map_err(io)?;
        self.writer.get_ref().sync_data().map_err(io)?;
        let file = self.files.back().expect("the log always has a current file").number;
        self.synced = LogPosition { transitions: self.next_seq, file, offset: self.written };
        Ok(self.synced)
    }

    /// Where the log ended at the last sync.
    pub(crate) fn synced(&self) -> LogPosition {
        self.synced
    }

    /// Transitions appended so far (synced or not).
    pub(crate) fn transitions(&self) -> u64 {
        self.next_seq
    }

    /// Deletes the files whose transitions all come before `keep_from`
    /// (the oldest transition the buffer still holds); never the current
    /// file. Returns how many were deleted.
    pub(crate) fn compact(&mut self, keep_from: u64) -> Result<usize, ReplayLogError> {
        let mut removed = 0;
        // A file's transitions end where the next file's begin.
        while self.files.len() > 1 && self.files[1].first_seq <= keep_from {
            let old = self.files.pop_front().expect("checked above");
            let path = file_path(&self.dir, old.number);
            std::fs::remove_file(&path).map_err(|source| ReplayLogError::Io { path, source })?;
            removed += 1;
        }
        Ok(removed)
    }

    fn start_file(&mut self) -> Result<(), ReplayLogError> {
        self.sync()?;
        let number = self.files.back().map_or(1, |f| f.number + 1);
        self.writer = BufWriter::new(open_append(&file_path(&self.dir, number))?);
        self.files.push_back(LogFile { number, first_seq: self.next_seq });
        self.written = 0;
        Ok(())
    }

    fn current_path(&self) -> PathBuf {
        file_path(&self.dir, self.files.back().map_or(1, |f| f.number))
    }
}

fn next_seq(segments: &[ReplaySegment]) -> u64 {
    segments.last().map_or(0, |s| s.seq + s.len() as u64)
}

fn file_path(dir: &Path, number: u64) -> PathBuf {
    dir.join(format!("{number:06}.log"))
}

/// The numbers of the log files in `dir`, ascending.
fn file_numbers(dir: &Path) -> Result<Vec<u64>, ReplayLogError> {
    let entries = std::fs::read_dir(dir).map_err(|source| ReplayLogError::Io { path: dir.to_path_buf(), source })?;
    let mut numbers: Vec<u64> =
        entries.filter_map(|e| e.ok()).filter_map(|e| e.file_name().to_str()?.strip_suffix(".log")?.parse().ok()).collect();
    numbers.sort_unstable();
    Ok(numbers)
}

fn open_append(path: &Path) -> Result<File, ReplayLogError> {
    OpenOptions::new().create(true).append(true).open(path).map_err(|source| ReplayLogError::Io { path: path.to_path_buf(), source })
}

fn truncate(path: &Path, len: u64) -> Result<(), ReplayLogError> {
    let io = |source| ReplayLogError::Io { path: path.to_path_buf(), source };
    let file = OpenOptions::new().write(true).open(path).map_err(io)?;
    file.set_len(len).map_err(io)?;
    file.sync_all().map_err(io)
}

/// One file's readable records, and where (and why) reading stopped early.
struct FileRead {
    segments: Vec<ReplaySegment>,
    good_bytes: u64,
    file_len: u64,
    bad: Option<BadRecord>,
}

fn read_file(path: &Path, shape: RecordShape) -> Result<FileRead, ReplayLogError> {
    let mut bytes = Vec::new();
    File::open(path)
        .and_then(|mut f| f.read_to_end(&mut bytes))
        .map_err(|source| ReplayLogError::Io { path: path.to_path_buf(), source })?;
    let (mut segments, mut at, mut bad) = (Vec::new(), 0usize, None);
    while at < bytes.len() {
        match read_record(&bytes[at..], shape) {
            Ok((segment, used)) => {
                segments.push(segment);
                at += used;
            }
            Err(reason) => {
                bad = Some(reason);
                break;
            }
        }
    }
    Ok(FileRead { segments, good_bytes: at as u64, file_len: bytes.len() as u64, bad })
}

/// Decodes the record at the start of `bytes`, of a job whose observations
/// and actions have this `shape`: the segment and the bytes used.
fn read_record(bytes: &[u8], (layout, action_dim): RecordShape) -> Result<(ReplaySegment, usize), BadRecord> {
    let (Some(len), Some(crc)) = (u32_at(bytes, 0), u32_at(bytes, 4)) else {
        return Err(BadRecord::ShortHeader(bytes.len()));
    };
    let len = len as usize;
    if len > MAX_RECORD_BYTES {
        return Err(BadRecord::TooLong(len));
    }
    let Some(payload) = bytes.get(HEADER..HEADER + len) else {
        return Err(BadRecord::ShortPayload { got: bytes.len() - HEADER, len });
    };
    if crc32c::crc32c(payload) != crc {
        return Err(BadRecord::Crc);
    }
    let (obs_dim, record_action_dim) =
        ReplaySegment::header_dims(payload).ok_or(BadRecord::Undecodable(super::DecodeError::Short(payload.len())))?;
    let want = (layout.obs_dim(), action_dim);
    if (obs_dim as usize, record_action_dim as usize) != want {
        return Err(BadRecord::Dimensions { obs_dim, action_dim: record_action_dim, want });
    }
    Ok((ReplaySegment::decode(payload, layout)?, HEADER + len))
}

/// The little-endian u32 at `at`, if `bytes` reach that far.
fn u32_at(bytes: &[u8], at: usize) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(at..at + 4)?.try_into().ok()?))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The test segments' observation and action widths.
    const DIMS: (usize, usize) = (2, 1);

    fn floats() -> ObsLayout {
        ObsLayout::floats(DIMS.0)
    }

    fn segment(len: usize, marker: f32) -> ReplaySegment {
        ReplaySegment {
            seq: 0,
            policy_version: 3,
            env_index: 1,
            obs_dim: 2,
            action_dim: 1,
            observations: (0..len * 2).map(|i| marker + i as f32).collect(),
            final_observation: vec![marker, -marker],
            actions: vec![marker; len],
            env_rewards: vec![1.0; len],
            terminated: marker > 1.5,
            truncated: false,
        }
    }

    fn tempdir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("irl-replay-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        dir
    }

    #[test]
    fn a_record_is_length_crc_payload() {
        let dir = tempdir("framing");
        let (mut log, recovered) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        assert!(recovered.segments.is_empty());
        let mut s = segment(3, 1.0);
        assert_eq!(log.append(&mut s).unwrap(), 0);
        log.sync().unwrap();
        let bytes = std::fs::read(dir.join("000001.log")).unwrap();
        let payload = s.encode(&floats());
        assert_eq!(bytes.len(), 8 + payload.len());
        assert_eq!(&bytes[0..4], &(payload.len() as u32).to_le_bytes());
        assert_eq!(&bytes[4..8], &crc32c::crc32c(&payload).to_le_bytes());
        assert_eq!(&bytes[8..], &payload[..]);
        assert_eq!(ReplaySegment::decode(&payload, &floats()).unwrap(), s);
    }

    #[test]
    fn a_reopened_log_holds_what_was_synced_and_numbers_on() {
        let dir = tempdir("reopen");
        let (mut log, _) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        for marker in [1.0, 2.0] {
            log.append(&mut segment(4, marker)).unwrap();
        }
        assert_eq!(log.sync().unwrap(), LogPosition { transitions: 8, file: 1, offset: log.written });
        drop(log);
        let (mut log, recovered) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        assert_eq!(recovered.segments.iter().map(|s| s.seq).collect::<Vec<_>>(), vec![0, 4]);
        assert_eq!(recovered.segments[1], ReplaySegment { seq: 4, ..segment(4, 2.0) });
        assert_eq!(log.append(&mut segment(2, 1.0)).unwrap(), 8);
        assert_eq!(log.transitions(), 10);
    }

    #[test]
    fn a_torn_tail_is_cut_off_and_appends_go_on_after_the_last_whole_record() {
        let dir = tempdir("torn");
        let (mut log, _) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        log.append(&mut segment(4, 1.0)).unwrap();
        log.append(&mut segment(4, 2.0)).unwrap();
        log.sync().unwrap();
        drop(log);
        // The crash came while the second record was being written.
        let path = dir.join("000001.log");
        let len = std::fs::metadata(&path).unwrap().len();
        let first = (8 + segment(4, 1.0).encode(&floats()).len()) as u64;
        OpenOptions::new().write(true).open(&path).unwrap().set_len(len - 5).unwrap();

        let (mut log, recovered) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        assert_eq!(recovered.segments.len(), 1);
        assert_eq!(recovered.torn_bytes, len - 5 - first);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), first);
        assert_eq!(log.append(&mut segment(1, 3.0)).unwrap(), 4);
        log.sync().unwrap();
        drop(log);
        let (_, recovered) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        assert_eq!(recovered.segments.iter().map(|s| (s.seq, s.len())).collect::<Vec<_>>(), vec![(0, 4), (4, 1)]);
    }

    #[test]
    fn a_flipped_bit_fails_the_crc() {
        let dir = tempdir("bitflip");
        let (mut log, _) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        log.append(&mut segment(4, 1.0)).unwrap();
        log.sync().unwrap();
        drop(log);
        let path = dir.join("000001.log");
        let mut bytes = std::fs::read(&path).unwrap();
        bytes[20] ^= 0x10;
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(read_record(&bytes, (&floats(), DIMS.1)).unwrap_err(), BadRecord::Crc);
        let (_, recovered) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        assert!(recovered.segments.is_empty());
        assert_eq!(recovered.torn_bytes, bytes.len() as u64);
    }

    #[test]
    fn files_rotate_and_compaction_keeps_what_the_buffer_holds() {
        let dir = tempdir("rotate");
        let record = (8 + segment(10, 1.0).encode(&floats()).len()) as u64;
        // Two records per file.
        let (mut log, _) = ReplayLog::open(&dir, 2 * record, (&floats(), DIMS.1)).unwrap();
        for _ in 0..7 {
            log.append(&mut segment(10, 1.0)).unwrap();
        }
        log.sync().unwrap();
        assert_eq!(file_numbers(&dir).unwrap(), vec![1, 2, 3, 4]);
        // The buffer keeps transitions 35..70: file 1 (0..20) goes, file 2
        // (20..40) still holds 35..40.
        assert_eq!(log.compact(35).unwrap(), 1);
        assert_eq!(file_numbers(&dir).unwrap(), vec![2, 3, 4]);
        assert_eq!(log.compact(1_000).unwrap(), 2, "the current file always stays");
        drop(log);
        let (log, recovered) = ReplayLog::open(&dir, 2 * record, (&floats(), DIMS.1)).unwrap();
        assert_eq!(recovered.segments.iter().map(|s| s.seq).collect::<Vec<_>>(), vec![60]);
        assert_eq!(log.transitions(), 70);
    }

    #[test]
    fn a_corrupt_record_in_an_older_file_skips_the_rest_of_that_file_only() {
        let dir = tempdir("corrupt");
        let record = (8 + segment(10, 1.0).encode(&floats()).len()) as u64;
        let (mut log, _) = ReplayLog::open(&dir, 2 * record, (&floats(), DIMS.1)).unwrap();
        for _ in 0..4 {
            log.append(&mut segment(10, 1.0)).unwrap();
        }
        log.sync().unwrap();
        drop(log);
        let path = dir.join("000001.log");
        let mut bytes = std::fs::read(&path).unwrap();
        let at = record as usize + 12;
        bytes[at] ^= 1;
        std::fs::write(&path, &bytes).unwrap();
        let (_, recovered) = ReplayLog::open(&dir, 2 * record, (&floats(), DIMS.1)).unwrap();
        assert_eq!(recovered.segments.iter().map(|s| s.seq).collect::<Vec<_>>(), vec![0, 20, 30]);
        assert_eq!(recovered.corrupt_records, 1);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), bytes.len() as u64, "an older file is not truncated");
    }

    #[test]
    fn a_sound_record_of_another_jobs_dimensions_is_bad_as_a_corrupt_one_is() {
        let dir = tempdir("dimensions");
        let (mut log, _) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        log.append(&mut segment(4, 1.0)).unwrap();
        // CRC-valid, and decodable, but 3-wide observations: not this job's.
        let mut wide = ReplaySegment { obs_dim: 3, observations: vec![0.5; 12], final_observation: vec![0.5; 3], ..segment(4, 2.0) };
        log.append(&mut wide).unwrap();
        log.append(&mut segment(2, 1.0)).unwrap();
        log.sync().unwrap();
        drop(log);
        let path = dir.join("000001.log");
        let bytes = std::fs::read(&path).unwrap();
        let first = 8 + segment(4, 1.0).encode(&floats()).len();
        let e = read_record(&bytes[first..], (&floats(), DIMS.1)).unwrap_err();
        assert_eq!(e, BadRecord::Dimensions { obs_dim: 3, action_dim: 1, want: DIMS });
        // In the newest file, as a torn tail: cut there, appends go on.
        let (mut log, recovered) = ReplayLog::open(&dir, 1 << 20, (&floats(), DIMS.1)).unwrap();
        assert_eq!(recovered.segments.iter().map(|s| (s.seq, s.len())).collect::<Vec<_>>(), vec![(0, 4)]);
        assert_eq!(std::fs::metadata(&path).unwrap().len(), first as u64);
        assert_eq!(log.append(&mut segment(1, 3.0)).unwrap(), 4);
        // And the buffer takes every recovered segment without a panic.
        let mut buffer = super::super::ReplayBuffer::new(16, DIMS.0, DIMS.1);
        recovered.segments.iter().for_each(|s| buffer.push(s));
        assert_eq!(buffer.len(), 4);
    }

    #[test]
    fn frames_are_logged_a_byte_a_pixel_and_read_back_after_a_crash() {
        use std::collections::BTreeMap;

        use irl_core::Space;
        // Dict{camera: 4x4x3 bytes, state: 1 float}: 49 numbers, 52 bytes.
        let spaces =
            BTreeMap::from([("camera".to_string(), Space::image(4, 4, 3)), ("state".to_string(), Space::uniform_box(1, -1.0, 1.0))]);
        let layout = ObsLayout::of(&Space::Dict { spaces });
        let observation = |t: usize| -> Vec<f32> { (0..48).map(|i| ((i * 5 + t * 17) % 256) as f32).chain([-0.25 * t as f32]).collect() };
        let mut segment = ReplaySegment {
            obs_dim: 49,
            observations: (0..3).flat_map(observation).collect(),
            final_observation: observation(3),
            ..segment(3, 1.0)
        };
        let dir = tempdir("frames");
        let (mut log, _) = ReplayLog::open(&dir, 1 << 20, (&layout, 1)).unwrap();
        log.append(&mut segment).unwrap();
        log.sync().unwrap();
        // Killed here: nothing but the synced file survives.
        std::mem::forget(log);
        let file = std::fs::metadata(dir.join("000001.log")).unwrap().len() as usize;
        assert_eq!(file, 8 + 33 + 4 * 52 + 4 * (3 + 3), "four observations of 48 bytes and a float");
        let (_, recovered) = ReplayLog::open(&dir, 1 << 20, (&layout, 1)).unwrap();
        assert_eq!(recovered.segments, vec![segment]);
    }
}
