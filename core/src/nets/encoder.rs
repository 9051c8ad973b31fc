//! How every network reads an observation: [`ObsEncoder`].
//!
//! A vector observation goes in as it is, or through running statistics.
//! An observation with camera frames ([`EncoderArch`]) is split: each frame
//! is scaled to [0, 1] by its space's bounds and read by its own
//! convolutional encoder ([`crate::arch::CnnArch`]); the vector part (the
//! other boxes, and any columns past the observation, such as DAC's
//! absorbing flag) goes through the running statistics if there are any.
//! The network's MLP takes the frames' features and the vector part side
//! by side.
//!
//! The work is in two steps, so that a gradient penalty can be taken on the
//! network's real input and the absorbing state can be a zero input:
//! [`ObsEncoder::prepare`] (scaling and normalization, elementwise: the
//! result is as wide as the input, frames first) and
//! [`ObsEncoder::features`] (the convolutions).

use rand::Rng;
use rand_pcg::Pcg64;
use tch::{Tensor, nn};

use super::{RunningNorm, orthogonal};
use crate::arch::{CnnArch, EncoderArch};

/// One image part of the observation and the encoder that reads it.
struct FrameInput {
    /// Its first column in the flat observation, and its width h * w * c.
    offset: i64,
    len: i64,
    /// Height, width, channels.
    shape: [i64; 3],
    /// Per element: the lower bound, and 1 / (high - low).
    low: Tensor,
    inv_range: Tensor,
    convs: Vec<nn::Conv2D>,
    out: nn::Linear,
}

/// The first stage of every network that reads observations.
pub struct ObsEncoder {
    norm: Option<RunningNorm>,
    frames: Vec<FrameInput>,
    /// Column ranges (offset, len) of the vector part, in flat order.
    vector: Vec<(i64, i64)>,
    /// Width of [`Self::features`]' output.
    width: usize,
}

impl ObsEncoder {
    /// The encoder of `input_dim`-wide inputs under `path`: plain (running
    /// statistics `obs_norm.*` of every column when `normalize`) without an
    /// `arch`; with one, each frame's encoder at `encoder.<key>.*` (or
    /// `encoder.frame.*` for an observation that is one frame) and the
    /// vector part's statistics at `obs_norm.*`. Initial weights come from
    /// `rng`, orthogonal with gain √2 as SB3 initializes its CNN.
    pub fn new(path: &nn::Path, input_dim: usize, arch: Option<&EncoderArch>, normalize: bool, rng: &mut Pcg64) -> Self {
        let Some(arch) = arch else {
            let norm = normalize.then(|| RunningNorm::new(&(path / "obs_norm"), input_dim));
            return Self { norm, frames: Vec::new(), vector: vec![(0, input_dim as i64)], width: input_dim };
        };
        let (low, high) = arch.observation_space.flat_bounds().unwrap_or_default();
        let (mut frames, mut vector, mut offset) = (Vec::new(), Vec::new(), 0usize);
        for (key, part) in arch.observation_space.parts() {
            let len = part.flat_dim();
            match part.frame_shape() {
                Some(shape) => {
                    let name = if key.is_empty() { "frame" } else { key };
                    let bounds = (&low[offset..offset + len], &high[offset..offset + len]);
                    frames.push(FrameInput::new(&(path / "encoder" / name), offset, shape, bounds, &arch.cnn, rng));
                }
                None => vector.push((offset as i64, len as i64)),
            }
            offset += len;
        }
        if input_dim > offset {
            vector.push((offset as i64, (input_dim - offset) as i64));
        }
        let vector_dim: i64 = vector.iter().map(|(_, len)| len).sum();
        let norm = (normalize && vector_dim > 0).then(|| RunningNorm::new(&(path / "obs_norm"), vector_dim as usize));
        let width = frames.len() * arch.cnn.features + vector_dim as usize;
        Self { norm, frames, vector, width }
    }

    /// Width of the features the network's MLP takes.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Whether frames go through convolutions (ONNX export handles MLPs
    /// only).
    pub fn has_frames(&self) -> bool {
        !self.frames.is_empty()
    }

    /// The running statistics, if any (ONNX export reads them).
    pub fn norm(&self) -> Option<&RunningNorm> {
        self.norm.as_ref()
    }

    /// Folds the vector part of `obs` `[n, input_dim]` into the running
    /// statistics (no-op without them).
    pub fn update(&mut self, obs: &Tensor) {
        if self.norm.is_some() {
            let vector = self.vector_part(obs);
            if let Some(norm) = &mut self.norm {
                norm.update(&vector);
            }
        }
    }

    /// The input scaled and normalized, `[n, input_dim]`: each frame in
    /// [0, 1], then the vector part through the statistics.
    pub fn prepare(&self, obs: &Tensor) -> Tensor {
        if self.frames.is_empty() {
            return match &self.norm {
                Some(norm) => norm.normalize(obs),
                None => obs.shallow_clone(),
            };
        }
        let mut columns: Vec<Tensor> = self.frames.iter().map(|f| (obs.narrow(1, f.offset, f.len) - &f.low) * &f.inv_range).collect();
        if !self.vector.is_empty() {
            let vector = self.vector_part(obs);
            columns.push(match &self.norm {
                Some(norm) => norm.normalize(&vector),
                None => vector,
            });
        }
        Tensor::cat(&columns, 1)
    }

    /// The MLP's input `[n, width]` from a [`Self::prepare`]d one: each
    /// frame's features, then the vector part as it is.
    pub fn features(&self, prepared: &Tensor) -> Tensor {
        if self.frames.is_empty() {
            return prepared.shallow_clone();
        }
        let mut start = 0;
        let mut columns = Vec::with_capacity(self.frames.len() + 1);
        for frame in &self.frames {
            columns.push(frame.forward(&prepared.narrow(1, start, frame.len)));
            start += frame.len;
        }
        let rest = prepared.size()[1] - start;
        if rest > 0 {
            columns.push(prepared.narrow(1, start, rest));
        }
        Tensor::cat(&columns, 1)
    }

    /// Both steps: the MLP's input for raw observations.
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        self.features(&self.prepare(obs))
    }

    /// DrQ's random shift (Kostrikov et al. 2020) of raw observations
    /// `[n, input_dim]`: each frame of each row padded by `pad` pixels
    /// (its edges repeated) and cropped back at an offset of 0..=2 pad in
    /// each direction drawn from `rng`; every other column as it is. No
    /// frames, or `pad` 0: the observations as they are.
    pub fn random_shift(&self, obs: &Tensor, pad: usize, rng: &mut Pcg64) -> Tensor {
        if self.frames.is_empty() || pad == 0 {
            return obs.shallow_clone();
        }
        let width = obs.size()[1];
        let (mut columns, mut at) = (Vec::new(), 0);
        for frame in &self.frames {
            if frame.offset > at {
                columns.push(obs.narrow(1, at, frame.offset - at));
            }
            columns.push(frame.shift(&obs.narrow(1, frame.offset, frame.len), pad as i64, rng));
            at = frame.offset + frame.len;
        }
        if at < width {
            columns.push(obs.narrow(1, at, width - at));
        }
        Tensor::cat(&columns, 1)
    }

    fn vector_part(&self, obs: &Tensor) -> Tensor {
        let parts: Vec<Tensor> = self.vector.iter().map(|&(offset, len)| obs.narrow(1, offset, len)).collect();
        Tensor::cat(&parts, 1)
    }
}

impl FrameInput {
    fn new(
        path: &nn::Path,
        offset: usize,
        (h, w, c): (usize, usize, usize),
        (low, high): (&[f32], &[f32]),
        cnn: &CnnArch,
        rng: &mut Pcg64,
    ) -> Self {
        let device = path.device();
        let inv_range: Vec<f32> =
            low.iter().zip(high).map(|(l, h)| if h > l && (h - l).is_finite() { 1.0 / (h - l) } else { 1.0 }).collect();
        let low: Vec<f32> = low.iter().map(|l| if l.is_finite() { *l } else { 0.0 }).collect();
        let mut convs = Vec::with_capacity(cnn.layers.len());
        let mut channels = c;
        for (i, layer) in cnn.layers.iter().enumerate() {
            let config = nn::ConvConfig { stride: layer.stride as i64, ..Default::default() };
            let conv = nn::conv2d(path / format!("conv{i}"), channels as i64, layer.channels as i64, layer.kernel as i64, config);
            let fan_in = channels * layer.kernel * layer.kernel;
            let weights = orthogonal(layer.channels, fan_in, 2f64.sqrt(), rng).view_as(&conv.ws).to_device(device);
            tch::no_grad(|| {
                conv.ws.shallow_clone().copy_(&weights);
                if let Some(bias) = &conv.bs {
                    let _ = bias.shallow_clone().zero_();
                }
            });
            convs.push(conv);
            channels = layer.channels;
        }
        let (out_h, out_w) = cnn.output_size(h, w).expect("EncoderArch::for_space checked the frame size");
        let flat = channels * out_h * out_w;
        let out = super::orthogonal_linear(&(path / "out"), flat, cnn.features, 2f64.sqrt(), rng);
        Self {
            offset: offset as i64,
            len: (h * w * c) as i64,
            shape: [h as i64, w as i64, c as i64],
            low: Tensor::from_slice(&low).to_device(device),
            inv_range: Tensor::from_slice(&inv_range).to_device(device),
            convs,
            out,
        }
    }

    /// Flat HWC frames `[n, h * w * c]` shifted as [`ObsEncoder::random_shift`] says.
    fn shift(&self, flat: &Tensor, pad: i64, rng: &mut Pcg64) -> Tensor {
        let [h, w, c] = self.shape;
        let padded = flat.view([-1, h, w, c]).permute([0, 3, 1, 2]).replication_pad2d([pad, pad, pad, pad]);
        let crops: Vec<Tensor> = (0..flat.size()[0])
            .map(|i| {
                let (dy, dx) = (rng.random_range(0..=2 * pad), rng.random_range(0..=2 * pad));
                padded.get(i).narrow(1, dy, h).narrow(2, dx, w)
            })
            .collect();
        Tensor::stack(&crops, 0).permute([0, 2, 3, 1]).reshape([-1, h * w * c])
    }

    /// Features `[n, features]` of scaled HWC frames `[n, h * w * c]`.
    fn forward(&self, scaled: &Tensor) -> Tensor {
        let [h, w, c] = self.shape;
        let mut x = scaled.view([-1, h, w, c]).permute([0, 3, 1, 2]);
        for conv in &self.convs {
            x = x.apply(conv).relu();
        }
        x.flatten(1, -1).apply(&self.out).relu()
    }
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use rand::SeedableRng;
    use tch::{Device, Kind};

    use super::*;
    use crate::space::Space;

    /// Dict{camera: h x w x 3 bytes, state: 2 numbers}.
    fn camera_and_state(h: usize, w: usize) -> Space {
        let spaces =
            BTreeMap::from([("camera".to_string(), Space::image(h, w, 3)), ("state".to_string(), Space::uniform_box(2, -1.0, 1.0))]);
        Space::Dict { spaces }
    }

    fn built(space: &Space, input_dim: usize, normalize: bool, seed: u64) -> (nn::VarStore, ObsEncoder) {
        let vs = nn::VarStore::new(Device::Cpu);
        let arch = EncoderArch::for_space(space, &CnnArch::small()).unwrap();
        let encoder = ObsEncoder::new(&vs.root(), input_dim, arch.as_ref(), normalize, &mut Pcg64::seed_from_u64(seed));
        (vs, encoder)
    }

    #[test]
    fn conv_output_sizes_are_the_hand_computed_ones() {
        // small: 64 -> (64-4)/2+1 = 31 -> (31-4)/2+1 = 14 -> (14-3)/2+1 = 6.
        assert_eq!(CnnArch::small().output_size(64, 64), Ok((6, 6)));
        // nature: 84 -> (84-8)/4+1 = 20 -> (20-4)/2+1 = 9 -> (9-3)/1+1 = 7.
        assert_eq!(CnnArch::nature().output_size(84, 84), Ok((7, 7)));
        let too_small = CnnArch::nature().output_size(16, 16).unwrap_err();
        assert!(too_small.contains("layer 1") && too_small.contains("4x4 kernel") && too_small.contains("3x3 input"), "{too_small}");
        let error = EncoderArch::for_space(&camera_and_state(8, 8), &CnnArch::nature()).unwrap_err();
        assert!(error.contains("'camera' is 8x8") && error.contains("layer 1"), "{error}");
        assert_eq!(EncoderArch::for_space(&Space::uniform_box(3, 0.0, 1.0), &CnnArch::small()), Ok(None));
    }

    #[test]
    fn a_dict_observation_is_the_frames_features_then_its_vector() {
        let space = camera_and_state(64, 64);
        let (_vs, encoder) = built(&space, space.flat_dim(), true, 1);
        assert_eq!(encoder.width(), 128 + 2);
        let obs = Tensor::rand([5, space.flat_dim() as i64], (Kind::Float, Device::Cpu)) * 255.0;
        assert_eq!(encoder.forward(&obs).size(), [5, 130]);
        // DAC's critics take an absorbing flag past the observation: it
        // joins the vector part.
        let (_vs, flagged) = built(&space, space.flat_dim() + 1, true, 1);
        assert_eq!(flagged.width(), 131);
        let flag = Tensor::ones([5, 1], (Kind::Float, Device::Cpu));
        assert_eq!(flagged.forward(&Tensor::cat(&[&obs, &flag], 1)).size(), [5, 131]);
    }

    #[test]
    fn frames_are_scaled_to_unit_range_and_the_vector_normalized() {
        let space = camera_and_state(24, 24);
        let frame = 24 * 24 * 3;
        let (_vs, mut encoder) = built(&space, space.flat_dim(), true, 1);
        // Rows: pixels all 0, then all 255; state (1, 3), then (3, 7).
        let mut rows = vec![0f32; frame];
        rows.extend([1.0, 3.0]);
        rows.extend(vec![255f32; frame]);
        rows.extend([3.0, 7.0]);
        let obs = Tensor::from_slice(&rows).view([2, -1]);
        encoder.update(&obs);
        let prepared = encoder.prepare(&obs);
        assert_eq!(prepared.size(), [2, frame as i64 + 2]);
        assert_eq!(prepared.narrow(1, 0, frame as i64).sum(Kind::Float).double_value(&[]), frame as f64);
        assert_eq!(prepared.get(1).narrow(0, 0, frame as i64).min().double_value(&[]), 1.0);
        // Mean (2, 5), variance (1, 4): both rows at -1 and +1 standard deviations.
        let state: Vec<f32> = Vec::try_from(prepared.narrow(1, frame as i64, 2).flatten(0, -1)).unwrap();
        for (got, want) in state.iter().zip([-1.0, -1.0, 1.0, 1.0]) {
            assert!((got - want).abs() < 1e-4, "{state:?}");
        }
    }

    #[test]
    fn the_encoder_reads_the_frame_and_is_seeded() {
        let space = camera_and_state(64, 64);
        let (_a, first) = built(&space, space.flat_dim(), false, 3);
        let (_b, again) = built(&space, space.flat_dim(), false, 3);
        let (_c, other) = built(&space, space.flat_dim(), false, 4);
        let obs = Tensor::rand([2, space.flat_dim() as i64], (Kind::Float, Device::Cpu)) * 255.0;
        let (f, g, h) = (first.forward(&obs), again.forward(&obs), other.forward(&obs));
        assert_eq!((&f - &g).abs().max().double_value(&[]), 0.0);
        assert!((&f - &h).abs().max().double_value(&[]) > 1e-3);
        // Another picture, the same state: other features, the same vector.
        let changed = obs.copy();
        let _ = changed.narrow(1, 0, 100).fill_(0.0);
        let features = first.forward(&changed);
        assert!((features.narrow(1, 0, 128) - f.narrow(1, 0, 128)).abs().max().double_value(&[]) > 1e-4);
        assert_eq!((features.narrow(1, 128, 2) - f.narrow(1, 128, 2)).abs().max().double_value(&[]), 0.0);
    }

    #[test]
    fn a_vector_observation_passes_as_before() {
        let space = Space::uniform_box(3, -1.0, 1.0);
        let (_vs, encoder) = built(&space, 3, false, 1);
        let obs = Tensor::from_slice(&[1f32, 2.0, 3.0]).view([1, 3]);
        assert_eq!(encoder.width(), 3);
        assert_eq!((encoder.forward(&obs) - &obs).abs().max().double_value(&[]), 0.0);
    }

    #[test]
    fn a_random_shift_moves_each_frame_by_at_most_its_pad_keeps_the_rest_and_is_seeded() {
        let space = camera_and_state(24, 24);
        let (_vs, encoder) = built(&space, space.flat_dim() + 1, false, 1);
        // Each row: one lit pixel at (12, 12) of channel 1, state (0.5, -0.5), a flag 1.
        let mut row = vec![0f32; 24 * 24 * 3];
        row[(12 * 24 + 12) * 3 + 1] = 255.0;
        row.extend([0.5, -0.5, 1.0]);
        let obs = Tensor::from_slice(&row.repeat(16)).view([16, -1]);
        let shifted = encoder.random_shift(&obs, 4, &mut Pcg64::seed_from_u64(9));
        assert_eq!(shifted.size(), obs.size());
        assert_eq!(shifted.narrow(1, 24 * 24 * 3, 3), obs.narrow(1, 24 * 24 * 3, 3), "state and flag untouched");
        let mut offsets = std::collections::BTreeSet::new();
        for i in 0..16 {
            let frame: Vec<f32> = Vec::try_from(shifted.get(i).narrow(0, 0, 24 * 24 * 3)).unwrap();
            let lit: Vec<usize> = (0..frame.len()).filter(|&k| frame[k] > 0.0).collect();
            assert_eq!(lit.len(), 1, "row {i}: the lit pixel is still one pixel (away from the edges)");
            let (y, x, channel) = (lit[0] / 3 / 24, lit[0] / 3 % 24, lit[0] % 3);
            assert_eq!(channel, 1);
            assert!(y.abs_diff(12) <= 4 && x.abs_diff(12) <= 4, "row {i}: moved to ({y}, {x})");
            offsets.insert((y, x));
        }
        assert!(offsets.len() > 8, "the offsets vary from row to row: {offsets:?}");
        let again = encoder.random_shift(&obs, 4, &mut Pcg64::seed_from_u64(9));
        assert_eq!(again, shifted, "the same generator, the same shifts");
        assert_ne!(encoder.random_shift(&obs, 4, &mut Pcg64::seed_from_u64(10)), shifted);
        assert_eq!(encoder.random_shift(&obs, 0, &mut Pcg64::seed_from_u64(9)), obs, "pad 0: no shift");
    }
}
