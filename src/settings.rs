//! Per-dataset defaults (docs/method.md, Per-dataset settings): what `--dataset NAME` fills in when a flag is
//! not given.

use serde::Serialize;

/// The paper's settings for one dataset family.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DatasetSettings {
    /// Discount γ.
    pub gamma: f64,
    /// TDR expectile τ.
    pub tdr_expectile: f64,
    /// BC weight α of the actor.
    pub alpha: f64,
    /// H_TD ("way steps").
    pub way_steps: u32,
    /// θ_TE.
    pub te_thresh: f64,
    /// TDR training steps.
    pub tdr_steps: u64,
    /// Policy training steps.
    pub policy_steps: u64,
    /// Batch size.
    pub batch: usize,
    /// Final-goal switch: path length (nodes) at or below which the true goal is used.
    pub final_goal_nodes: usize,
}

const fn s(
    gamma: f64,
    tau: f64,
    alpha: f64,
    h: u32,
    theta: f64,
    steps: u64,
    batch: usize,
) -> DatasetSettings {
    DatasetSettings {
        gamma,
        tdr_expectile: tau,
        alpha,
        way_steps: h,
        te_thresh: theta,
        tdr_steps: steps,
        policy_steps: steps,
        batch,
        final_goal_nodes: 2,
    }
}

/// Settings for an OGBench / D4RL dataset name (with or without `-v0`, `visual-` prefix honoured).
/// None for an unknown family.
pub fn for_dataset(name: &str) -> Option<DatasetSettings> {
    let n = name.trim_end_matches(".npz").trim_end_matches("-val");
    let visual = n.starts_with("visual-");
    let base = n.trim_start_matches("visual-");
    let giant = base.contains("giant");
    let maze = base.starts_with("antmaze")
        || base.starts_with("pointmaze")
        || base.starts_with("humanoidmaze");
    let mut out = if maze {
        let gamma = if giant { 0.995 } else { 0.99 };
        let alpha = if base.contains("explore") { 0.01 } else { 1.0 };
        s(gamma, 0.999, alpha, 8, 0.99, 1_000_000, 1024)
    } else if base.starts_with("scene") {
        s(0.99, 0.999, 1.0, 48, 0.99, 1_000_000, 1024)
    } else if base.starts_with("kitchen") {
        let mut k = s(0.99, 0.95, 10.0, 48, 0.9, 500_000, 1024);
        k.final_goal_nodes = 1;
        k
    } else if base.starts_with("cube") || base.starts_with("puzzle") {
        s(0.99, 0.999, 1.0, 48, 0.99, 1_000_000, 1024)
    } else {
        return None;
    };
    if visual {
        out.tdr_expectile = 0.95;
        out.te_thresh = 0.9;
        out.tdr_steps = 500_000;
        out.policy_steps = 500_000;
        out.batch = 256;
        if base.starts_with("scene") {
            out.way_steps = 24;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_table() {
        let g = for_dataset("antmaze-giant-stitch-v0").unwrap();
        assert_eq!((g.gamma, g.way_steps, g.te_thresh), (0.995, 8, 0.99));
        assert_eq!(for_dataset("antmaze-large-explore-v0").unwrap().alpha, 0.01);
        assert_eq!(for_dataset("scene-play-v0").unwrap().way_steps, 48);
        let k = for_dataset("kitchen-partial-v0").unwrap();
        assert_eq!(
            (k.alpha, k.te_thresh, k.tdr_expectile, k.final_goal_nodes),
            (10.0, 0.9, 0.95, 1)
        );
        let v = for_dataset("visual-scene-play-v0").unwrap();
        assert_eq!((v.way_steps, v.batch, v.te_thresh), (24, 256, 0.9));
        assert_eq!(
            for_dataset("pointmaze-giant-stitch-v0").unwrap().gamma,
            0.995
        );
        assert!(for_dataset("mystery").is_none());
    }
}
