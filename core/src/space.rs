//! Observation and action spaces, as in gymnasium: `Discrete(n)`, `Box`
//! (with a shape and a dtype: a uint8 camera frame is a `Box` too) and
//! `Dict` of named boxes.
//!
//! Every element has a flat form, gymnasium's `flatten`: a discrete one is
//! its index, a box its numbers in C order (an HWC image row by row), a
//! dict its boxes' flat forms one after another in key order (gymnasium's
//! `Dict` sorts its keys too). Segments, demo files and networks hold that
//! flat form.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

/// Most numbers one element of a space may hold, checked as a space is read
/// (before its bounds are expanded): 2^20, sixteen 256x256 RGB frames.
/// What a job or a worker may declare is bounded lower, by
/// [`Space::validate`]'s `max_dim`.
pub const MAX_SPACE_ELEMENTS: usize = 1 << 20;

/// An observation or action space, as gymnasium's; JSON tags it by `type`:
/// `{"type":"discrete","n":2}`, `{"type":"box","low":[...],"high":[...]}`,
/// `{"type":"box","low":0,"high":255,"shape":[64,64,3],"dtype":"uint8"}`,
/// `{"type":"dict","spaces":{"camera":{...},"state":{...}}}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "repr::Space", into = "repr::Space")]
pub enum Space {
    /// Integers `0..n`. Actions of this space travel as one number.
    Discrete {
        /// How many integers: at least 1 in a valid space ([`Space::validate`]).
        n: usize,
    },
    /// A box of numbers with per-element bounds (possibly infinite).
    /// JSON has no infinity: serde_json writes an infinite bound as `null`,
    /// and a `null` reads back as -inf in `low` and +inf in `high`; the
    /// strings "inf", "-inf", "+inf", "infinity" (any case) are read too.
    /// A single number for `low` or `high` stands for every element, as
    /// gymnasium's `Box(0, 255, shape)`; it needs a `shape`.
    Box {
        /// Lower bound of each element, flat in C order (-inf: unbounded
        /// below); its length is the product of `shape`.
        low: Vec<f32>,
        /// Upper bound of each element (+inf: unbounded above), as many as
        /// `low`'s.
        high: Vec<f32>,
        /// The element's shape, e.g. `[64, 64, 3]` for an HWC frame; a plain
        /// vector's is `[low.len()]`, which JSON leaves out.
        shape: Vec<usize>,
        /// The numbers' type; float32 unless said (and then left out).
        dtype: Dtype,
    },
    /// Named boxes, in key order (a `BTreeMap`, as gymnasium sorts a dict's
    /// keys): a camera frame beside a state vector.
    Dict {
        /// Each entry's space: a box ([`Space::validate`] refuses others).
        spaces: BTreeMap<String, Space>,
    },
}

/// The type of a box's numbers. Flat buffers hold them as f32 either way; a
/// uint8 box's elements are the integers 0..=255 (camera pixels).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Dtype {
    /// 32-bit floats; "float64" reads as this too (irl computes in f32).
    #[default]
    #[serde(rename = "float32", alias = "float64")]
    Float32,
    /// Bytes, 0..=255: image pixels.
    #[serde(rename = "uint8")]
    Uint8,
}

impl Dtype {
    /// gymnasium's (numpy's) name: "float32" or "uint8".
    pub fn name(self) -> &'static str {
        match self {
            Dtype::Float32 => "float32",
            Dtype::Uint8 => "uint8",
        }
    }

    fn is_float32(&self) -> bool {
        *self == Dtype::Float32
    }
}

/// The written form of a [`Space`]: bounds may be one number for all, and
/// a vector's shape and a float32 dtype are left out.
mod repr {
    use std::collections::BTreeMap;

    use serde::{Deserialize, Serialize};

    use super::bounds::{self, Bounds};
    use super::{Dtype, MAX_SPACE_ELEMENTS};

    #[derive(Serialize, Deserialize)]
    #[serde(tag = "type", rename_all = "snake_case")]
    pub(super) enum Space {
        Discrete {
            n: usize,
        },
        Box {
            #[serde(deserialize_with = "bounds::low", serialize_with = "bounds::write")]
            low: Bounds,
            #[serde(deserialize_with = "bounds::high", serialize_with = "bounds::write")]
            high: Bounds,
            #[serde(default, skip_serializing_if = "Option::is_none")]
            shape: Option<Vec<usize>>,
            #[serde(default, skip_serializing_if = "Dtype::is_float32")]
            dtype: Dtype,
        },
        Dict {
            spaces: BTreeMap<String, Space>,
        },
    }

    impl Space {
        /// The numbers an element holds, counted before any bound is
        /// expanded (a dict's entries together); None past
        /// [`MAX_SPACE_ELEMENTS`], so that a few bytes of text (a dict of
        /// many `low = 0, shape = [1024, 1024]` boxes) cannot make gigabytes.
        fn elements(&self) -> Option<usize> {
            let within = |n: usize| (n <= MAX_SPACE_ELEMENTS).then_some(n);
            match self {
                Space::Discrete { .. } => Some(1),
                Space::Box { shape: Some(shape), .. } => shape.iter().try_fold(1usize, |n, d| n.checked_mul(*d).and_then(within)),
                Space::Box { low, high, .. } => within(low.len().max(high.len())),
                Space::Dict { spaces } => spaces.values().try_fold(0usize, |n, s| n.checked_add(s.elements()?).and_then(within)),
            }
        }
    }

    impl TryFrom<Space> for super::Space {
        type Error = String;

        fn try_from(written: Space) -> Result<Self, String> {
            if written.elements().is_none() {
                return Err(match &written {
                    Space::Box { shape: Some(shape), .. } => format!("shape {shape:?} holds more than {MAX_SPACE_ELEMENTS} numbers"),
                    _ => format!("the space holds more than {MAX_SPACE_ELEMENTS} numbers"),
                });
            }
            Ok(match written {
                Space::Discrete { n } => super::Space::Discrete { n },
                Space::Dict { spaces } => super::Space::Dict {
                    spaces: spaces.into_iter().map(|(k, s)| Ok((k, super::Space::try_from(s)?))).collect::<Result<_, String>>()?,
                },
                Space::Box { low, high, shape, dtype } => {
                    let shape = match (shape, &low, &high) {
                        (Some(shape), _, _) => shape,
                        (None, Bounds::Each(each), _) | (None, Bounds::One(_), Bounds::Each(each)) => vec![each.len()],
                        (None, Bounds::One(_), Bounds::One(_)) => {
                            return Err("a box whose low and high are single numbers needs a shape".into());
                        }
                    };
                    let elements: usize = shape.iter().product();
                    let expand = |bounds: Bounds, name: &str| match bounds {
                        Bounds::One(x) => Ok(vec![x; elements]),
                        Bounds::Each(each) if each.len() == elements => Ok(each),
                        Bounds::Each(each) => Err(format!("{name} has {} bounds for shape {shape:?} ({elements} numbers)", each.len())),
                    };
                    super::Space::Box { low: expand(low, "low")?, high: expand(high, "high")?, shape, dtype }
                }
            })
        }
    }

    impl From<super::Space> for Space {
        fn from(space: super::Space) -> Self {
            match space {
                super::Space::Discrete { n } => Space::Discrete { n },
                super::Space::Dict { spaces } => Space::Dict { spaces: spaces.into_iter().map(|(k, s)| (k, s.into())).collect() },
                super::Space::Box { low, high, shape, dtype } => {
                    let flat = shape.len() == 1;
                    // A frame's bounds are mostly one number for all: write it once.
                    let once = |b: Vec<f32>| match b.first() {
                        Some(first) if !flat && b.iter().all(|x| x == first) => Bounds::One(*first),
                        _ => Bounds::Each(b),
                    };
                    Space::Box { low: once(low), high: once(high), shape: (!flat).then_some(shape), dtype }
                }
            }
        }
    }
}

/// Box bounds from numbers, `null` (unbounded on that side) or strings; a
/// single one stands for every element.
mod bounds {
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    /// Bounds as written: one for every element, or one each.
    pub(super) enum Bounds {
        One(f32),
        Each(Vec<f32>),
    }

    impl Bounds {
        /// How many are written.
        pub(super) fn len(&self) -> usize {
            match self {
                Bounds::One(_) => 1,
                Bounds::Each(each) => each.len(),
            }
        }
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Bound {
        Number(f32),
        Word(String),
    }

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Written {
        Each(Vec<Option<Bound>>),
        One(Option<Bound>),
    }

    fn number<E: Error>(bound: Option<Bound>, unbounded: f32) -> Result<f32, E> {
        match bound {
            Some(Bound::Number(x)) => Ok(x),
            None => Ok(unbounded),
            Some(Bound::Word(w)) => match w.to_ascii_lowercase().as_str() {
                "inf" | "+inf" | "infinity" | "+infinity" => Ok(f32::INFINITY),
                "-inf" | "-infinity" => Ok(f32::NEG_INFINITY),
                _ => Err(E::custom(format!("bound '{w}' is not a number, null, \"inf\" or \"-inf\""))),
            },
        }
    }

    fn read<'de, D: Deserializer<'de>>(d: D, unbounded: f32) -> Result<Bounds, D::Error> {
        Ok(match Written::deserialize(d)? {
            Written::One(bound) => Bounds::One(number(bound, unbounded)?),
            Written::Each(bounds) => Bounds::Each(bounds.into_iter().map(|b| number(b, unbounded)).collect::<Result<_, _>>()?),
        })
    }

    /// Writes each bound as the shortest decimal that reads back to its f32
    /// (π, stored as 3.1415927f32, is written 3.1415927): a format that
    /// widens an f32 to f64 first (TOML's) would write 3.1415927410125732,
    /// digits the job file never said.
    pub(super) fn write<S: Serializer>(bounds: &Bounds, s: S) -> Result<S::Ok, S::Error> {
        let decimal = |x: &f32| x.to_string().parse::<f64>().unwrap_or(f64::from(*x));
        match bounds {
            Bounds::One(x) => s.serialize_f64(decimal(x)),
            Bounds::Each(xs) => s.collect_seq(xs.iter().map(decimal)),
        }
    }

    pub(super) fn low<'de, D: Deserializer<'de>>(d: D) -> Result<Bounds, D::Error> {
        read(d, f32::NEG_INFINITY)
    }

    pub(super) fn high<'de, D: Deserializer<'de>>(d: D) -> Result<Bounds, D::Error> {
        read(d, f32::INFINITY)
    }
}

impl Space {
    /// A flat float32 box with these bounds.
    pub fn vector(low: Vec<f32>, high: Vec<f32>) -> Self {
        let shape = vec![low.len()];
        Space::Box { low, high, shape, dtype: Dtype::Float32 }
    }

    /// A box with the same bounds on every one of `dim` dimensions.
    pub fn uniform_box(dim: usize, low: f32, high: f32) -> Self {
        Space::vector(vec![low; dim], vec![high; dim])
    }

    /// An HWC uint8 frame, `height` x `width` x `channels`, pixels 0..=255.
    pub fn image(height: usize, width: usize, channels: usize) -> Self {
        let n = height * width * channels;
        Space::Box { low: vec![0.0; n], high: vec![255.0; n], shape: vec![height, width, channels], dtype: Dtype::Uint8 }
    }

    /// Numbers one element of this space occupies in a flat buffer:
    /// 1 for a discrete space (the index), the box's numbers, a dict's sum.
    pub fn flat_dim(&self) -> usize {
        match self {
            Space::Discrete { .. } => 1,
            Space::Box { low, .. } => low.len(),
            Space::Dict { spaces } => spaces.values().map(Space::flat_dim).sum(),
        }
    }

    /// Width of the encoding fed to networks: `n` (one-hot) for discrete
    /// spaces, the flat width otherwise.
    pub fn encoded_dim(&self) -> usize {
        match self {
            Space::Discrete { n } => *n,
            other => other.flat_dim(),
        }
    }

    /// Whether this is a `Discrete` space (its elements are indices, which
    /// networks see one-hot).
    pub fn is_discrete(&self) -> bool {
        matches!(self, Space::Discrete { .. })
    }

    /// The bounds of the flat form, element by element: a box's own, a
    /// dict's boxes' one after another; `None` for a discrete space.
    pub fn flat_bounds(&self) -> Option<(Vec<f32>, Vec<f32>)> {
        match self {
            Space::Discrete { .. } => None,
            Space::Box { low, high, .. } => Some((low.clone(), high.clone())),
            Space::Dict { spaces } => {
                let (mut low, mut high) = (Vec::new(), Vec::new());
                for (l, h) in spaces.values().filter_map(Space::flat_bounds) {
                    low.extend(l);
                    high.extend(h);
                }
                Some((low, high))
            }
        }
    }

    /// The boxes an element is made of, in flat order, with their keys: a
    /// dict's entries, or this space alone under the key "".
    pub fn parts(&self) -> Vec<(&str, &Space)> {
        match self {
            Space::Dict { spaces } => spaces.iter().map(|(key, space)| (key.as_str(), space)).collect(),
            other => vec![("", other)],
        }
    }

    /// Bytes one element takes stored in its parts' own types: one a uint8
    /// number, four a float (a discrete index is stored as a float).
    pub fn stored_bytes(&self) -> usize {
        self.parts()
            .iter()
            .map(|(_, part)| if matches!(part, Space::Box { dtype: Dtype::Uint8, .. }) { part.flat_dim() } else { 4 * part.flat_dim() })
            .sum()
    }

    /// Whether some part is a uint8 box: camera frames, which files store
    /// as bytes.
    pub fn has_frames(&self) -> bool {
        self.parts().iter().any(|(_, space)| matches!(space, Space::Box { dtype: Dtype::Uint8, .. }))
    }

    /// An image's height, width and channels, if this is one: a box of
    /// shape `[h, w, c]` (HWC, as gymnasium writes frames) or a uint8 box of
    /// shape `[h, w]` (one channel). Networks read these through their
    /// convolutional encoder.
    pub fn frame_shape(&self) -> Option<(usize, usize, usize)> {
        match self {
            Space::Box { shape, .. } if shape.len() == 3 => Some((shape[0], shape[1], shape[2])),
            Space::Box { shape, dtype: Dtype::Uint8, .. } if shape.len() == 2 => Some((shape[0], shape[1], 1)),
            _ => None,
        }
    }

    /// Whether this is a plain vector: a float32 box of one dimension, the
    /// only kind of box an action space may be.
    pub fn is_vector(&self) -> bool {
        matches!(self, Space::Box { shape, dtype: Dtype::Float32, .. } if shape.len() == 1)
    }

    /// Short human-readable form: `Discrete(2)`, `Box(4)`,
    /// `Box(64x64x3, uint8)`, `Dict(camera: Box(64x64x3, uint8), state: Box(9))`.
    pub fn describe(&self) -> String {
        match self {
            Space::Discrete { n } => format!("Discrete({n})"),
            Space::Box { low, .. } if self.is_vector() => format!("Box({})", low.len()),
            Space::Box { shape, dtype, .. } => {
                let dims: Vec<String> = shape.iter().map(usize::to_string).collect();
                format!("Box({}, {})", dims.join("x"), dtype.name())
            }
            Space::Dict { spaces } => {
                let entries: Vec<String> = spaces.iter().map(|(key, space)| format!("{key}: {}", space.describe())).collect();
                format!("Dict({})", entries.join(", "))
            }
        }
    }

    /// Checks a space declared from outside (a job file, a demo file): at
    /// least one and at most `max_dim` numbers in all, bounds that are
    /// numbers with low <= high (within 0..=255 for uint8), a dict of boxes
    /// with plain keys.
    pub fn validate(&self, max_dim: usize) -> Result<(), InvalidSpace> {
        match self {
            Space::Discrete { n } if *n == 0 || *n > max_dim => Err(InvalidSpace(format!("Discrete(n) needs n in 1..={max_dim}, got {n}"))),
            Space::Discrete { .. } => Ok(()),
            Space::Box { low, high, shape, dtype } => validate_box(low, high, shape, *dtype, max_dim),
            Space::Dict { spaces } => {
                if spaces.is_empty() {
                    return Err(InvalidSpace("a dict space needs at least one entry".into()));
                }
                for (key, space) in spaces {
                    let plain = !key.is_empty() && key.len() <= 64 && key.chars().all(|c| c.is_ascii_alphanumeric() || c == '_');
                    if !plain {
                        return Err(InvalidSpace(format!("dict key {key:?}: 1-64 letters, digits or '_'")));
                    }
                    if !matches!(space, Space::Box { .. }) {
                        return Err(InvalidSpace(format!("dict entry '{key}': irl's dict spaces hold boxes, got {}", space.describe())));
                    }
                    space.validate(max_dim).map_err(|e| InvalidSpace(format!("dict entry '{key}': {e}")))?;
                }
                match self.flat_dim() {
                    n if n > max_dim => Err(InvalidSpace(format!("a dict space holds at most {max_dim} numbers in all, got {n}"))),
                    _ => Ok(()),
                }
            }
        }
    }

    /// Checks an action space: discrete, or a plain float32 vector (a frame
    /// or a dict is something to observe, not to do).
    pub fn validate_action(&self, max_dim: usize) -> Result<(), InvalidSpace> {
        match self {
            Space::Discrete { .. } => self.validate(max_dim),
            _ if self.is_vector() => self.validate(max_dim),
            other => Err(InvalidSpace(format!("an action space is Discrete or a flat float32 Box, got {}", other.describe()))),
        }
    }

    /// Checks that `action` is a valid element of this space: an integer in
    /// range for discrete spaces, finite numbers of the right count for boxes
    /// (out-of-bound box actions are clipped by environments, as gymnasium's
    /// are, so they are not an error).
    pub fn check_action(&self, action: &[f32]) -> Result<(), InvalidAction> {
        match self {
            Space::Discrete { n } => {
                if action.len() != 1 {
                    return Err(InvalidAction(format!("expected 1 number for Discrete({n}), got {}", action.len())));
                }
                let a = action[0];
                // `as usize` saturates (NaN becomes 0), so the round trip
                // accepts exactly the integers 0..n, without a call to trunc.
                let index = a as usize;
                if !(index as f32 == a && index < *n) {
                    return Err(InvalidAction(format!("action {a} is not in Discrete({n}) (0..{n})")));
                }
                Ok(())
            }
            _ => {
                if action.len() != self.flat_dim() {
                    return Err(InvalidAction(format!(
                        "expected {} numbers for {}, got {}",
                        self.flat_dim(),
                        self.describe(),
                        action.len()
                    )));
                }
                if let Some(i) = action.iter().position(|a| !a.is_finite()) {
                    return Err(InvalidAction(format!("action element {i} is {} (not finite)", action[i])));
                }
                Ok(())
            }
        }
    }
}

fn validate_box(low: &[f32], high: &[f32], shape: &[usize], dtype: Dtype, max_dim: usize) -> Result<(), InvalidSpace> {
    if low.len() != high.len() {
        return Err(InvalidSpace(format!("low has {} bounds and high {}", low.len(), high.len())));
    }
    if shape.is_empty() || shape.len() > 4 || shape.contains(&0) {
        return Err(InvalidSpace(format!("shape {shape:?}: 1 to 4 dimensions, none of them 0")));
    }
    if shape.iter().product::<usize>() != low.len() {
        return Err(InvalidSpace(format!(
            "shape {shape:?} holds {} numbers, but there are {} bounds",
            shape.iter().product::<usize>(),
            low.len()
        )));
    }
    if low.is_empty() || low.len() > max_dim {
        return Err(InvalidSpace(format!("a box needs 1..={max_dim} numbers, got {}", low.len())));
    }
    let in_type = |x: f32| dtype == Dtype::Float32 || (0.0..=255.0).contains(&x);
    match low.iter().zip(high).position(|(l, h)| l.is_nan() || h.is_nan() || l > h || !in_type(*l) || !in_type(*h)) {
        Some(i) if dtype == Dtype::Uint8 => {
            Err(InvalidSpace(format!("element {i}: low {} and high {} are not uint8 bounds with 0 <= low <= high <= 255", low[i], high[i])))
        }
        Some(i) => Err(InvalidSpace(format!("dimension {i}: low {} and high {} are not bounds with low <= high", low[i], high[i]))),
        None => Ok(()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn discrete_actions_must_be_integers_in_range() {
        let s = Space::Discrete { n: 2 };
        assert!(s.check_action(&[0.0]).is_ok());
        assert!(s.check_action(&[1.0]).is_ok());
        assert!(s.check_action(&[2.0]).is_err());
        assert!(s.check_action(&[-1.0]).is_err());
        assert!(s.check_action(&[0.5]).is_err());
        assert!(s.check_action(&[f32::NAN]).is_err());
        assert!(s.check_action(&[0.0, 1.0]).is_err());
    }

    #[test]
    fn box_actions_must_be_finite() {
        let s = Space::uniform_box(2, -1.0, 1.0);
        assert!(s.check_action(&[0.3, 5.0]).is_ok());
        assert!(s.check_action(&[f32::NAN, 0.0]).is_err());
        assert!(s.check_action(&[0.0]).is_err());
        assert_eq!(s.encoded_dim(), 2);
        assert_eq!(Space::Discrete { n: 4 }.encoded_dim(), 4);
    }

    #[test]
    fn bounds_are_written_as_the_decimals_their_f32_holds() {
        let space = Space::vector(vec![-std::f32::consts::PI, f32::NEG_INFINITY], vec![std::f32::consts::PI, 0.1]);
        let toml = toml::to_string(&space).unwrap();
        assert!(toml.contains("low = [-3.1415927, -inf]") && toml.contains("high = [3.1415927, 0.1]"), "{toml}");
        assert_eq!(toml::from_str::<Space>(&toml).unwrap(), space);
        let json = serde_json::to_string(&space).unwrap();
        assert_eq!(json, r#"{"type":"box","low":[-3.1415927,null],"high":[3.1415927,0.1]}"#);
    }

    #[test]
    fn infinite_bounds_survive_json() {
        let space = Space::vector(vec![f32::NEG_INFINITY, -1.0], vec![f32::INFINITY, 2.5]);
        let json = serde_json::to_string(&space).unwrap();
        assert_eq!(json, r#"{"type":"box","low":[null,-1.0],"high":[null,2.5]}"#);
        assert_eq!(serde_json::from_str::<Space>(&json).unwrap(), space);
        let words = r#"{"type":"box","low":["-inf",-1],"high":["Infinity",2.5]}"#;
        assert_eq!(serde_json::from_str::<Space>(words).unwrap(), space);
        let bad = serde_json::from_str::<Space>(r#"{"type":"box","low":["lots"],"high":[1]}"#).unwrap_err();
        assert!(bad.to_string().contains("'lots'"), "{bad}");
    }

    #[test]
    fn declared_spaces_are_checked() {
        assert!(Space::uniform_box(3, f32::NEG_INFINITY, f32::INFINITY).validate(8).is_ok());
        assert!(Space::vector(vec![1.0], vec![0.0]).validate(8).unwrap_err().0.contains("low 1 and high 0"));
        assert!(Space::vector(vec![0.0; 2], vec![1.0]).validate(8).is_err());
        assert!(Space::uniform_box(9, 0.0, 1.0).validate(8).is_err());
        assert!(Space::vector(vec![f32::NAN], vec![1.0]).validate(8).is_err());
        assert!(Space::Discrete { n: 0 }.validate(8).is_err());
    }

    #[test]
    fn an_image_box_is_written_with_its_shape_and_one_bound_each_side() {
        let frame = Space::image(64, 48, 3);
        let json = serde_json::to_string(&frame).unwrap();
        assert_eq!(json, r#"{"type":"box","low":0.0,"high":255.0,"shape":[64,48,3],"dtype":"uint8"}"#);
        assert_eq!(serde_json::from_str::<Space>(&json).unwrap(), frame);
        assert_eq!(toml::from_str::<Space>(&toml::to_string(&frame).unwrap()).unwrap(), frame);
        assert_eq!((frame.flat_dim(), frame.describe()), (64 * 48 * 3, "Box(64x48x3, uint8)".to_string()));
        // gymnasium's Box(0, 1, (2, 2)) with per-element bounds given in full.
        let full = r#"{"type":"box","low":[0,0,0,-1],"high":1,"shape":[2,2]}"#;
        let Space::Box { low, high, shape, dtype } = serde_json::from_str::<Space>(full).unwrap() else { panic!("a box") };
        assert_eq!((low, high, shape, dtype), (vec![0.0, 0.0, 0.0, -1.0], vec![1.0; 4], vec![2, 2], Dtype::Float32));
    }

    #[test]
    fn shapes_that_disagree_with_their_bounds_or_are_absurd_are_refused() {
        let read = |json: &str| serde_json::from_str::<Space>(json).unwrap_err().to_string();
        assert!(read(r#"{"type":"box","low":[0,0,0],"high":1,"shape":[2,2]}"#).contains("low has 3 bounds for shape [2, 2]"));
        assert!(read(r#"{"type":"box","low":0,"high":1}"#).contains("needs a shape"));
        // Refused before a bound is expanded: no 2^64-element allocation.
        assert!(read(r#"{"type":"box","low":0,"high":1,"shape":[4294967296,4294967296]}"#).contains("more than 1048576 numbers"));
        // Many boxes each within the bound, together past it: refused before any is expanded.
        let entries: Vec<String> = (0..64).map(|k| format!(r#""e{k}":{{"type":"box","low":0,"high":1,"shape":[1024,1024]}}"#)).collect();
        let many = format!(r#"{{"type":"dict","spaces":{{{}}}}}"#, entries.join(","));
        assert!(read(&many).contains("the space holds more than 1048576 numbers"), "{}", read(&many));
        let big = serde_json::from_str::<Space>(r#"{"type":"box","low":0,"high":255,"shape":[512,512,3],"dtype":"uint8"}"#).unwrap();
        assert!(big.validate(65536).unwrap_err().0.contains("1..=65536 numbers, got 786432"));
        let bad_pixels = serde_json::from_str::<Space>(r#"{"type":"box","low":-1,"high":255,"shape":[2,2,1],"dtype":"uint8"}"#).unwrap();
        assert!(bad_pixels.validate(64).unwrap_err().0.contains("uint8 bounds"));
        let zero = serde_json::from_str::<Space>(r#"{"type":"box","low":[],"high":[],"shape":[0,3]}"#).unwrap();
        assert!(zero.validate(64).unwrap_err().0.contains("none of them 0"));
    }

    #[test]
    fn a_dict_flattens_its_boxes_in_key_order() {
        let json = r#"{"type":"dict","spaces":{"state":{"type":"box","low":[-1,-2],"high":[1,2]},
            "camera":{"type":"box","low":0,"high":255,"shape":[2,2,1],"dtype":"uint8"}}}"#;
        let space: Space = serde_json::from_str(json).unwrap();
        assert_eq!(space.describe(), "Dict(camera: Box(2x2x1, uint8), state: Box(2))");
        assert_eq!((space.flat_dim(), space.encoded_dim()), (6, 6));
        let (low, high) = space.flat_bounds().unwrap();
        assert_eq!((low, high), (vec![0.0, 0.0, 0.0, 0.0, -1.0, -2.0], vec![255.0, 255.0, 255.0, 255.0, 1.0, 2.0]));
        assert_eq!(serde_json::from_str::<Space>(&serde_json::to_string(&space).unwrap()).unwrap(), space);
        assert!(space.validate(64).is_ok());
        assert!(space.validate(5).unwrap_err().0.contains("at most 5 numbers in all, got 6"));
        assert!(space.validate_action(64).unwrap_err().0.contains("an action space is Discrete or a flat float32 Box"));
        let nested: Space = serde_json::from_str(r#"{"type":"dict","spaces":{"inner":{"type":"discrete","n":3}}}"#).unwrap();
        assert!(nested.validate(64).unwrap_err().0.contains("dict entry 'inner': irl's dict spaces hold boxes, got Discrete(3)"));
        let odd_key: Space = serde_json::from_str(r#"{"type":"dict","spaces":{"a b":{"type":"box","low":[0],"high":[1]}}}"#).unwrap();
        assert!(odd_key.validate(64).unwrap_err().0.contains(r#"dict key "a b""#));
        assert!(serde_json::from_str::<Space>(r#"{"type":"dict","spaces":{}}"#).unwrap().validate(64).is_err());
    }
}

/// A declared space that is not one, and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidSpace(pub String);

/// An action that is not an element of its space, and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidAction(pub String);
