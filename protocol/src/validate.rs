//! Field errors that say which field broke which rule.

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};

/// One broken rule: the dotted path of the field and what it must be.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct FieldError {
    /// Dotted path from the top of the document, e.g. `params.m1` or `controller.poles[2]`.
    pub field: String,
    /// The rule, phrased as what the value must be, e.g. `must be > 0`.
    pub message: String,
}

/// Every rule a document breaks, collected (not just the first).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize, thiserror::Error)]
#[error("{}", render(.errors))]
pub struct ValidationErrors {
    /// The broken rules, in document order.
    pub errors: Vec<FieldError>,
}

fn render(errors: &[FieldError]) -> String {
    errors
        .iter()
        .map(|e| format!("{}: {}", e.field, e.message))
        .collect::<Vec<_>>()
        .join("; ")
}

impl ValidationErrors {
    /// An empty collection.
    pub fn new() -> Self {
        Self::default()
    }

    /// Records that `field` breaks `message`.
    pub fn push(&mut self, field: impl Into<String>, message: impl Into<String>) {
        self.errors.push(FieldError {
            field: field.into(),
            message: message.into(),
        });
    }

    /// `Ok(())` when nothing was recorded.
    pub fn into_result(self) -> Result<(), ValidationErrors> {
        if self.errors.is_empty() {
            Ok(())
        } else {
            Err(self)
        }
    }

    /// True when no rule is broken.
    pub fn is_empty(&self) -> bool {
        self.errors.is_empty()
    }

    /// Checks that `v` is finite and inside `[lo, hi]` (either bound inclusive or exclusive).
    pub fn range(&mut self, field: &str, v: f64, lo: Bound, hi: Bound) {
        if !v.is_finite() {
            self.push(field, "must be a finite number");
            return;
        }
        let lo_ok = match lo {
            Bound::Incl(b) => v >= b,
            Bound::Excl(b) => v > b,
            Bound::None => true,
        };
        let hi_ok = match hi {
            Bound::Incl(b) => v <= b,
            Bound::Excl(b) => v < b,
            Bound::None => true,
        };
        if !(lo_ok && hi_ok) {
            self.push(field, describe(lo, hi));
        }
    }

    /// Checks that an angle (rad) is finite and within ±[`ANGLE_LIMIT_RAD`].
    pub fn angle(&mut self, field: &str, v: f64) {
        self.range(
            field,
            v,
            Bound::Incl(-ANGLE_LIMIT_RAD),
            Bound::Incl(ANGLE_LIMIT_RAD),
        );
    }

    /// Checks that every entry is finite.
    pub fn finite(&mut self, field: &str, values: &[f64]) {
        if values.iter().any(|v| !v.is_finite()) {
            self.push(field, "must contain only finite numbers");
        }
    }

    /// Checks that a square matrix (as rows) is finite, symmetric and positive semi-definite
    /// (`definite` = positive definite), with a tolerance scaled to its size.
    pub fn covariance<const N: usize>(&mut self, field: &str, m: &[[f64; N]; N], definite: bool) {
        let flat: Vec<f64> = m.iter().flatten().copied().collect();
        if flat.iter().any(|v| !v.is_finite()) {
            self.push(field, "must contain only finite numbers");
            return;
        }
        let scale = flat
            .iter()
            .fold(0.0_f64, |a, v| a.max(v.abs()))
            .max(f64::MIN_POSITIVE);
        for (i, row) in m.iter().enumerate() {
            for (j, v) in row.iter().enumerate().take(i) {
                if (v - m[j][i]).abs() > 1e-12 * scale {
                    self.push(field, "must be symmetric");
                    return;
                }
            }
        }
        // Cholesky with a small shift for semi-definiteness: fails exactly when the
        // matrix has an eigenvalue below -tol (definite: at or below +tol).
        let tol = 1e-12 * scale;
        let shift = if definite { -tol } else { tol };
        let mut l = [[0.0_f64; N]; N];
        for i in 0..N {
            for j in 0..=i {
                let mut s = m[i][j] + if i == j { shift } else { 0.0 };
                for (lik, ljk) in l[i][..j].iter().zip(&l[j][..j]) {
                    s -= lik * ljk;
                }
                if i == j {
                    if s <= 0.0 {
                        if definite || s < -tol {
                            self.push(
                                field,
                                if definite {
                                    "must be positive definite"
                                } else {
                                    "must be positive semi-definite"
                                },
                            );
                            return;
                        }
                        l[i][i] = 0.0;
                    } else {
                        l[i][i] = s.sqrt();
                    }
                } else {
                    l[i][j] = if l[j][j] > 0.0 { s / l[j][j] } else { 0.0 };
                }
            }
        }
    }
}

/// One side of an allowed interval.
#[derive(Debug, Clone, Copy)]
pub enum Bound {
    /// The value may equal this bound.
    Incl(f64),
    /// The value must be strictly beyond this bound.
    Excl(f64),
    /// No bound on this side.
    None,
}

fn describe(lo: Bound, hi: Bound) -> String {
    match (lo, hi) {
        (Bound::Excl(a), Bound::None) => format!("must be > {a}"),
        (Bound::Incl(a), Bound::None) => format!("must be >= {a}"),
        (Bound::None, Bound::Excl(b)) => format!("must be < {b}"),
        (Bound::None, Bound::Incl(b)) => format!("must be <= {b}"),
        (lo, hi) => {
            let l = match lo {
                Bound::Incl(a) => format!("{a} <= value"),
                Bound::Excl(a) => format!("{a} < value"),
                Bound::None => "value".to_string(),
            };
            let h = match hi {
                Bound::Incl(b) => format!(" <= {b}"),
                Bound::Excl(b) => format!(" < {b}"),
                Bound::None => String::new(),
            };
            format!("must satisfy {l}{h}")
        }
    }
}

/// A document that can check its own physical and structural rules.
pub trait Validate {
    /// Appends every broken rule to `errs`, naming fields under `prefix` (e.g. `params`).
    fn validate_into(&self, prefix: &str, errs: &mut ValidationErrors);

    /// Validates from the top (fields named without a prefix).
    fn validate(&self) -> Result<(), ValidationErrors> {
        let mut errs = ValidationErrors::new();
        self.validate_into("", &mut errs);
        errs.into_result()
    }
}

/// The widest angle (rad) a reference, an initial angle or a command may name: ±2π, one
/// turn either way from the horizontal. The one place the rule is written.
pub const ANGLE_LIMIT_RAD: f64 = 2.0 * std::f64::consts::PI;

/// Whether an angle (rad) is finite and within ±[`ANGLE_LIMIT_RAD`].
pub fn angle_ok(v: f64) -> bool {
    v.is_finite() && v.abs() <= ANGLE_LIMIT_RAD
}

/// Joins a prefix and a field name with a dot (no leading dot at the top).
pub fn join(prefix: &str, field: &str) -> String {
    if prefix.is_empty() {
        field.to_string()
    } else {
        format!("{prefix}.{field}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn range_messages_name_the_rule() {
        let mut e = ValidationErrors::new();
        e.range("m1", -1.0, Bound::Excl(0.0), Bound::Incl(100.0));
        e.range("m2", f64::NAN, Bound::Excl(0.0), Bound::None);
        e.range("d1", 0.0, Bound::Incl(0.0), Bound::None);
        assert_eq!(e.errors.len(), 2);
        assert_eq!(e.errors[0].field, "m1");
        assert_eq!(e.errors[0].message, "must satisfy 0 < value <= 100");
        assert_eq!(e.errors[1].message, "must be a finite number");
    }

    #[test]
    fn covariance_checks() {
        let mut e = ValidationErrors::new();
        e.covariance("a", &[[1.0, 0.0], [0.0, 0.0]], false);
        assert!(e.is_empty(), "PSD with a zero eigenvalue is semi-definite");
        e.covariance("b", &[[1.0, 0.0], [0.0, 0.0]], true);
        assert_eq!(e.errors[0].message, "must be positive definite");
        e.covariance("c", &[[1.0, 2.0], [2.0, 1.0]], false);
        assert_eq!(e.errors[1].message, "must be positive semi-definite");
        e.covariance("d", &[[1.0, 0.5], [0.4, 1.0]], false);
        assert_eq!(e.errors[2].message, "must be symmetric");
    }
}
