//! `irl demos show`: a demo episode's camera frames, evenly spaced from its
//! first step to its last, side by side in one PNG, each labelled with its
//! step.

use std::path::Path;

use anyhow::{anyhow, bail};
use irl_core::demos::Demos;
use plotters::prelude::*;

/// Frames are drawn at least this many pixels high (a 32x32 camera four
/// times over).
const MIN_FRAME_PIXELS: usize = 128;
/// Room under each frame for its step label, and between frames.
const LABEL_PIXELS: u32 = 24;
const GAP_PIXELS: u32 = 6;
/// Most frames one strip shows.
pub const MAX_STRIP_FRAMES: usize = 32;

/// Draws `frames` frames of `episode` (0-based) of `demos` into the PNG at
/// `out`: the first image part of its observation space (a dict's camera).
pub fn frames_strip(demos: &Demos, episode: usize, frames: usize, out: &Path) -> anyhow::Result<()> {
    let (offset, (h, w, c)) = first_frame(demos)?;
    let Some(segment) = demos.episodes.get(episode) else {
        bail!("--episode {episode}: the file has {} episodes (0 to {})", demos.episodes.len(), demos.episodes.len().saturating_sub(1));
    };
    if !(1..=MAX_STRIP_FRAMES).contains(&frames) {
        bail!("--frames {frames}: from 1 to {MAX_STRIP_FRAMES}");
    }
    let (steps, dim) = (segment.len(), demos.obs_dim());
    let count = frames.min(steps.max(1));
    let picked: Vec<usize> = (0..count).map(|i| if count == 1 { 0 } else { i * (steps - 1) / (count - 1) }).collect();
    let scale = MIN_FRAME_PIXELS.div_ceil(h).max(1);
    let (cell_w, cell_h) = ((w * scale) as u32, (h * scale) as u32);
    let size = (GAP_PIXELS + count as u32 * (cell_w + GAP_PIXELS), GAP_PIXELS + cell_h + LABEL_PIXELS);
    crate::register_fonts();
    let root = BitMapBackend::new(out, size).into_drawing_area();
    let fail = |e: &dyn std::fmt::Display| anyhow!("drawing {}: {e}", out.display());
    root.fill(&WHITE).map_err(|e| fail(&e))?;
    let label = ("sans-serif", 14).into_font().color(&BLACK);
    for (n, &t) in picked.iter().enumerate() {
        let pixels = &segment.observations[t * dim + offset..t * dim + offset + h * w * c];
        let left = GAP_PIXELS + n as u32 * (cell_w + GAP_PIXELS);
        for y in 0..h {
            for x in 0..w {
                let at = (y * w + x) * c;
                let byte = |k: usize| pixels[at + k.min(c - 1)].clamp(0.0, 255.0) as u8;
                let color = RGBColor(byte(0), byte(1), byte(2));
                let corner = ((left as usize + x * scale) as i32, (GAP_PIXELS as usize + y * scale) as i32);
                let far = (corner.0 + scale as i32, corner.1 + scale as i32);
                root.draw(&Rectangle::new([corner, far], color.filled())).map_err(|e| fail(&e))?;
            }
        }
        let text = format!("step {t}");
        root.draw_text(&text, &label, (left as i32, (GAP_PIXELS + cell_h + 4) as i32)).map_err(|e| fail(&e))?;
    }
    root.present().map_err(|e| fail(&e))?;
    Ok(())
}

/// The first image part of the demos' observation space: its offset in the
/// flat observation, and its height, width and channels.
fn first_frame(demos: &Demos) -> anyhow::Result<(usize, (usize, usize, usize))> {
    let mut offset = 0;
    for (_, part) in demos.observation_space.parts() {
        if let Some(shape) = part.frame_shape() {
            return Ok((offset, shape));
        }
        offset += part.flat_dim();
    }
    bail!("the file observes {}: no camera frames to show", demos.observation_space.describe())
}
