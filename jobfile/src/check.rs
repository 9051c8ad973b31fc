//! Range checks of one table's fields; each error names the field as the
//! job file spells it (`trpo.max_kl`).

use crate::SpecError;

/// Hidden layers a network may have, and units a layer may have: beyond
/// these the weights alone outgrow what a server should hold for one job.
pub const MAX_LAYERS: usize = 16;
/// Units one hidden layer may have at most.
pub const MAX_LAYER_WIDTH: usize = 4096;

/// The checks of one table, e.g. `Table("ppo")`.
pub struct Table(pub &'static str);

impl Table {
    /// An error of this table's `field`, named `<table>.<field>`
    /// (`dynamics.ensemble`): for the checks the helpers below do not cover.
    pub fn error(&self, field: &str, message: impl Into<String>) -> SpecError {
        SpecError::new(format!("{}.{field}", self.0), message)
    }

    fn fail(&self, field: &str, message: String) -> Result<(), SpecError> {
        Err(self.error(field, message))
    }

    /// Finite and > 0.
    pub fn positive(&self, fields: &[(&str, f64)]) -> Result<(), SpecError> {
        for &(field, v) in fields {
            if !(v.is_finite() && v > 0.0) {
                return self.fail(field, format!("must be a positive number, got {v}"));
            }
        }
        Ok(())
    }

    /// Finite and >= 0.
    pub fn non_negative(&self, fields: &[(&str, f64)]) -> Result<(), SpecError> {
        for &(field, v) in fields {
            if !(v.is_finite() && v >= 0.0) {
                return self.fail(field, format!("must be a non-negative number, got {v}"));
            }
        }
        Ok(())
    }

    /// Finite, if given.
    pub fn finite(&self, fields: &[(&str, Option<f64>)]) -> Result<(), SpecError> {
        for &(field, v) in fields {
            if let Some(v) = v.filter(|v| !v.is_finite()) {
                return self.fail(field, format!("must be a finite number, got {v}"));
            }
        }
        Ok(())
    }

    /// In [0, 1] (discounts, λ, fractions).
    pub fn unit_interval(&self, fields: &[(&str, f64)]) -> Result<(), SpecError> {
        for &(field, v) in fields {
            if !(0.0..=1.0).contains(&v) {
                return self.fail(field, format!("must be in [0, 1], got {v}"));
            }
        }
        Ok(())
    }

    /// Strictly between 0 and 1 (a share that must leave some of each kind).
    pub fn open_unit_interval(&self, fields: &[(&str, f64)]) -> Result<(), SpecError> {
        for &(field, v) in fields {
            if !(v > 0.0 && v < 1.0) {
                return self.fail(field, format!("must be between 0 and 1 (exclusive), got {v}"));
            }
        }
        Ok(())
    }

    /// Counts of at least 1.
    pub fn at_least_one(&self, fields: &[(&str, u64)]) -> Result<(), SpecError> {
        for &(field, v) in fields {
            if v == 0 {
                return self.fail(field, "must be at least 1".into());
            }
        }
        Ok(())
    }

    /// Counts the server can hold: at most `max` each.
    pub fn at_most(&self, fields: &[(&str, u64, u64)]) -> Result<(), SpecError> {
        for &(field, v, max) in fields {
            if v > max {
                return self.fail(field, format!("{v} is beyond what one server can hold; at most {max}"));
            }
        }
        Ok(())
    }

    /// Hidden-layer lists: each width from 1 to [`MAX_LAYER_WIDTH`], at most
    /// [`MAX_LAYERS`] layers.
    pub fn widths(&self, fields: &[(&str, &[usize])]) -> Result<(), SpecError> {
        for &(field, widths) in fields {
            if widths.contains(&0) {
                return self.fail(field, "layer widths must be at least 1".into());
            }
            if widths.len() > MAX_LAYERS {
                return self.fail(field, format!("{} layers; at most {MAX_LAYERS}", widths.len()));
            }
            if let Some(w) = widths.iter().find(|w| **w > MAX_LAYER_WIDTH) {
                return self.fail(field, format!("a layer of {w} units; at most {MAX_LAYER_WIDTH}"));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_table_and_field() {
        let t = Table("ppo");
        assert_eq!(t.positive(&[("learning_rate", -1.0)]).unwrap_err().field, "ppo.learning_rate");
        assert!(t.positive(&[("learning_rate", f64::NAN)]).is_err());
        assert!(t.unit_interval(&[("gamma", 1.0)]).is_ok());
        assert_eq!(t.widths(&[("hidden", &[64, 5000])]).unwrap_err().message, "a layer of 5000 units; at most 4096");
        assert!(t.widths(&[("hidden", &[8; 17])]).is_err());
        assert_eq!(t.at_most(&[("epochs", 10_001, 10_000)]).unwrap_err().field, "ppo.epochs");
        assert!(t.finite(&[("target_kl", Some(f64::INFINITY))]).is_err());
    }
}
