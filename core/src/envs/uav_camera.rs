//! The downward camera of uav-landing (issue 29): what a camera fixed under
//! the craft's centre, looking along the body's -z axis, sees of the ground
//! and the pad. One ray per pixel is cast from the camera onto the ground
//! plane z = 0, so the pad is drawn as it looks from the craft's height and
//! attitude (an ellipse when the craft leans, smaller from higher up)
//! without a separate projection of it.
//!
//! Image frame, as gymnasium writes frames: `height` rows of `width`
//! pixels, row 0 at the top, three bytes (R, G, B) a pixel (HWC). With the
//! craft level and yawed 0, the top of the image is world +x (forward) and
//! its right side world -y (the craft's right), as a camera looking down
//! from the belly sees it. Pixel (col, row) spans [col, col + 1) x [row,
//! row + 1) of continuous image coordinates; the optical axis meets the
//! image at (width / 2, height / 2).
//!
//! The ground is a texture drawn from the episode's seed (two octaves of
//! value noise in a palette that the seed also picks), so that a policy
//! cannot find the pad by a fixed background; the pad is a light disc with
//! a dark ring and a dark centre mark. Rays that miss the ground (above the
//! horizon) see the sky.

use nalgebra::{UnitQuaternion, Vector3};

/// Bytes per pixel: R, G, B.
pub const CHANNELS: usize = 3;
/// The smallest and largest side of a frame, pixels.
pub const MIN_PIXELS: usize = 8;
/// 128 x 128 x 3 is 49,152 numbers, within what a job may declare.
pub const MAX_PIXELS: usize = 128;

/// The camera's image and lens.
#[derive(Clone, Debug, PartialEq)]
pub struct CameraSpec {
    /// Pixels per row.
    pub width: usize,
    /// Rows.
    pub height: usize,
    /// Horizontal field of view, radians (the vertical follows from the
    /// aspect: square pixels).
    pub field_of_view: f64,
}

impl Default for CameraSpec {
    /// 64 x 64 pixels, 90 degrees: from 10 m up it sees 20 m of ground
    /// across, the whole start region's width.
    fn default() -> Self {
        Self { width: 64, height: 64, field_of_view: std::f64::consts::FRAC_PI_2 }
    }
}

impl CameraSpec {
    /// The focal length in pixels: (width / 2) / tan(fov / 2).
    pub fn focal_pixels(&self) -> f64 {
        self.width as f64 / 2.0 / (self.field_of_view / 2.0).tan()
    }

    /// Bytes of one frame: height x width x 3.
    pub fn frame_bytes(&self) -> usize {
        self.width * self.height * CHANNELS
    }

    /// The sizes a job may ask for: 8 to 128 pixels a side, a field of view
    /// of 30 to 150 degrees.
    pub fn validate(&self) -> Result<(), String> {
        for (name, pixels) in [("width", self.width), ("height", self.height)] {
            if !(MIN_PIXELS..=MAX_PIXELS).contains(&pixels) {
                return Err(format!("{name}: {MIN_PIXELS} to {MAX_PIXELS} pixels, got {pixels}"));
            }
        }
        let degrees = self.field_of_view.to_degrees();
        if !(30.0..=150.0).contains(&degrees) {
            return Err(format!("field_of_view: 30 to 150 degrees, got {degrees}"));
        }
        Ok(())
    }

    /// Where `point` (world frame) appears in the image of a camera at
    /// `position` with the craft's `attitude` (body to world): continuous
    /// (col, row), None if it is not in front of the lens. Off-image points
    /// are returned too (outside [0, width) x [0, height)).
    pub fn project(&self, position: &Vector3<f64>, attitude: &UnitQuaternion<f64>, point: &Vector3<f64>) -> Option<(f64, f64)> {
        let body = attitude.inverse_transform_vector(&(point - position));
        if body.z >= 0.0 {
            return None;
        }
        let f = self.focal_pixels();
        let (forward, left) = (body.x / -body.z, body.y / -body.z);
        Some((self.width as f64 / 2.0 - left * f, self.height as f64 / 2.0 - forward * f))
    }

    /// The direction (body frame) of the ray through the centre of pixel
    /// (col, row): the inverse of [`Self::project`].
    fn ray(&self, col: usize, row: usize) -> Vector3<f64> {
        let f = self.focal_pixels();
        let forward = (self.height as f64 / 2.0 - (row as f64 + 0.5)) / f;
        let left = (self.width as f64 / 2.0 - (col as f64 + 0.5)) / f;
        Vector3::new(forward, left, -1.0)
    }

    /// The frame the camera sees of `scene` from `position` with
    /// `attitude`, into `out` (`frame_bytes` long, HWC).
    pub fn render(&self, position: &Vector3<f64>, attitude: &UnitQuaternion<f64>, scene: &Scene, out: &mut [u8]) {
        assert_eq!(out.len(), self.frame_bytes(), "a frame of {}x{}x{CHANNELS}", self.height, self.width);
        for row in 0..self.height {
            for col in 0..self.width {
                let direction = attitude.transform_vector(&self.ray(col, row));
                let colour = if direction.z < -1e-9 {
                    let t = -position.z / direction.z;
                    scene.colour(position.x + t * direction.x, position.y + t * direction.y)
                } else {
                    SKY
                };
                let at = (row * self.width + col) * CHANNELS;
                out[at..at + CHANNELS].copy_from_slice(&colour);
            }
        }
    }
}

/// What a ray that misses the ground sees.
const SKY: [u8; 3] = [150, 190, 235];
/// The pad's face, its ring and its centre mark.
const PAD: [u8; 3] = [225, 225, 220];
const PAD_MARK: [u8; 3] = [40, 40, 45];
/// The ring spans these fractions of the pad's radius; the centre mark is
/// the inner disc.
const RING: (f64, f64) = (0.55, 0.75);
const CENTRE_MARK: f64 = 0.15;

/// The ground and the pad of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Scene {
    /// The pad's centre on the ground, world (x, y), m.
    pub pad: (f64, f64),
    /// The pad's radius, m.
    pub pad_radius: f64,
    /// The ground's texture.
    pub ground: Ground,
}

impl Scene {
    /// The colour of the ground point (x, y).
    pub fn colour(&self, x: f64, y: f64) -> [u8; 3] {
        let r = ((x - self.pad.0).powi(2) + (y - self.pad.1).powi(2)).sqrt() / self.pad_radius;
        if r <= 1.0 {
            let marked = r <= CENTRE_MARK || (RING.0..=RING.1).contains(&r);
            return if marked { PAD_MARK } else { PAD };
        }
        self.ground.colour(x, y)
    }
}

/// A ground texture: value noise on a coarse and a fine grid, blended
/// between two colours, all drawn from a seed.
#[derive(Clone, Debug, PartialEq)]
pub struct Ground {
    seed: u64,
    /// The dark and the light end of the palette.
    palette: [[f64; 3]; 2],
    /// The coarse grid's cell, m (the fine one's is a quarter of it).
    cell: f64,
}

/// Earthy palettes (dark, light) the seed chooses from: grass, dry grass,
/// soil, asphalt, sand.
const PALETTES: [[[f64; 3]; 2]; 5] = [
    [[40.0, 90.0, 35.0], [110.0, 160.0, 70.0]],
    [[110.0, 100.0, 50.0], [190.0, 175.0, 110.0]],
    [[70.0, 50.0, 35.0], [140.0, 110.0, 80.0]],
    [[50.0, 50.0, 55.0], [120.0, 120.0, 125.0]],
    [[150.0, 130.0, 90.0], [215.0, 200.0, 160.0]],
];

impl Ground {
    /// The texture of the episode seeded `seed`: its palette, its grid's
    /// scale (1.5 to 4 m) and its noise all follow from it.
    pub fn from_seed(seed: u64) -> Self {
        let pick = mix(seed ^ 0x5EED_CA3E_7A00_0001);
        let palette = PALETTES[(pick % PALETTES.len() as u64) as usize];
        let cell = 1.5 + 2.5 * unit(mix(pick));
        Self { seed, palette, cell }
    }

    /// The seed it was drawn from.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// The colour of the ground point (x, y).
    pub fn colour(&self, x: f64, y: f64) -> [u8; 3] {
        let t = 0.65 * self.noise(x / self.cell, y / self.cell, 0) + 0.35 * self.noise(4.0 * x / self.cell, 4.0 * y / self.cell, 1);
        let [dark, light] = self.palette;
        std::array::from_fn(|c| (dark[c] + t * (light[c] - dark[c])).round().clamp(0.0, 255.0) as u8)
    }

    /// Smoothly interpolated value noise in [0, 1] at grid coordinates
    /// (u, v), of octave `octave`.
    fn noise(&self, u: f64, v: f64, octave: u64) -> f64 {
        let (iu, iv) = (u.floor(), v.floor());
        let smooth = |t: f64| t * t * (3.0 - 2.0 * t);
        let (su, sv) = (smooth(u - iu), smooth(v - iv));
        let corner = |du: f64, dv: f64| {
            let key = ((iu + du) as i64 as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
                ^ ((iv + dv) as i64 as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
            unit(mix(key ^ self.seed.wrapping_add(octave.wrapping_mul(0x1656_67B1_9E37_79F9))))
        };
        let top = corner(0.0, 0.0) + su * (corner(1.0, 0.0) - corner(0.0, 0.0));
        let bottom = corner(0.0, 1.0) + su * (corner(1.0, 1.0) - corner(0.0, 1.0));
        top + sv * (bottom - top)
    }
}

/// splitmix64's finalizer: a well-spread 64-bit hash.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A hash as a number in [0, 1).
fn unit(z: u64) -> f64 {
    (z >> 11) as f64 / (1u64 << 53) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    fn level() -> UnitQuaternion<f64> {
        UnitQuaternion::identity()
    }

    fn at(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    fn close(got: (f64, f64), want: (f64, f64)) {
        assert!((got.0 - want.0).abs() < 1e-9 && (got.1 - want.1).abs() < 1e-9, "{got:?} against {want:?}");
    }

    #[test]
    fn from_a_level_craft_the_pad_lands_where_the_pinhole_model_puts_it() {
        // 64 px over 90 degrees: f = 32 px. From 10 m up, a point 2.5 m
        // ahead is 32 * 2.5 / 10 = 8 px above the centre (row 24), one
        // 2.5 m to the right (world -y) 8 px right of it (col 40).
        let camera = CameraSpec::default();
        assert!((camera.focal_pixels() - 32.0).abs() < 1e-12);
        let from = at(0.0, 0.0, 10.0);
        close(camera.project(&from, &level(), &at(0.0, 0.0, 0.0)).unwrap(), (32.0, 32.0));
        close(camera.project(&from, &level(), &at(2.5, 0.0, 0.0)).unwrap(), (32.0, 24.0));
        close(camera.project(&from, &level(), &at(0.0, -2.5, 0.0)).unwrap(), (40.0, 32.0));
        // From 5 m, the same offset is twice as far from the centre.
        close(camera.project(&at(0.0, 0.0, 5.0), &level(), &at(2.5, 0.0, 0.0)).unwrap(), (32.0, 16.0));
        // Nothing above the lens is seen.
        assert_eq!(camera.project(&from, &level(), &at(0.0, 0.0, 11.0)), None);
    }

    #[test]
    fn a_pitch_or_a_roll_moves_the_pad_the_way_the_belly_turns() {
        // Nose down by θ turns the belly backwards: the point below the
        // craft shows tan θ * f ahead of the image centre (up). Right side
        // down by φ turns it to the left: the point below shows tan φ * f
        // right of the centre.
        let (camera, from, below) = (CameraSpec::default(), at(0.0, 0.0, 10.0), at(0.0, 0.0, 0.0));
        let shift = 32.0 * 0.2f64.tan();
        let nose_down = UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0);
        close(camera.project(&from, &nose_down, &below).unwrap(), (32.0, 32.0 - shift));
        let right_down = UnitQuaternion::from_euler_angles(0.2, 0.0, 0.0);
        close(camera.project(&from, &right_down, &below).unwrap(), (32.0 + shift, 32.0));
        // Yawed a quarter turn left, forward (+x) is on the image's right.
        let yawed = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        close(camera.project(&from, &yawed, &at(2.5, 0.0, 0.0)).unwrap(), (40.0, 32.0));
    }

    #[test]
    fn the_rendered_pad_is_where_it_projects_and_the_ground_follows_the_seed() {
        let camera = CameraSpec::default();
        // From 2 m up, the 0.5 m pad is 8 px in radius and its centre mark
        // more than a pixel.
        let scene = Scene { pad: (0.5, -0.5), pad_radius: 0.5, ground: Ground::from_seed(7) };
        let pose = (at(0.0, 0.0, 2.0), UnitQuaternion::from_euler_angles(0.05, -0.1, 0.3));
        let mut frame = vec![0u8; camera.frame_bytes()];
        camera.render(&pose.0, &pose.1, &scene, &mut frame);
        let pixel = |(col, row): (f64, f64)| {
            let at = (row as usize * camera.width + col as usize) * CHANNELS;
            [frame[at], frame[at + 1], frame[at + 2]]
        };
        // The pad's centre mark at its projection, its face between the
        // mark and the ring.
        let centre = camera.project(&pose.0, &pose.1, &at(0.5, -0.5, 0.0)).unwrap();
        assert_eq!(pixel(centre), PAD_MARK);
        let face = camera.project(&pose.0, &pose.1, &at(0.5 + 0.35 * 0.5, -0.5, 0.0)).unwrap();
        assert_eq!(pixel(face), PAD);
        // Far from the pad, the ground; the same seed gives the same frame,
        // another seed another ground.
        let ground = camera.project(&pose.0, &pose.1, &at(-0.8, 0.8, 0.0)).unwrap();
        assert!(![PAD, PAD_MARK, SKY].contains(&pixel(ground)));
        let mut again = vec![0u8; camera.frame_bytes()];
        camera.render(&pose.0, &pose.1, &scene, &mut again);
        assert_eq!(frame, again);
        let other = Scene { ground: Ground::from_seed(8), ..scene.clone() };
        camera.render(&pose.0, &pose.1, &other, &mut again);
        let differ = frame.chunks(3).zip(again.chunks(3)).filter(|(a, b)| a != b).count();
        assert!(differ > camera.width * camera.height / 2, "{differ} pixels differ between seeds 7 and 8");
    }

    #[test]
    fn tilted_past_the_horizon_the_camera_sees_sky() {
        // Rolled 80 degrees with a 90-degree lens: the left edge of the
        // image looks 35 degrees above the horizon.
        let camera = CameraSpec::default();
        let scene = Scene { pad: (0.0, 0.0), pad_radius: 0.5, ground: Ground::from_seed(1) };
        let mut frame = vec![0u8; camera.frame_bytes()];
        camera.render(&at(0.0, 0.0, 3.0), &UnitQuaternion::from_euler_angles(80f64.to_radians(), 0.0, 0.0), &scene, &mut frame);
        let row = 32 * camera.width * CHANNELS;
        assert_eq!(&frame[row..row + 3], &SKY, "the left edge");
        let right = row + (camera.width - 1) * CHANNELS;
        assert_ne!(&frame[right..right + 3], &SKY, "the right edge sees the ground");
    }
}
