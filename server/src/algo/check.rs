//! Range checks for the algorithms' configuration tables: each error names
//! the field as the job file spells it (`trpo.max_kl`).

/// An invalid field: (its dotted name, what is wrong).
pub type FieldError = (String, String);

/// The checks of one table, e.g. `Table("ppo")`.
pub struct Table(pub &'static str);

impl Table {
    fn bad(&self, field: &str, message: String) -> Result<(), FieldError> {
        Err((format!("{}.{field}", self.0), message))
    }

    /// Finite and > 0.
    pub fn positive(&self, fields: &[(&str, f64)]) -> Result<(), FieldError> {
        for &(field, v) in fields {
            if !(v.is_finite() && v > 0.0) {
                return self.bad(field, format!("must be a positive number, got {v}"));
            }
        }
        Ok(())
    }

    /// Finite and >= 0.
    pub fn non_negative(&self, fields: &[(&str, f64)]) -> Result<(), FieldError> {
        for &(field, v) in fields {
            if !(v.is_finite() && v >= 0.0) {
                return self.bad(field, format!("must be a non-negative number, got {v}"));
            }
        }
        Ok(())
    }

    /// In [0, 1] (discounts, λ).
    pub fn unit_interval(&self, fields: &[(&str, f64)]) -> Result<(), FieldError> {
        for &(field, v) in fields {
            if !(0.0..=1.0).contains(&v) {
                return self.bad(field, format!("must be in [0, 1], got {v}"));
            }
        }
        Ok(())
    }

    /// Counts of at least 1.
    pub fn at_least_one(&self, fields: &[(&str, usize)]) -> Result<(), FieldError> {
        for &(field, v) in fields {
            if v == 0 {
                return self.bad(field, "must be at least 1".into());
            }
        }
        Ok(())
    }

    /// Hidden-layer widths of at least 1.
    pub fn widths(&self, fields: &[(&str, &[usize])]) -> Result<(), FieldError> {
        for &(field, widths) in fields {
            if widths.contains(&0) {
                return self.bad(field, "layer widths must be at least 1".into());
            }
        }
        Ok(())
    }
}
