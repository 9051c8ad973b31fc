//! TensorBoard event files, written next to a job's metrics.csv so a stock
//! `tensorboard --logdir` shows its curves (and `irl export` carries them).
//!
//! The format is TFRecord: each record is its length (u64 LE), the masked
//! CRC-32C of those 8 bytes, the payload, and the masked CRC-32C of the
//! payload; each payload is a serialized `tensorflow.Event` protobuf. The
//! first event gives the file version; every later one is a `Summary` of
//! scalar values at one step (here the job's env steps, as RL libraries
//! plot them). Only the few protobuf fields this needs are declared.

use std::io::Write;
use std::path::{Path, PathBuf};

use prost::Message;

#[derive(Clone, PartialEq, prost::Message)]
struct Event {
    #[prost(double, tag = "1")]
    wall_time: f64,
    #[prost(int64, tag = "2")]
    step: i64,
    #[prost(oneof = "What", tags = "3, 5")]
    what: Option<What>,
}

#[derive(Clone, PartialEq, prost::Oneof)]
enum What {
    #[prost(string, tag = "3")]
    FileVersion(String),
    #[prost(message, tag = "5")]
    Summary(Summary),
}

#[derive(Clone, PartialEq, prost::Message)]
struct Summary {
    #[prost(message, repeated, tag = "1")]
    value: Vec<SummaryValue>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct SummaryValue {
    #[prost(string, tag = "1")]
    tag: String,
    /// A oneof member in TensorFlow's proto: optional here so that 0.0 is
    /// still written (a plain proto3 float would drop it).
    #[prost(float, optional, tag = "2")]
    simple_value: Option<f32>,
}

/// TFRecord's CRC mask (a rotation and an offset, so that CRCs of data
/// holding CRCs stay well spread).
fn masked_crc(bytes: &[u8]) -> u32 {
    let crc = crc32c::crc32c(bytes);
    crc.rotate_right(15).wrapping_add(0xa282_ead8)
}

fn record(payload: &[u8]) -> Vec<u8> {
    let len = (payload.len() as u64).to_le_bytes();
    let mut out = Vec::with_capacity(payload.len() + 16);
    out.extend_from_slice(&len);
    out.extend_from_slice(&masked_crc(&len).to_le_bytes());
    out.extend_from_slice(payload);
    out.extend_from_slice(&masked_crc(payload).to_le_bytes());
    out
}

/// The payloads of a file's records, up to the first torn or damaged one
/// (a crash mid-write leaves at most one).
fn payloads(bytes: &[u8]) -> Vec<&[u8]> {
    let mut found = Vec::new();
    let mut rest = bytes;
    while rest.len() >= 12 {
        let len = u64::from_le_bytes(rest[..8].try_into().expect("8 bytes"));
        let Some(end) = usize::try_from(len).ok().and_then(|len| len.checked_add(16)).filter(|end| *end <= rest.len()) else { break };
        let payload = &rest[12..end - 4];
        if masked_crc(&rest[..8]).to_le_bytes() != rest[8..12] || masked_crc(payload).to_le_bytes() != rest[end - 4..end] {
            break;
        }
        found.push(payload);
        rest = &rest[end..];
    }
    found
}

/// A resumed job's event files cut back to the checkpoint it resumed
/// from (`last_step` env steps), as metrics.csv is: the steps after it are
/// trained again, and would otherwise be drawn twice.
pub(crate) fn cut_back(dir: &Path, last_step: u64) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)?.flatten() {
        let is_events = entry.file_name().to_str().is_some_and(|n| n.starts_with("events.out.tfevents.") && !n.contains(".tmp."));
        if !is_events {
            continue;
        }
        let bytes = std::fs::read(entry.path())?;
        let mut kept = Vec::with_capacity(bytes.len());
        for payload in payloads(&bytes) {
            if Event::decode(payload).is_ok_and(|e| e.step as u64 <= last_step) {
                kept.extend_from_slice(&record(payload));
            }
        }
        if kept.len() != bytes.len() {
            irl_core::write_atomically(&entry.path(), &kept)?;
        }
    }
    Ok(())
}

/// The steps of every event in a file (for tests).
#[cfg(test)]
pub(crate) fn steps_in(path: &Path) -> Vec<i64> {
    let bytes = std::fs::read(path).unwrap();
    payloads(&bytes).iter().map(|p| Event::decode(*p).unwrap().step).collect()
}

fn now() -> f64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map(|d| d.as_secs_f64()).unwrap_or(0.0)
}

/// One job's event file.
pub(crate) struct EventWriter {
    file: std::fs::File,
    path: PathBuf,
}

impl EventWriter {
    /// Creates `events.out.tfevents.<unix time>.<host>.<pid>` in `dir` (a
    /// resumed job starts a new file; TensorBoard reads all of them).
    pub(crate) fn create(dir: &Path) -> std::io::Result<Self> {
        let host = irl_core::host_name().unwrap_or_else(|| "irl".into());
        let path = dir.join(format!("events.out.tfevents.{}.{host}.{}", now() as u64, std::process::id()));
        let file = std::fs::OpenOptions::new().create(true).append(true).open(&path)?;
        let mut writer = Self { file, path };
        writer.write(Event { wall_time: now(), step: 0, what: Some(What::FileVersion("brain.Event:2".into())) })?;
        Ok(writer)
    }

    pub(crate) fn path(&self) -> &Path {
        &self.path
    }

    fn write(&mut self, event: Event) -> std::io::Result<()> {
        self.file.write_all(&record(&event.encode_to_vec()))
    }

    /// Scalars at `step`; non-finite values are left out (TensorBoard draws
    /// them as gaps anyway).
    pub(crate) fn scalars(&mut self, step: u64, values: &[(&str, f64)]) -> std::io::Result<()> {
        let value = values
            .iter()
            .filter(|(_, v)| v.is_finite())
            .map(|(tag, v)| SummaryValue { tag: tag.to_string(), simple_value: Some(*v as f32) })
            .collect();
        self.write(Event { wall_time: now(), step: step as i64, what: Some(What::Summary(Summary { value })) })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc32c_and_its_mask_match_known_values() {
        // CRC-32C check value (RFC 3720's "123456789").
        assert_eq!(crc32c::crc32c(b"123456789"), 0xE306_9283);
        // The mask, by hand: rotr(0xE3069283, 15) = 0x2507C60D; + 0xA282EAD8.
        assert_eq!(masked_crc(b"123456789"), 0x2507_C60Du32.wrapping_add(0xA282_EAD8));
    }

    #[test]
    fn records_frame_the_payload_with_both_crcs() {
        let r = record(b"abc");
        assert_eq!(&r[..8], &3u64.to_le_bytes());
        assert_eq!(&r[8..12], &masked_crc(&3u64.to_le_bytes()).to_le_bytes());
        assert_eq!(&r[12..15], b"abc");
        assert_eq!(&r[15..], &masked_crc(b"abc").to_le_bytes());
    }

    #[test]
    fn cutting_back_keeps_the_steps_up_to_the_checkpoint() {
        let dir = std::env::temp_dir().join(format!("irl-tb-cut-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let mut writer = EventWriter::create(&dir).unwrap();
        for step in [100, 200, 300] {
            writer.scalars(step, &[("return", step as f64)]).unwrap();
        }
        let path = writer.path().to_path_buf();
        drop(writer);
        // A torn last record, as a crash leaves it.
        let mut torn = std::fs::read(&path).unwrap();
        torn.extend_from_slice(&record(b"xyz")[..9]);
        std::fs::write(&path, torn).unwrap();
        cut_back(&dir, 200).unwrap();
        assert_eq!(steps_in(&path), [0, 100, 200], "the file-version event, then the steps up to 200");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_zero_scalar_is_still_written() {
        let v = SummaryValue { tag: "t".into(), simple_value: Some(0.0) };
        let back = SummaryValue::decode(v.encode_to_vec().as_slice()).unwrap();
        assert_eq!(back.simple_value, Some(0.0));
    }
}
