//! Observation and action spaces, as in gymnasium: `Discrete(n)` and `Box`.

use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case")]
pub enum Space {
    /// Integers `0..n`. Actions of this space travel as one number.
    Discrete { n: usize },
    /// A box of real vectors with per-dimension bounds (possibly infinite).
    Box { low: Vec<f32>, high: Vec<f32> },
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
}

/// An action that is not an element of its space, and why.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidAction(pub String);
