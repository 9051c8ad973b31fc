//! Observation and action spaces, as in gymnasium: `Discrete(n)` and `Box`.

use serde::{Deserialize, Serialize};

/// An observation or action space, as gymnasium's; JSON tags it by `type`:
/// `{"type":"discrete","n":2}`, `{"type":"box","low":[...],"high":[...]}`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Space {
    /// Integers `0..n`. Actions of this space travel as one number.
    Discrete {
        /// How many integers: at least 1 in a valid space ([`Space::validate`]).
        n: usize,
    },
    /// A box of real vectors with per-dimension bounds (possibly infinite).
    /// JSON has no infinity: serde_json writes an infinite bound as `null`,
    /// and a `null` reads back as -inf in `low` and +inf in `high`; the
    /// strings "inf", "-inf", "+inf", "infinity" (any case) are read too.
    Box {
        /// Lower bound of each dimension (-inf: unbounded below); its length
        /// is the box's dimension.
        #[serde(deserialize_with = "bounds::low", serialize_with = "bounds::write")]
        low: Vec<f32>,
        /// Upper bound of each dimension (+inf: unbounded above), as many as
        /// `low`'s.
        #[serde(deserialize_with = "bounds::high", serialize_with = "bounds::write")]
        high: Vec<f32>,
    },
}

/// Box bounds from numbers, `null` (unbounded on that side) or strings.
mod bounds {
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Bound {
        Number(f32),
        Word(String),
    }

    fn read<'de, D: Deserializer<'de>>(d: D, unbounded: f32) -> Result<Vec<f32>, D::Error> {
        let bounds: Vec<Option<Bound>> = Vec::deserialize(d)?;
        bounds
            .into_iter()
            .map(|b| match b {
                Some(Bound::Number(x)) => Ok(x),
                None => Ok(unbounded),
                Some(Bound::Word(w)) => match w.to_ascii_lowercase().as_str() {
                    "inf" | "+inf" | "infinity" | "+infinity" => Ok(f32::INFINITY),
                    "-inf" | "-infinity" => Ok(f32::NEG_INFINITY),
                    _ => Err(D::Error::custom(format!("bound '{w}' is not a number, null, \"inf\" or \"-inf\""))),
                },
            })
            .collect()
    }

    /// Writes each bound as the shortest decimal that reads back to its f32
    /// (π, stored as 3.1415927f32, is written 3.1415927): a format that
    /// widens an f32 to f64 first (TOML's) would write 3.1415927410125732,
    /// digits the job file never said.
    pub(super) fn write<S: Serializer>(bounds: &[f32], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(bounds.iter().map(|x| x.to_string().parse::<f64>().unwrap_or(f64::from(*x))))
    }

    pub(super) fn low<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        read(d, f32::NEG_INFINITY)
    }

    pub(super) fn high<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        read(d, f32::INFINITY)
    }
}

impl Space {
    /// A box with the same bounds on every one of `dim` dimensions.
    pub fn uniform_box(dim: usize, low: f32, high: f32) -> Self {
        Space::Box { low: vec![low; dim], high: vec![high; dim] }
    }

    /// Numbers one element of this space occupies in a flat buffer:
    /// 1 for a discrete space (the index), the dimension for a box.
    pub fn flat_dim(&self) -> usize {
        match self {
            Space::Discrete { .. } => 1,
            Space::Box { low, .. } => low.len(),
        }
    }

    /// Width of the encoding fed to networks: `n` (one-hot) for discrete
    /// spaces, the dimension for boxes.
    pub fn encoded_dim(&self) -> usize {
        match self {
            Space::Discrete { n } => *n,
            Space::Box { low, .. } => low.len(),
        }
    }

    /// Whether this is a `Discrete` space (its elements are indices, which
    /// networks see one-hot).
    pub fn is_discrete(&self) -> bool {
        matches!(self, Space::Discrete { .. })
    }

    /// Short human-readable form, e.g. `Discrete(2)` or `Box(4)`.
    pub fn describe(&self) -> String {
        match self {
            Space::Discrete { n } => format!("Discrete({n})"),
            Space::Box { low, .. } => format!("Box({})", low.len()),
        }
    }

    /// Checks a space declared from outside (a job file, a demo file): at
    /// least one and at most `max_dim` dimensions, bounds that are numbers
    /// with low <= high.
    pub fn validate(&self, max_dim: usize) -> Result<(), InvalidSpace> {
        match self {
            Space::Discrete { n } if *n == 0 || *n > max_dim => Err(InvalidSpace(format!("Discrete(n) needs n in 1..={max_dim}, got {n}"))),
            Space::Discrete { .. } => Ok(()),
            Space::Box { low, high } => {
                if low.len() != high.len() {
                    return Err(InvalidSpace(format!("low has {} bounds and high {}", low.len(), high.len())));
                }
                if low.is_empty() || low.len() > max_dim {
                    return Err(InvalidSpace(format!("a box needs 1..={max_dim} dimensions, got {}", low.len())));
                }
                match low.iter().zip(high).position(|(l, h)| l.is_nan() || h.is_nan() || l > h) {
                    Some(i) => {
                        Err(InvalidSpace(format!("dimension {i}: low {} and high {} are not bounds with low <= high", low[i], high[i])))
                    }
                    None => Ok(()),
                }
            }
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
            Space::Box { low, .. } => {
                if action.len() != low.len() {
                    return Err(InvalidAction(format!("expected {} numbers for Box({}), got {}", low.len(), low.len(), action.len())));
                }
                if let Some(i) = action.iter().position(|a| !a.is_finite()) {
                    return Err(InvalidAction(format!("action element {i} is {} (not finite)", action[i])));
                }
                Ok(())
            }
        }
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
        let space = Space::Box { low: vec![-std::f32::consts::PI, f32::NEG_INFINITY], high: vec![std::f32::consts::PI, 0.1] };
        let toml = toml::to_string(&space).unwrap();
        assert!(toml.contains("low = [-3.1415927, -inf]") && toml.contains("high = [3.1415927, 0.1]"), "{toml}");
        assert_eq!(toml::from_str::<Space>(&toml).unwrap(), space);
        let json = serde_json::to_string(&space).unwrap();
        assert_eq!(json, r#"{"type":"box","low":[-3.1415927,null],"high":[3.1415927,0.1]}"#);
    }

    #[test]
    fn infinite_bounds_survive_json() {
        let space = Space::Box { low: vec![f32::NEG_INFINITY, -1.0], high: vec![f32::INFINITY, 2.5] };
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
        assert!(Space::Box { low: vec![1.0], high: vec![0.0] }.validate(8).unwrap_err().0.contains("low 1 and high 0"));
        assert!(Space::Box { low: vec![0.0; 2], high: vec![1.0] }.validate(8).is_err());
        assert!(Space::uniform_box(9, 0.0, 1.0).validate(8).is_err());
        assert!(Space::Box { low: vec![f32::NAN], high: vec![1.0] }.validate(8).is_err());
        assert!(Space::Discrete { n: 0 }.validate(8).is_err());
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
