//! What gas-etl knows of OGBench's observation layouts, written once: scene's objects (ogbench 1.2.2
//! `manipspace/envs/scene_env.py`, `compute_observation` and `compute_success`), which the evaluation's success
//! check, the subgoal test and ψ's object-twin figures all read.

use std::ops::Range;

/// Width of scene's observation: 19 proprioceptive values, then the objects.
pub const SCENE_OBS_WIDTH: usize = 40;

/// The environment's success tolerance for the effector and every pose, in metres.
pub const SCENE_TOLERANCE_M: f32 = 0.04;

/// The effector position's dims (scaled ×10 in the observation).
pub const SCENE_EFFECTOR: Range<usize> = 12..15;

/// How an object's state shows in the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ObjectKind {
    /// A pose whose first `measured` dims the success check compares, stored ×`scale` (observation units per
    /// metre).
    Pose { measured: usize, scale: f32 },
    /// A button: its on/off state as a one-hot pair (the first two dims).
    Button,
}

/// One object of scene's observation.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneObject {
    /// The name the evaluation table's `missed` column and the figures use.
    pub name: &'static str,
    /// All of the object's dims in the observation.
    pub dims: Range<usize>,
    pub kind: ObjectKind,
}

/// scene's objects in observation order: the cube (position ×10 about (0.425, 0, 0), quaternion, cos/sin yaw),
/// two buttons (one-hot state, position, velocity each), the drawer (position ×18, velocity) and the window
/// (position ×15, velocity).
pub const SCENE_OBJECTS: [SceneObject; 5] = [
    SceneObject {
        name: "cube",
        dims: 19..28,
        kind: ObjectKind::Pose {
            measured: 3,
            scale: 10.0,
        },
    },
    SceneObject {
        name: "button_0",
        dims: 28..30,
        kind: ObjectKind::Button,
    },
    SceneObject {
        name: "button_1",
        dims: 32..34,
        kind: ObjectKind::Button,
    },
    SceneObject {
        name: "drawer",
        dims: 36..37,
        kind: ObjectKind::Pose {
            measured: 1,
            scale: 18.0,
        },
    },
    SceneObject {
        name: "window",
        dims: 38..39,
        kind: ObjectKind::Pose {
            measured: 1,
            scale: 15.0,
        },
    },
];

impl SceneObject {
    /// Does the object of `obs` match that of `goal` by the environment's success check: the same button
    /// state, or the measured pose within [`SCENE_TOLERANCE_M`]?
    pub fn matches(&self, obs: &[f32], goal: &[f32]) -> bool {
        let i = self.dims.start;
        match self.kind {
            ObjectKind::Button => (obs[i] > obs[i + 1]) == (goal[i] > goal[i + 1]),
            ObjectKind::Pose { measured, scale } => within(obs, goal, i..i + measured, scale),
        }
    }
}

/// Whether dims `r` of `obs` and `goal`, stored ×`scale`, lie within [`SCENE_TOLERANCE_M`] of each other.
pub fn within(obs: &[f32], goal: &[f32], r: Range<usize>, scale: f32) -> bool {
    r.map(|i| (obs[i] - goal[i]).powi(2)).sum::<f32>().sqrt() / scale <= SCENE_TOLERANCE_M
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_objects_tile_the_observation_after_the_arm_in_order() {
        let mut end = 19;
        for o in &SCENE_OBJECTS {
            assert!(o.dims.start >= end, "{} overlaps the one before", o.name);
            end = o.dims.end;
            if let ObjectKind::Pose { measured, .. } = o.kind {
                assert!(measured <= o.dims.len());
            }
        }
        assert!(end <= SCENE_OBS_WIDTH);
    }

    #[test]
    fn a_pose_matches_within_four_centimetres_and_a_button_by_its_state() {
        let mut obs = vec![0f32; SCENE_OBS_WIDTH];
        let goal = obs.clone();
        let drawer = &SCENE_OBJECTS[3];
        obs[36] = 0.039 * 18.0;
        assert!(drawer.matches(&obs, &goal));
        obs[36] = 0.041 * 18.0;
        assert!(!drawer.matches(&obs, &goal));
        let button = &SCENE_OBJECTS[1];
        let mut on = vec![0f32; SCENE_OBS_WIDTH];
        on[28] = 1.0;
        assert!(!button.matches(&on, &goal));
        assert!(button.matches(&on, &on));
    }
}
