//! Per-dataset defaults (docs/method.md, Per-dataset settings): what `--dataset NAME` fills in when a flag is
//! not given.

use crate::ogbench::{DatasetId, Family};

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

/// The planner's final-goal switch (path length in nodes) wherever a dataset does not set its own.
pub const FINAL_GOAL_NODES: usize = 2;

/// The paper's settings (App. D) of the manipulation datasets (scene, cube, puzzle); the other families state
/// how they differ.
const MANIPULATION: DatasetSettings = DatasetSettings {
    gamma: 0.99,
    tdr_expectile: 0.999,
    alpha: 1.0,
    way_steps: 48,
    te_thresh: 0.99,
    tdr_steps: 1_000_000,
    policy_steps: 1_000_000,
    batch: 1024,
    final_goal_nodes: FINAL_GOAL_NODES,
};

/// The transitions column whose first two values are the agent's xy, for maze datasets (`observation` for
/// state-based mazes, `qpos` for pixel mazes); none elsewhere.
pub fn xy_column(dataset: &str) -> Option<&'static str> {
    let id = DatasetId::parse(dataset);
    if !id.is_maze() {
        None
    } else if id.visual {
        Some("qpos")
    } else {
        Some("observation")
    }
}

/// Every OGBench dataset name (1.2.2) and the D4RL kitchen names, `-v0` included.
pub fn known_datasets() -> Vec<String> {
    let mut v = Vec::new();
    let mut add = |prefix: &str, a: &[&str], b: &[&str]| {
        for x in a {
            for y in b {
                v.push(format!("{prefix}{x}-{y}-v0"));
            }
        }
    };
    for visual in ["", "visual-"] {
        add(
            &format!("{visual}pointmaze-"),
            &["medium", "large", "giant", "teleport"],
            &["navigate", "stitch"],
        );
        add(
            &format!("{visual}antmaze-"),
            &["medium", "large", "giant", "teleport"],
            &["navigate", "stitch"],
        );
        add(
            &format!("{visual}antmaze-"),
            &["medium", "large", "teleport"],
            &["explore"],
        );
        add(
            &format!("{visual}humanoidmaze-"),
            &["medium", "large", "giant"],
            &["navigate", "stitch"],
        );
        add(
            &format!("{visual}antsoccer-"),
            &["arena", "medium"],
            &["navigate", "stitch"],
        );
        add(
            &format!("{visual}cube-"),
            &["single", "double", "triple", "quadruple"],
            &["play", "noisy"],
        );
        add(
            &format!("{visual}puzzle-"),
            &["3x3", "4x4", "4x5", "4x6"],
            &["play", "noisy"],
        );
        add(visual, &["scene"], &["play", "noisy"]);
    }
    for k in ["partial", "mixed", "complete"] {
        v.push(format!("kitchen-{k}-v0"));
    }
    v
}

/// The known dataset name closest to `name`, for a "did you mean" hint.
pub fn closest_dataset(name: &str) -> String {
    fn distance(a: &str, b: &str) -> usize {
        let b: Vec<char> = b.chars().collect();
        let mut prev: Vec<usize> = (0..=b.len()).collect();
        for (i, ca) in a.chars().enumerate() {
            let mut cur = vec![i + 1];
            for (j, &cb) in b.iter().enumerate() {
                cur.push(
                    (prev[j] + (ca != cb) as usize)
                        .min(prev[j + 1] + 1)
                        .min(cur[j] + 1),
                );
            }
            prev = cur;
        }
        prev[b.len()]
    }
    // edit distance, less the shared prefix (the family and maze a user typed are usually right)
    let score = |k: &str| {
        let prefix = name
            .chars()
            .zip(k.chars())
            .take_while(|(a, b)| a == b)
            .count();
        distance(name, k) as isize - prefix as isize
    };
    known_datasets()
        .into_iter()
        .min_by_key(|k| score(k))
        .expect("the list is not empty")
}

/// Settings for an OGBench / D4RL dataset name: exactly a known name (see [`known_datasets`]; a trailing
/// `.npz` or `-val` of a file name is ignored, and so is a missing `-v0`). None for anything else, and for
/// known datasets without defaults here (antsoccer).
pub fn for_dataset(name: &str) -> Option<DatasetSettings> {
    let n = name.trim_end_matches(".npz").trim_end_matches("-val");
    let full = if n.ends_with("-v0") {
        n.to_string()
    } else {
        format!("{n}-v0")
    };
    if !known_datasets().contains(&full) {
        return None;
    }
    let id = DatasetId::parse(n);
    let mut out = match id.family {
        _ if id.is_maze() => DatasetSettings {
            gamma: if id.size() == Some("giant") {
                0.995
            } else {
                0.99
            },
            alpha: if id.kind() == "explore" { 0.01 } else { 1.0 },
            way_steps: 8,
            ..MANIPULATION
        },
        Family::Scene | Family::Cube | Family::Puzzle => MANIPULATION,
        Family::Kitchen => DatasetSettings {
            tdr_expectile: 0.95,
            alpha: 10.0,
            te_thresh: 0.9,
            tdr_steps: 500_000,
            policy_steps: 500_000,
            final_goal_nodes: 1,
            ..MANIPULATION
        },
        _ => return None,
    };
    if id.visual {
        out.tdr_expectile = 0.95;
        out.te_thresh = 0.9;
        out.tdr_steps = 500_000;
        out.policy_steps = 500_000;
        out.batch = 256;
        if id.family == Family::Scene {
            out.way_steps = 24;
        }
    }
    Some(out)
}

/// The per-row shapes of a dataset's OGBench environment: what its files must hold and what the evaluation
/// feeds the policy.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EnvShapes {
    /// One observation (`[64, 64, 3]` for pixel datasets).
    pub observation: &'static [usize],
    /// Action width.
    pub action: usize,
    /// The file carries `button_states` (the state-based scene and puzzle files: the buttons' states are part of
    /// the simulator state the environment restores).
    pub button_states: bool,
}

/// Dataset family prefix, observation shape, action width (state-based datasets).
const FAMILY_SHAPES: [(&str, &[usize], usize); 13] = [
    ("pointmaze-", &[2], 2),
    ("antmaze-", &[29], 8),
    ("humanoidmaze-", &[69], 21),
    ("antsoccer-", &[42], 8),
    ("cube-single-", &[28], 5),
    ("cube-double-", &[37], 5),
    ("cube-triple-", &[46], 5),
    ("cube-quadruple-", &[55], 5),
    ("puzzle-3x3-", &[55], 5),
    ("puzzle-4x4-", &[83], 5),
    ("puzzle-4x5-", &[99], 5),
    ("puzzle-4x6-", &[115], 5),
    ("scene-", &[40], 5),
];

/// The environment shapes of a known dataset family (OGBench 1.2.2, read from `gymnasium.make(...)`'s
/// observation and action spaces); none where gas-etl does not know them (kitchen).
pub fn env_shapes(dataset: &str) -> Option<EnvShapes> {
    let id = DatasetId::parse(dataset);
    let base = format!("{}-", id.base);
    let (_, obs, action) = FAMILY_SHAPES
        .into_iter()
        .find(|(p, _, _)| base.starts_with(p))?;
    let observation: &'static [usize] = if id.visual { &[64, 64, 3] } else { obs };
    Some(EnvShapes {
        observation,
        action,
        button_states: !id.visual && matches!(id.family, Family::Scene | Family::Puzzle),
    })
}

/// The dataset families whose state observations are `width` wide, for a hint when a file does not fit.
pub fn families_with_observation_width(width: usize) -> Vec<String> {
    FAMILY_SHAPES
        .iter()
        .filter(|(_, o, _)| o == &[width])
        .map(|(p, _, _)| format!("{p}*"))
        .collect()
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
        // exact names only: a family prefix is not enough
        assert!(for_dataset("pointmaze-nosuch-v0").is_none());
        assert!(for_dataset("antmaze-xyz").is_none());
        assert!(
            for_dataset("antmaze-giant-stitch").is_some(),
            "-v0 may be left out"
        );
        let ant = env_shapes("antmaze-large-explore-v0").unwrap();
        assert_eq!((ant.observation, ant.action), (&[29][..], 8));
        assert_eq!(
            env_shapes("pointmaze-medium-stitch-v0")
                .unwrap()
                .observation,
            &[2]
        );
        assert_eq!(
            env_shapes("visual-scene-play-v0").unwrap().observation,
            &[64, 64, 3]
        );
        assert_eq!(env_shapes("scene-play-v0").unwrap().action, 5);
        assert!(env_shapes("kitchen-partial-v0").is_none());
        assert_eq!(
            closest_dataset("antmaze-large-stich-v0"),
            "antmaze-large-stitch-v0"
        );
    }
}
