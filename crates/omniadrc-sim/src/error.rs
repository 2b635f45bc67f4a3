//! The simulator's error type: every configuration problem names the scenario field it is
//! about, in the dotted path of the TOML file (`observer.order`, `disturbance.terms[2].times`).

use core::fmt;

/// Why a scenario could not be run.
#[derive(Clone, Debug, PartialEq)]
pub enum SimError {
    /// A field has a value outside its valid range, or fields contradict each other.
    /// Displays as `field: message`, e.g. `observer.order: must be in 1..=6, got 0`.
    Invalid {
        /// Dotted path of the offending field, as in the scenario file.
        field: String,
        /// What is wrong and what was given.
        message: String,
    },
    /// The scenario text could not be parsed (TOML syntax, unknown or ill-typed field); the
    /// message comes from the parser and names the field.
    Parse(String),
}

impl SimError {
    /// Shorthand for [`SimError::Invalid`].
    pub fn invalid(field: impl Into<String>, message: impl Into<String>) -> Self {
        Self::Invalid {
            field: field.into(),
            message: message.into(),
        }
    }

    /// The dotted field path for [`SimError::Invalid`], `None` for parse errors.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::Invalid { field, .. } => Some(field),
            Self::Parse(_) => None,
        }
    }
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Invalid { field, message } => write!(f, "{field}: {message}"),
            Self::Parse(message) => write!(f, "scenario could not be parsed: {message}"),
        }
    }
}

impl std::error::Error for SimError {}

/// `Ok` when `value` is finite, else an error naming `field`.
pub(crate) fn check_finite(field: &str, value: f64) -> Result<(), SimError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(SimError::invalid(
            field,
            format!("must be a finite number, got {value}"),
        ))
    }
}

/// `Ok` when `value` is finite and `≥ 0`, else an error naming `field`.
pub(crate) fn check_non_negative(field: &str, value: f64) -> Result<(), SimError> {
    check_finite(field, value)?;
    if value >= 0.0 {
        Ok(())
    } else {
        Err(SimError::invalid(
            field,
            format!("must be non-negative, got {value}"),
        ))
    }
}

/// `Ok` when `value` is finite and `> 0`, else an error naming `field`.
pub(crate) fn check_positive(field: &str, value: f64) -> Result<(), SimError> {
    check_finite(field, value)?;
    if value > 0.0 {
        Ok(())
    } else {
        Err(SimError::invalid(
            field,
            format!("must be positive, got {value}"),
        ))
    }
}

/// Checks a piecewise-linear table: at least one point, `times` strictly increasing and
/// finite, as many values as times. `field` is the table's path; errors name
/// `field.times` / `field.<values_name>`.
pub(crate) fn check_table(
    field: &str,
    times: &[f64],
    values_len: usize,
    values_name: &str,
) -> Result<(), SimError> {
    if times.is_empty() {
        return Err(SimError::invalid(
            format!("{field}.times"),
            "must hold at least one time",
        ));
    }
    if values_len != times.len() {
        return Err(SimError::invalid(
            format!("{field}.{values_name}"),
            format!(
                "must have as many entries as times ({}), got {values_len}",
                times.len()
            ),
        ));
    }
    for (i, &t) in times.iter().enumerate() {
        check_finite(&format!("{field}.times[{i}]"), t)?;
        if i > 0 && t <= times[i - 1] {
            return Err(SimError::invalid(
                format!("{field}.times[{i}]"),
                format!(
                    "times must increase strictly, got {t} after {}",
                    times[i - 1]
                ),
            ));
        }
    }
    Ok(())
}

/// Index `i` and weight `w` such that the linear interpolation of a table at `t` is
/// `(1 − w)·v[i] + w·v[i + 1]`; outside the table the end values are held (`w = 0`).
/// `times` must be non-empty and strictly increasing.
pub(crate) fn interpolation_weights(times: &[f64], t: f64) -> (usize, f64) {
    let n = times.len();
    if n == 1 || t <= times[0] {
        return (0, 0.0);
    }
    if t >= times[n - 1] {
        return (n - 1, 0.0);
    }
    // First index with times[j] > t; t lies in [times[j-1], times[j]).
    let j = times.partition_point(|&x| x <= t);
    let i = j - 1;
    let w = (t - times[i]) / (times[j] - times[i]);
    (i, w)
}

/// Linear interpolation of a scalar table at `t` (end values held outside).
pub(crate) fn interpolate_scalar(times: &[f64], values: &[f64], t: f64) -> f64 {
    let (i, w) = interpolation_weights(times, t);
    if w == 0.0 {
        values[i]
    } else {
        (1.0 - w) * values[i] + w * values[i + 1]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn display_names_the_field() {
        let e = SimError::invalid("observer.order", "must be in 1..=6, got 0");
        assert_eq!(e.to_string(), "observer.order: must be in 1..=6, got 0");
        assert_eq!(e.field(), Some("observer.order"));
    }

    #[test]
    fn tables_are_checked_and_interpolated() {
        assert!(check_table("a", &[], 0, "v").is_err());
        assert_eq!(
            check_table("a", &[0.0, 1.0], 3, "v").unwrap_err().field(),
            Some("a.v")
        );
        assert_eq!(
            check_table("a", &[0.0, 0.0], 2, "v").unwrap_err().field(),
            Some("a.times[1]")
        );
        let t = [0.0, 1.0, 3.0];
        let v = [0.0, 2.0, 0.0];
        assert_eq!(interpolate_scalar(&t, &v, -1.0), 0.0);
        assert_eq!(interpolate_scalar(&t, &v, 0.5), 1.0);
        assert_eq!(interpolate_scalar(&t, &v, 1.0), 2.0);
        assert_eq!(interpolate_scalar(&t, &v, 2.0), 1.0);
        assert_eq!(interpolate_scalar(&t, &v, 5.0), 0.0);
        assert_eq!(interpolate_scalar(&[2.0], &[7.0], 0.0), 7.0);
    }
}
