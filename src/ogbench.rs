//! What gas-etl knows of OGBench's datasets, written once: a dataset name parsed into its family, size and
//! kind ([`DatasetId`], in place of matching name prefixes), the maze maps, and scene's objects (ogbench 1.2.2
//! `manipspace/envs/scene_env.py`, `compute_observation` and `compute_success`), which the evaluation's success
//! check, the subgoal test and ψ's object-twin figures all read.

use std::ops::Range;

/// A dataset's family: the environment it comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Family {
    PointMaze,
    AntMaze,
    HumanoidMaze,
    AntSoccer,
    Cube,
    Puzzle,
    Scene,
    /// D4RL's kitchen.
    Kitchen,
    /// A name of no family gas-etl knows.
    Other,
}

/// An OGBench (or D4RL kitchen) dataset name, parsed once: `[visual-]<family>[-<size>]-<kind>[-v0]`, with a file
/// name's `.npz` and `-val` ignored.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DatasetId {
    /// Pixel observations (`visual-…`).
    pub visual: bool,
    pub family: Family,
    /// The name without `visual-`, `-v0`, `-val` and `.npz`, e.g. `antmaze-large-navigate`.
    pub base: String,
}

impl DatasetId {
    pub fn parse(name: &str) -> DatasetId {
        let n = name.trim_end_matches(".npz").trim_end_matches("-val");
        let n = n.trim_end_matches("-v0");
        let visual = n.starts_with("visual-");
        let base = n.trim_start_matches("visual-").to_string();
        let family = match base.split('-').next().unwrap_or("") {
            "pointmaze" => Family::PointMaze,
            "antmaze" => Family::AntMaze,
            "humanoidmaze" => Family::HumanoidMaze,
            "antsoccer" => Family::AntSoccer,
            "cube" => Family::Cube,
            "puzzle" => Family::Puzzle,
            "scene" => Family::Scene,
            "kitchen" => Family::Kitchen,
            _ => Family::Other,
        };
        DatasetId {
            visual,
            family,
            base,
        }
    }

    /// A maze of the locomotion suite (point mass, ant or humanoid), where the agent's xy says where it is.
    pub fn is_maze(&self) -> bool {
        matches!(
            self.family,
            Family::PointMaze | Family::AntMaze | Family::HumanoidMaze
        )
    }

    /// The maze (`medium`, `large`, `giant`, `teleport`, `arena`) or the object count (`single`, `3x3`, …):
    /// the part between family and kind, where the name has one.
    pub fn size(&self) -> Option<&str> {
        let parts: Vec<&str> = self.base.split('-').collect();
        (parts.len() >= 3).then(|| parts[1])
    }

    /// How the data was collected: `navigate`, `stitch`, `explore`, `play`, `noisy`, or kitchen's `partial`, ….
    pub fn kind(&self) -> &str {
        self.base.rsplit('-').next().unwrap_or("")
    }
}

/// OGBench maze maps (1 = wall), from ogbench 1.2.2 `locomaze/maze.py`.
pub fn maze_map(name: &str) -> Option<Vec<Vec<u8>>> {
    let rows: &[&str] = match name {
        "medium" => &[
            "11111111", "10011001", "10010001", "11000111", "10010001", "10100101", "10001001",
            "11111111",
        ],
        "large" => &[
            "111111111111",
            "100001000001",
            "101101010101",
            "100000010001",
            "101111011101",
            "100101000001",
            "110101010111",
            "100100010001",
            "111111111111",
        ],
        "giant" => &[
            "1111111111111111",
            "1010000001100001",
            "1010110101001101",
            "1000100100010001",
            "1011101111110101",
            "1000100010000101",
            "1110101001010111",
            "1000100100010001",
            "1010101111110101",
            "1011100010001101",
            "1000001000100001",
            "1111111111111111",
        ],
        _ => return None,
    };
    Some(
        rows.iter()
            .map(|r| r.bytes().map(|b| b - b'0').collect())
            .collect(),
    )
}

/// The mazes whose maps gas-etl has ([`maze_map`]).
pub const MAZES: [&str; 3] = ["medium", "large", "giant"];

/// The cell (row i, column j) of a maze that holds the point `xy`: cells are squares of side 4 centred at
/// (4j − 4, 4i − 4) (ogbench 1.2.2 `locomaze/maze.py`, `xy_to_ij`); None left of or below the map.
fn maze_cell(xy: [f32; 2]) -> Option<(usize, usize)> {
    let index = |v: f32| {
        let k = ((v + 4.0 + 2.0) / 4.0).floor();
        (k >= 0.0 && k.is_finite()).then_some(k as usize)
    };
    Some((index(xy[1])?, index(xy[0])?))
}

/// Whether `xy` lies in a free cell of `map` (not in a wall, not outside the map).
pub fn in_free_cell(map: &[Vec<u8>], xy: [f32; 2]) -> bool {
    maze_cell(xy)
        .and_then(|(i, j)| map.get(i)?.get(j).copied())
        .is_some_and(|c| c == 0)
}

/// Steps per episode (observations, the terminal row included) of OGBench's locomotion data by kind and maze
/// (ogbench 1.2.2 `data_gen_scripts/commands.sh`, `--max_episode_steps`): navigate 1001 (2001 in the giant
/// maze), stitch 201, explore 501.
pub fn maze_episode_steps(kind: &str, maze: &str) -> Option<usize> {
    match (kind, maze) {
        ("navigate", "giant") => Some(2001),
        ("navigate", _) => Some(1001),
        ("stitch", _) => Some(201),
        ("explore", _) => Some(501),
        _ => None,
    }
}

/// The maze of a maze dataset whose map gas-etl has (`pointmaze-giant-stitch-v0` → `giant`).
pub fn maze_of_dataset(name: &str) -> Option<&'static str> {
    let id = DatasetId::parse(name);
    let size = id.size().filter(|_| id.is_maze())?;
    MAZES.into_iter().find(|m| *m == size)
}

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
    fn names_parse_into_family_size_and_kind() {
        let id = DatasetId::parse("visual-antmaze-giant-stitch-v0-val.npz");
        assert!(id.visual && id.is_maze());
        assert_eq!(
            (id.family, id.size(), id.kind(), id.base.as_str()),
            (
                Family::AntMaze,
                Some("giant"),
                "stitch",
                "antmaze-giant-stitch"
            )
        );
        let id = DatasetId::parse("scene-play-v0");
        assert_eq!(
            (id.family, id.size(), id.kind()),
            (Family::Scene, None, "play")
        );
        assert!(!id.visual && !id.is_maze());
        let id = DatasetId::parse("puzzle-4x5-noisy");
        assert_eq!(
            (id.family, id.size(), id.kind()),
            (Family::Puzzle, Some("4x5"), "noisy")
        );
        assert_eq!(
            DatasetId::parse("kitchen-partial-v0").family,
            Family::Kitchen
        );
        assert_eq!(DatasetId::parse("my-own-data").family, Family::Other);
    }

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
