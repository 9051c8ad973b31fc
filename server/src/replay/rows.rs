//! Observations as the replay keeps them: each column in its space's own
//! type, so a uint8 camera frame takes one byte a pixel in memory and in
//! the log, not four.

use irl_core::Space;
use irl_core::space::Dtype;

/// Which columns of the flat observation are bytes: runs of columns in
/// flat order, each float32 or uint8.
#[derive(Clone, Debug, PartialEq, Eq)]
pub(crate) struct ObsLayout {
    runs: Vec<(usize, bool)>,
    float_width: usize,
    byte_width: usize,
}

impl ObsLayout {
    /// `obs_dim` float columns: a vector observation's.
    #[cfg(test)]
    pub(crate) fn floats(obs_dim: usize) -> Self {
        Self { runs: vec![(obs_dim, false)], float_width: obs_dim, byte_width: 0 }
    }

    /// The layout of `space`'s flat form: its uint8 boxes are bytes.
    pub(crate) fn of(space: &Space) -> Self {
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

    /// Width of the flat observation.
    pub(crate) fn obs_dim(&self) -> usize {
        self.float_width + self.byte_width
    }

    /// Bytes one observation takes: 1 a uint8 column, 4 a float one.
    pub(crate) fn bytes_per_observation(&self) -> usize {
        self.byte_width + 4 * self.float_width
    }

    /// Appends `values` (whole observations) in this layout: floats as
    /// little-endian f32, byte columns as one byte each (rounded and
    /// clamped to 0..=255).
    pub(crate) fn encode_into(&self, values: &[f32], out: &mut Vec<u8>) {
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
    pub(crate) fn decode(&self, bytes: &[u8], count: usize) -> Vec<f32> {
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

fn to_byte(value: f32) -> u8 {
    value.round().clamp(0.0, 255.0) as u8
}

/// `capacity` rows of observations in an [`ObsLayout`]: the float columns
/// in one array, the byte columns in another.
pub(crate) struct ObsRows {
    layout: ObsLayout,
    floats: Vec<f32>,
    bytes: Vec<u8>,
}

impl ObsRows {
    pub(crate) fn new(capacity: usize, layout: ObsLayout) -> Self {
        let (floats, bytes) = (vec![0.0; capacity * layout.float_width], vec![0; capacity * layout.byte_width]);
        Self { layout, floats, bytes }
    }

    /// Row `row` becomes `observation` (`obs_dim` numbers).
    pub(crate) fn write(&mut self, row: usize, observation: &[f32]) {
        let (fw, bw) = (self.layout.float_width, self.layout.byte_width);
        let (mut f, mut b, mut at) = (row * fw, row * bw, 0);
        for &(len, bytes) in &self.layout.runs {
            let run = &observation[at..at + len];
            if bytes {
                self.bytes[b..b + len].iter_mut().zip(run).for_each(|(out, v)| *out = to_byte(*v));
                b += len;
            } else {
                self.floats[f..f + len].copy_from_slice(run);
                f += len;
            }
            at += len;
        }
    }

    /// Appends row `row`'s observation to `out`, as f32.
    pub(crate) fn read_into(&self, row: usize, out: &mut Vec<f32>) {
        let (fw, bw) = (self.layout.float_width, self.layout.byte_width);
        let (mut f, mut b) = (row * fw, row * bw);
        for &(len, bytes) in &self.layout.runs {
            if bytes {
                out.extend(self.bytes[b..b + len].iter().map(|v| f32::from(*v)));
                b += len;
            } else {
                out.extend_from_slice(&self.floats[f..f + len]);
                f += len;
            }
        }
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
        let mut rows = ObsRows::new(3, layout);
        rows.write(2, &observations[6..]);
        rows.write(0, &observations[..6]);
        let mut out = Vec::new();
        rows.read_into(2, &mut out);
        rows.read_into(0, &mut out);
        assert_eq!(out, [&want[6..], &want[..6]].concat());
    }

    #[test]
    fn a_vector_layout_writes_todays_floats() {
        let layout = ObsLayout::of(&Space::uniform_box(2, 0.0, 1.0));
        assert_eq!(layout, ObsLayout::floats(2));
        let mut bytes = Vec::new();
        layout.encode_into(&[0.5, -2.0], &mut bytes);
        assert_eq!(bytes, [0.5f32.to_le_bytes(), (-2.0f32).to_le_bytes()].concat());
    }
}
