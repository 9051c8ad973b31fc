//! Observations packed in their own types, for the wire and the replay's
//! log: float columns as little-endian f32, a uint8 frame's pixels a byte
//! each ([`ObsLayout`]), optionally compressed with zstd ([`Codec`]).
//!
//! A packed run of observations is the observations one after another,
//! each its columns in flat order, each column in its part's type.

use crate::space::{Dtype, Space};

/// Which columns of the flat observation are bytes: runs of columns in
/// flat order, each float32 or uint8.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ObsLayout {
    runs: Vec<(usize, bool)>,
    /// Float columns in all.
    pub float_width: usize,
    /// Byte columns in all.
    pub byte_width: usize,
}

impl ObsLayout {
    /// `obs_dim` float columns: a vector observation's.
    pub fn floats(obs_dim: usize) -> Self {
        Self { runs: vec![(obs_dim, false)], float_width: obs_dim, byte_width: 0 }
    }

    /// The layout of `space`'s flat form: its uint8 boxes are bytes.
    pub fn of(space: &Space) -> Self {
        let mut layout = Self { runs: Vec::new(), float_width: 0, byte_width: 0 };
        for (_, part) in space.parts() {
            let bytes = matches!(part, Space::Box { dtype: Dtype::Uint8, .. });
            let len = part.flat_dim();
            match layout.runs.last_mut() {
                Some((run, kind)) if *kind == bytes => *run += len,
                _ => layout.runs.push((len, bytes)),
            }
            if bytes {
                layout.byte_width += len;
            } else {
                layout.float_width += len;
            }
        }
        layout
    }

    /// The runs of columns in flat order: each one's width, and whether
    /// it is bytes.
    pub fn runs(&self) -> &[(usize, bool)] {
        &self.runs
    }

    /// Width of the flat observation.
    pub fn obs_dim(&self) -> usize {
        self.float_width + self.byte_width
    }

    /// Bytes one observation takes: 1 a uint8 column, 4 a float one.
    pub fn bytes_per_observation(&self) -> usize {
        self.byte_width + 4 * self.float_width
    }

    /// Appends `values` (whole observations) in this layout: floats as
    /// little-endian f32, byte columns as one byte each (rounded and
    /// clamped to 0..=255).
    pub fn encode_into(&self, values: &[f32], out: &mut Vec<u8>) {
        for observation in values.chunks_exact(self.obs_dim().max(1)) {
            let mut at = 0;
            for &(len, bytes) in &self.runs {
                let run = &observation[at..at + len];
                if bytes {
                    out.extend(run.iter().map(|v| to_byte(*v)));
                } else {
                    run.iter().for_each(|v| out.extend_from_slice(&v.to_le_bytes()));
                }
                at += len;
            }
        }
    }

    /// `count` observations read back from what [`Self::encode_into`]
    /// wrote; `bytes` holds exactly `count * bytes_per_observation()`.
    pub fn decode(&self, bytes: &[u8], count: usize) -> Vec<f32> {
        let mut out = Vec::with_capacity(count * self.obs_dim());
        let mut at = 0;
        for _ in 0..count {
            for &(len, is_bytes) in &self.runs {
                if is_bytes {
                    out.extend(bytes[at..at + len].iter().map(|b| f32::from(*b)));
                    at += len;
                } else {
                    let floats = bytes[at..at + 4 * len].chunks_exact(4);
                    out.extend(floats.map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))));
                    at += 4 * len;
                }
            }
        }
        out
    }
}

/// A pixel's byte: rounded, clamped to 0..=255.
pub fn to_byte(value: f32) -> u8 {
    value.round().clamp(0.0, 255.0) as u8
}

impl ObsLayout {
    /// Whether some column is a byte (a camera frame's): only then is
    /// packing worth it.
    pub fn has_bytes(&self) -> bool {
        self.byte_width > 0
    }
}

/// How a packed run is compressed on the wire, agreed in the worker's
/// hello: the worker offers what it can write, the server's welcome names
/// the one to use.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Codec {
    /// As packed.
    #[default]
    None,
    /// zstd at level 1 (fast; camera frames of a rendered ground shrink
    /// several times over).
    Zstd,
}

/// Why packed bytes could not be read.
#[derive(Debug, PartialEq, thiserror::Error)]
pub enum UnpackError {
    /// A codec name neither side knows.
    #[error("compression '{0}' is not one of '' and 'zstd'")]
    UnknownCodec(String),
    /// Not what the codec wrote, or more than expected.
    #[error("packed observations do not decompress to the {expected} bytes expected: {reason}")]
    Corrupt {
        /// Bytes the task's observations take packed.
        expected: usize,
        /// What went wrong.
        reason: String,
    },
}

impl Codec {
    /// The codec's name on the wire: "" or "zstd".
    pub fn name(self) -> &'static str {
        match self {
            Codec::None => "",
            Codec::Zstd => "zstd",
        }
    }

    /// The codec of a wire name.
    pub fn from_name(name: &str) -> Result<Self, UnpackError> {
        match name {
            "" => Ok(Codec::None),
            "zstd" => Ok(Codec::Zstd),
            other => Err(UnpackError::UnknownCodec(other.chars().take(32).collect())),
        }
    }

    /// `packed` compressed.
    pub fn compress(self, packed: Vec<u8>) -> Vec<u8> {
        match self {
            Codec::None => packed,
            Codec::Zstd => zstd::bulk::compress(&packed, 1).expect("compressing into memory does not fail"),
        }
    }

    /// What [`Self::compress`] made of exactly `expected` bytes; never
    /// allocates more than `expected`.
    pub fn decompress(self, bytes: Vec<u8>, expected: usize) -> Result<Vec<u8>, UnpackError> {
        let corrupt = |reason: String| UnpackError::Corrupt { expected, reason };
        let out = match self {
            Codec::None => bytes,
            Codec::Zstd => zstd::bulk::decompress(&bytes, expected).map_err(|e| corrupt(e.to_string()))?,
        };
        if out.len() != expected {
            return Err(corrupt(format!("{} bytes", out.len())));
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;

    /// Dict{camera: 2x2x1 bytes, state: 2 floats}: 4 byte columns, then 2.
    fn camera_and_state() -> Space {
        let spaces =
            BTreeMap::from([("camera".to_string(), Space::image(2, 2, 1)), ("state".to_string(), Space::uniform_box(2, -9.0, 9.0))]);
        Space::Dict { spaces }
    }

    #[test]
    fn frames_take_a_byte_a_pixel_and_come_back_exactly() {
        let layout = ObsLayout::of(&camera_and_state());
        assert_eq!((layout.obs_dim(), layout.bytes_per_observation()), (6, 4 + 8));
        assert_eq!(camera_and_state().stored_bytes(), 12, "as the job file counts it");
        let observations = [0.0, 17.0, 254.6, 300.0, -1.5, 0.25, 255.0, 1.0, 2.0, 3.0, 7.5, -7.5];
        let mut bytes = Vec::new();
        layout.encode_into(&observations, &mut bytes);
        assert_eq!(bytes.len(), 2 * 12);
        // Pixels round and clamp into 0..=255; floats are kept exactly.
        let want = [0.0, 17.0, 255.0, 255.0, -1.5, 0.25, 255.0, 1.0, 2.0, 3.0, 7.5, -7.5];
        assert_eq!(layout.decode(&bytes, 2), want);
    }

    #[test]
    fn a_vector_layout_writes_plain_floats() {
        let layout = ObsLayout::of(&Space::uniform_box(2, 0.0, 1.0));
        assert!(!layout.has_bytes());
        assert_eq!(layout, ObsLayout::floats(2));
        let mut bytes = Vec::new();
        layout.encode_into(&[0.5, -2.0], &mut bytes);
        assert_eq!(bytes, [0.5f32.to_le_bytes(), (-2.0f32).to_le_bytes()].concat());
    }

    #[test]
    fn compressed_runs_come_back_and_bad_ones_are_refused_within_bounds() {
        let packed: Vec<u8> = (0..4096).map(|i| (i / 64) as u8).collect();
        let zipped = Codec::Zstd.compress(packed.clone());
        assert!(zipped.len() < packed.len() / 10, "{} bytes", zipped.len());
        assert_eq!(Codec::Zstd.decompress(zipped.clone(), 4096).unwrap(), packed);
        // Expecting fewer bytes than it holds: refused, not allocated.
        assert!(matches!(Codec::Zstd.decompress(zipped.clone(), 1000), Err(UnpackError::Corrupt { expected: 1000, .. })));
        assert!(matches!(Codec::Zstd.decompress(zipped, 5000), Err(UnpackError::Corrupt { expected: 5000, .. })));
        assert!(matches!(Codec::Zstd.decompress(vec![1, 2, 3], 10), Err(UnpackError::Corrupt { .. })));
        assert!(matches!(Codec::None.decompress(vec![0; 9], 10), Err(UnpackError::Corrupt { .. })));
        assert_eq!(Codec::from_name("lz77"), Err(UnpackError::UnknownCodec("lz77".into())));
        assert_eq!(Codec::from_name(Codec::Zstd.name()), Ok(Codec::Zstd));
    }
}
