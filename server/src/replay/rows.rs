//! Observations as the replay keeps them: each column in its space's own
//! type, so a uint8 camera frame takes one byte a pixel in memory and in
//! the log, not four.

pub(crate) use irl_core::packing::ObsLayout;
use irl_core::packing::to_byte;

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
        for &(len, bytes) in self.layout.runs() {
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
        for &(len, bytes) in self.layout.runs() {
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

    use irl_core::Space;

    use super::*;

    #[test]
    fn rows_keep_frames_as_bytes_and_give_them_back_as_numbers() {
        let spaces =
            BTreeMap::from([("camera".to_string(), Space::image(2, 2, 1)), ("state".to_string(), Space::uniform_box(2, -9.0, 9.0))]);
        let layout = ObsLayout::of(&Space::Dict { spaces });
        let mut rows = ObsRows::new(3, layout);
        rows.write(2, &[255.0, 1.0, 2.0, 3.0, 7.5, -7.5]);
        rows.write(0, &[0.0, 17.0, 254.6, 300.0, -1.5, 0.25]);
        assert_eq!((rows.floats.len(), rows.bytes.len()), (3 * 2, 3 * 4));
        let mut out = Vec::new();
        rows.read_into(2, &mut out);
        rows.read_into(0, &mut out);
        assert_eq!(out, [255.0, 1.0, 2.0, 3.0, 7.5, -7.5, 0.0, 17.0, 255.0, 255.0, -1.5, 0.25]);
    }
}
