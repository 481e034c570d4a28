//! The one error of parameter checking, shared by every stage's `XParams::check()`: it names the settings
//! field (as pipeline files spell it), what is wrong with the value and the fix, in the library's words. The
//! binary maps fields to its flags (`way_steps` → `--way-steps`), pipeline files to `[section] field`.

use serde::Deserialize;

/// A parameter outside what its stage accepts.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} {problem}; fix: {fix}")]
pub struct ParamError {
    /// The settings field, as in pipeline files and `gas-etl defaults` (`way_steps`, `hidden`, …).
    pub field: &'static str,
    /// What is wrong, with the value given (`must be ≥ 1 (got 0)`).
    pub problem: String,
    /// How to correct it.
    pub fix: String,
}

impl ParamError {
    pub fn new(field: &'static str, problem: impl Into<String>, fix: impl Into<String>) -> Self {
        Self {
            field,
            problem: problem.into(),
            fix: fix.into(),
        }
    }
}

/// `v` is a whole number ≥ 1.
pub fn at_least_one(field: &'static str, v: u64, example: &str) -> Result<(), ParamError> {
    if v == 0 {
        return Err(ParamError::new(
            field,
            "must be ≥ 1 (got 0)",
            format!("give a whole number ≥ 1, e.g. {example}"),
        ));
    }
    Ok(())
}

/// `v` is finite and > 0.
pub fn positive(field: &'static str, v: f64, example: &str) -> Result<(), ParamError> {
    if !(v.is_finite() && v > 0.0) {
        return Err(ParamError::new(
            field,
            format!("must be a finite number > 0 (got {v})"),
            format!("give e.g. {example}"),
        ));
    }
    Ok(())
}

/// `v` is finite and ≥ 0.
pub fn non_negative(field: &'static str, v: f64, example: &str) -> Result<(), ParamError> {
    if !(v.is_finite() && v >= 0.0) {
        return Err(ParamError::new(
            field,
            format!("must be a finite number ≥ 0 (got {v})"),
            format!("give e.g. {example}"),
        ));
    }
    Ok(())
}

/// `v` lies in the open interval (0, 1).
pub fn open_unit(field: &'static str, v: f64, example: &str) -> Result<(), ParamError> {
    if !(0.0 < v && v < 1.0) {
        return Err(ParamError::new(
            field,
            format!("must lie in (0, 1) (got {v})"),
            format!("give e.g. {example}"),
        ));
    }
    Ok(())
}

/// `v` lies in (0, 1].
pub fn unit_rate(field: &'static str, v: f64, example: &str) -> Result<(), ParamError> {
    if !(0.0 < v && v <= 1.0) {
        return Err(ParamError::new(
            field,
            format!("must lie in (0, 1] (got {v})"),
            format!("give e.g. {example}"),
        ));
    }
    Ok(())
}

/// Layer widths: at least one, each ≥ 1.
pub fn widths(field: &'static str, v: &[usize]) -> Result<(), ParamError> {
    if v.is_empty() || v.contains(&0) {
        return Err(ParamError::new(
            field,
            format!("must list one or more widths ≥ 1 (got {v:?})"),
            "give e.g. [512, 512, 512]",
        ));
    }
    Ok(())
}

/// H_TD, the subgoal horizon in steps: a whole number ≥ 1.
pub fn way_steps(v: u32) -> Result<(), ParamError> {
    if v == 0 {
        return Err(ParamError::new(
            "way_steps",
            "must be ≥ 1 (got 0)",
            "give H_TD as a whole number of steps, e.g. 8 (mazes) or 48 (manipulation)",
        ));
    }
    Ok(())
}

/// Deserialise a step count written as a whole number (`8`) or, as files of gas-etl 0.3 and earlier did, a
/// whole float (`8.0`).
pub fn whole_u32<'de, D: serde::Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
    use serde::de::Error;
    let v = serde_json::Value::deserialize(d)?;
    let whole = match (v.as_u64(), v.as_f64()) {
        (Some(n), _) => u32::try_from(n).ok(),
        (None, Some(f)) if f.fract() == 0.0 && (0.0..=u32::MAX as f64).contains(&f) => {
            Some(f as u32)
        }
        _ => None,
    };
    whole.ok_or_else(|| {
        let shown = v.as_f64().map_or(v.to_string(), |f| format!("{f}"));
        D::Error::custom(format!(
            "H_TD must be a whole number of steps from 1 to {} (got {shown})",
            u32::MAX
        ))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn errors_name_the_field_and_the_fix() {
        let e = positive("lr", -1.0, "3e-4").unwrap_err();
        assert_eq!(e.field, "lr");
        assert_eq!(
            e.to_string(),
            "lr must be a finite number > 0 (got -1); fix: give e.g. 3e-4"
        );
        assert!(positive("lr", f64::NAN, "1").is_err());
        assert!(positive("lr", f64::INFINITY, "1").is_err());
        assert!(positive("lr", 1e-9, "1").is_ok());
        assert!(open_unit("gamma", 1.0, "0.99").is_err());
        assert!(open_unit("gamma", 0.0, "0.99").is_err());
        assert!(open_unit("gamma", f64::NAN, "0.99").is_err());
        assert!(open_unit("gamma", 0.99, "0.99").is_ok());
        assert!(unit_rate("polyak", 1.0, "0.005").is_ok());
        assert!(unit_rate("polyak", 0.0, "0.005").is_err());
        assert!(non_negative("alpha", 0.0, "1").is_ok());
        assert!(non_negative("alpha", -0.1, "1").is_err());
        assert!(at_least_one("batch", 0, "1024").is_err());
        assert!(at_least_one("batch", 1, "1024").is_ok());
        assert!(widths("hidden", &[]).is_err());
        assert!(widths("hidden", &[512, 0]).is_err());
        assert!(widths("hidden", &[8]).is_ok());
        assert_eq!(way_steps(0).unwrap_err().field, "way_steps");
        assert!(way_steps(1).is_ok());
    }

    #[derive(serde::Deserialize)]
    struct H {
        #[serde(deserialize_with = "whole_u32")]
        h: u32,
    }

    #[test]
    fn step_counts_accept_whole_floats_only() {
        let h = |t: &str| serde_json::from_str::<H>(t).map(|x| x.h);
        assert_eq!(h(r#"{"h": 8}"#).unwrap(), 8);
        assert_eq!(h(r#"{"h": 8.0}"#).unwrap(), 8);
        assert!(h(r#"{"h": 8.5}"#).is_err());
        assert!(h(r#"{"h": -1}"#).is_err());
        assert!(h(r#"{"h": "8"}"#).is_err());
        assert!(h(r#"{"h": 5000000000}"#).is_err());
    }
}
