//! Range checks on configuration fields, in one style for every
//! configuration file (scenarios, planners, training, encodings): each
//! check names its field by its path in the code, through
//! [`field!`](crate::field), so
//! renaming a field renames the message with it, and each says what the
//! field must be in the same words.
//!
//! ```
//! use common::{check, field};
//! struct Dwa { horizon_s: f32 }
//! struct Planner { dwa: Dwa }
//! let cfg = Planner { dwa: Dwa { horizon_s: -1.0 } };
//! let bad = check::positive(field!(cfg.dwa.horizon_s)).unwrap_err();
//! assert_eq!(bad.to_string(), "field `dwa.horizon_s` = -1: must be a finite number > 0");
//! ```

/// A field outside what it may be.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("field `{field}` = {value}: {reason}")]
pub struct Bad {
    /// Its path in the file, e.g. `dwa.horizon_s`.
    pub field: &'static str,
    pub value: String,
    pub reason: String,
}

/// `field!(cfg.dwa.horizon_s)`: the field's path in the file
/// (`"dwa.horizon_s"`: the path after the first name) and its value;
/// `field!("encoding", self.sectors)` puts a section's name in front
/// (`"encoding.sectors"`) for a section checked on its own.
#[macro_export]
macro_rules! field {
    ($section:literal, $root:ident . $($f:ident).+) => {
        (concat!($section, ".", stringify!($($f).+)), $root.$($f).+)
    };
    ($root:ident . $($f:ident).+) => {
        (stringify!($($f).+), $root.$($f).+)
    };
}

fn bad(field: &'static str, value: impl std::fmt::Display, reason: impl Into<String>) -> Bad {
    Bad {
        field,
        value: value.to_string(),
        reason: reason.into(),
    }
}

/// A finite number above 0.
pub fn positive<V: Into<f64> + Copy + std::fmt::Display>(
    (field, v): (&'static str, V),
) -> Result<(), Bad> {
    let x: f64 = v.into();
    if x.is_finite() && x > 0.0 {
        Ok(())
    } else {
        Err(bad(field, v, "must be a finite number > 0"))
    }
}

/// A finite number at or above 0.
pub fn non_negative<V: Into<f64> + Copy + std::fmt::Display>(
    (field, v): (&'static str, V),
) -> Result<(), Bad> {
    let x: f64 = v.into();
    if x.is_finite() && x >= 0.0 {
        Ok(())
    } else {
        Err(bad(field, v, "must be a finite number >= 0"))
    }
}

/// A number in `[lo, hi]` (a probability: `[0, 1]`).
pub fn within<V: Into<f64> + Copy + std::fmt::Display>(
    (field, v): (&'static str, V),
    lo: V,
    hi: V,
) -> Result<(), Bad> {
    let (x, l, h): (f64, f64, f64) = (v.into(), lo.into(), hi.into());
    if (l..=h).contains(&x) {
        Ok(())
    } else {
        Err(bad(field, v, format!("must lie in [{lo}, {hi}]")))
    }
}

/// A count in `lo..=hi`.
pub fn count<V: PartialOrd + Copy + std::fmt::Display>(
    (field, v): (&'static str, V),
    lo: V,
    hi: V,
) -> Result<(), Bad> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err(bad(field, v, format!("must lie in {lo}..={hi}")))
    }
}

/// A field that fails a rule of its own (`reason` says which).
pub fn rule<V: std::fmt::Display>(
    ok: bool,
    (field, v): (&'static str, V),
    reason: impl Into<String>,
) -> Result<(), Bad> {
    if ok {
        Ok(())
    } else {
        Err(bad(field, v, reason))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Inner {
        x: f32,
        n: usize,
    }
    struct Outer {
        inner: Inner,
    }

    #[test]
    fn each_check_names_the_field_as_the_file_does_and_says_what_it_must_be() {
        let c = Outer {
            inner: Inner { x: f32::NAN, n: 0 },
        };
        assert_eq!(field!(c.inner.x).0, "inner.x");
        assert_eq!(field!("section", c.inner.n).0, "section.inner.n");
        let e = positive(field!(c.inner.x)).unwrap_err();
        assert_eq!(
            e.to_string(),
            "field `inner.x` = NaN: must be a finite number > 0"
        );
        assert!(non_negative(("z", 0.0f32)).is_ok() && non_negative(("z", -0.1f32)).is_err());
        assert!(positive(("z", f64::INFINITY)).is_err());
        assert_eq!(
            within(("p", 1.5f32), 0.0, 1.0).unwrap_err().reason,
            "must lie in [0, 1]"
        );
        assert!(within(("p", 1.0f32), 0.0, 1.0).is_ok());
        assert!(within(("p", f32::NAN), 0.0, 1.0).is_err());
        assert_eq!(
            count(field!(c.inner.n), 1, 16).unwrap_err().to_string(),
            "field `inner.n` = 0: must lie in 1..=16"
        );
        assert!(rule(true, ("r", 3), "never").is_ok());
        assert_eq!(rule(false, ("r", 3), "odd").unwrap_err().reason, "odd");
    }
}
