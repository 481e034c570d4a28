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

/// A doc comment as one line (its lines joined by spaces): how `gas-etl defaults` and the flags show a setting's
/// description.
pub fn one_line(doc: &str) -> String {
    doc.split_whitespace().collect::<Vec<_>>().join(" ")
}

/// The description of setting `field` of the settings type `T` (its doc comment, one line, without the final
/// full stop, as clap shows doc comments): the help text of a flag that sets it, so that the setting is described
/// once. Panics if `T` has no such field (the CLI's help test builds every flag).
pub fn doc<T: documented::DocumentedFields>(field: &str) -> String {
    match T::get_field_docs(field) {
        Ok(d) => one_line(d).trim_end_matches('.').to_string(),
        Err(e) => panic!("{}: {e}", std::any::type_name::<T>()),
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

/// This machine's memory in bytes (`MemTotal` of /proc/meminfo), when it can be read.
pub fn machine_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let kib: u64 = text
        .lines()
        .find_map(|l| l.strip_prefix("MemTotal:"))?
        .trim()
        .strip_suffix("kB")?
        .trim()
        .parse()
        .ok()?;
    Some(kib * 1024)
}

/// Training `nets` networks of hidden `widths` at `batch` rows fits in `memory` bytes; the error names `hidden`
/// or `batch`, whichever term of the need is larger. The need is a lower
/// bound from the layer sizes alone: five copies of the weights between hidden layers (the network, its
/// target, the gradients and Adam's two moments) and three values per hidden unit and batch row (the
/// activation, its normalisation and its gradient), 4 bytes each. Refusing here stops a run before any work
/// instead of aborting on an allocation after the earlier stages ran.
pub fn training_fits(
    batch: usize,
    widths: &[usize],
    nets: usize,
    memory: Option<u64>,
) -> Result<(), ParamError> {
    let Some(memory) = memory else {
        return Ok(());
    };
    let weights: f64 = widths
        .windows(2)
        .map(|w| w[0] as f64 * w[1] as f64)
        .sum::<f64>();
    let units: f64 = widths.iter().map(|w| *w as f64).sum();
    let (nets_f, batch_f) = (nets as f64, batch as f64);
    let (weight_bytes, activation_bytes) = (5.0 * weights, 3.0 * batch_f * units);
    let need = 4.0 * nets_f * (weight_bytes + activation_bytes);
    if need <= memory as f64 {
        return Ok(());
    }
    // the setting whose term dominates is the one to change
    let field = if activation_bytes > weight_bytes {
        "batch"
    } else {
        "hidden"
    };
    let gb = |b: f64| b / 1e9;
    Err(ParamError::new(
        field,
        format!(
            "{widths:?} at batch {batch} needs at least {:.1} GB to train ({nets} network(s) × (5 copies × {weights:.3e} \
             weights + 3 × {batch} rows × {units} units) × 4 bytes), more than this machine's {:.1} GB",
            gb(need),
            gb(memory as f64)
        ),
        "use narrower layers or a smaller batch (the paper trains [512, 512, 512] at batch 1024)",
    ))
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

    #[test]
    fn training_that_cannot_fit_is_refused_with_its_arithmetic() {
        let gb24 = Some(24_000_000_000);
        assert!(training_fits(1024, &[512, 512, 512], 2, gb24).is_ok());
        assert!(training_fits(1024, &[512, 512, 512], 2, None).is_ok());
        let e = training_fits(1024, &[60000, 60000], 2, gb24).unwrap_err();
        assert_eq!(e.field, "hidden");
        assert!(
            e.problem.contains("146.9 GB") && e.problem.contains("24.0 GB"),
            "{e}"
        );
        let e = training_fits(100_000_000, &[512, 512, 512], 2, gb24).unwrap_err();
        assert_eq!(e.field, "batch");
        assert!(e.problem.contains("batch 100000000"), "{e}");
        assert!(training_fits(256, &[4_000_000_000, 4_000_000_000], 1, gb24).is_err());
    }
}
