//! Whether a file is of the dataset it is named as, checked before an ingest that names its dataset (a
//! pipeline's, or `gas-etl ingest --dataset`): first its observation and action widths, from the archive's
//! headers; then, for a maze dataset, its content: the maze its xy positions fit and the length of its episodes.
//! A file of another maze of the same agent, or of another kind of data (navigate, stitch, explore), has the
//! widths of the dataset's own and would otherwise train without complaint.

use std::path::Path;
use std::sync::mpsc::sync_channel;

use super::npz::{self, ArrayHeader, NpyDtype, NpzError};
use super::{IngestError, settings};
use crate::ogbench::{self, DatasetId, Family};

/// A file is of another maze when more than this share of its positions lie outside its dataset's maze's free
/// cells while another maze holds all but [`FITS`] of them (the agent never stands inside a wall).
const OFF_MAZE: f64 = 0.02;
const FITS: f64 = 0.005;
/// The share of episodes that must have one length for that length to say which kind of data the file is.
const MODAL: f64 = 0.9;

/// Refuse a PointMaze or AntMaze file whose positions fit another maze than `dataset`'s, or whose episodes have
/// the length of another kind of data. Files this cannot judge pass (the ingest itself refuses broken ones):
/// other families, no float observations, or episodes of a length no OGBench recipe uses.
pub fn check_maze_content(input: &Path, dataset: &str) -> Result<(), IngestError> {
    let id = DatasetId::parse(dataset);
    if id.visual || !matches!(id.family, Family::PointMaze | Family::AntMaze) {
        return Ok(());
    }
    let Some(maze) = ogbench::maze_of_dataset(dataset) else {
        return Ok(());
    };
    let headers = npz::list_arrays(input).map_err(archive_err(input))?;
    let obs = headers
        .iter()
        .find(|h| h.key == "observations" && h.dtype == NpyDtype::F32 && h.row_elems() >= 2);
    let term = headers.iter().find(|h| h.key == "terminals");
    let (Some(obs), Some(term)) = (obs, term) else {
        return Ok(());
    };
    let not_this = |detail: String| IngestError::NotThisDataset {
        file: input.to_path_buf(),
        dataset: dataset.to_string(),
        detail,
    };
    let off = off_maze_shares(input, obs)?;
    let own = off[maze_index(maze)];
    if own > OFF_MAZE
        && let Some((other, share)) = ogbench::MAZES
            .iter()
            .zip(&off)
            .filter(|(m, s)| **m != maze && **s <= FITS)
            .min_by(|a, b| a.1.total_cmp(b.1))
    {
        return Err(not_this(format!(
            "{:.1}% of its xy positions lie in walls or outside the {maze} maze, {:.1}% outside the {other} \
             maze: it is data of the {other} maze",
            100.0 * own,
            100.0 * share
        )));
    }
    let lengths = episode_lengths(input, term)?;
    let kind = id.kind();
    if let (Some((steps, share)), Some(want)) = (
        modal_length(&lengths),
        ogbench::maze_episode_steps(kind, maze),
    ) && share >= MODAL
        && steps != want
        && let Some(other) = ["navigate", "stitch", "explore"]
            .into_iter()
            .find(|k| ogbench::maze_episode_steps(k, maze) == Some(steps))
    {
        return Err(not_this(format!(
            "{:.0}% of its {} episodes are {steps} steps long, as OGBench's {other} data of the {maze} maze; \
             {kind} episodes are {want}",
            100.0 * share,
            lengths.len()
        )));
    }
    Ok(())
}

/// Refuse a file whose observation or action shape is not that of `dataset`'s environment (for example an
/// AntMaze file under a PointMaze pipeline), from the archive's headers alone, before any work. Datasets whose
/// shapes gas-etl does not know (see [`settings::env_shapes`]) pass.
pub fn check_env_shapes(input: &Path, dataset: &str) -> Result<(), IngestError> {
    let Some(want) = settings::env_shapes(dataset) else {
        return Ok(());
    };
    let headers = npz::list_arrays(input).map_err(|e| IngestError::Archive {
        file: input.to_path_buf(),
        source: e,
    })?;
    if want.button_states && !headers.iter().any(|h| h.key == "button_states") {
        return Err(IngestError::NotThisDataset {
            file: input.to_path_buf(),
            dataset: dataset.to_string(),
            detail: format!(
                "it has no `button_states`, which every {dataset} file carries beside its observations (the \
                 buttons' states are part of the state; regenerate it with scripts/ogbench-generate.sh {dataset})"
            ),
        });
    }
    for (key, expected) in [
        ("observations", want.observation.to_vec()),
        ("actions", vec![want.action]),
    ] {
        let Some(h) = headers.iter().find(|h| h.key == key) else {
            continue; // the ingest itself names a missing key
        };
        let found: Vec<u64> = h.shape.iter().skip(1).copied().collect();
        if found
            .iter()
            .map(|&d| d as usize)
            .ne(expected.iter().copied())
        {
            let families = match found.as_slice() {
                [w] if key == "observations" => {
                    settings::families_with_observation_width(*w as usize)
                }
                _ => Vec::new(),
            };
            let hint = if families.is_empty() {
                String::new()
            } else {
                format!(" (that is the width of {})", families.join(", "))
            };
            return Err(IngestError::NotThisDataset {
                file: input.to_path_buf(),
                dataset: dataset.to_string(),
                detail: format!(
                    "`{key}` rows have shape {found:?} but {dataset} has {expected:?}{hint}"
                ),
            });
        }
    }
    Ok(())
}

fn archive_err(input: &Path) -> impl Fn(NpzError) -> IngestError + '_ {
    move |source| IngestError::Archive {
        file: input.to_path_buf(),
        source,
    }
}

fn maze_index(maze: &str) -> usize {
    ogbench::MAZES
        .iter()
        .position(|m| *m == maze)
        .expect("a maze of MAZES")
}

/// Each of [`ogbench::MAZES`]: the share of the file's positions (observation columns 0 and 1) outside its free
/// cells.
fn off_maze_shares(input: &Path, obs: &ArrayHeader) -> Result<Vec<f64>, IngestError> {
    let maps: Vec<Vec<Vec<u8>>> = ogbench::MAZES
        .iter()
        .map(|m| ogbench::maze_map(m).expect("every maze of MAZES has a map"))
        .collect();
    let mut off = vec![0u64; maps.len()];
    let mut rows = 0u64;
    let row_bytes = obs.row_bytes();
    each_chunk(input, obs, |chunk| {
        for row in chunk.chunks_exact(row_bytes) {
            let f =
                |k: usize| f32::from_le_bytes(row[4 * k..4 * k + 4].try_into().expect("4 bytes"));
            let xy = [f(0), f(1)];
            for (n, map) in off.iter_mut().zip(&maps) {
                *n += u64::from(!ogbench::in_free_cell(map, xy));
            }
            rows += 1;
        }
    })?;
    Ok(off.iter().map(|&n| n as f64 / rows.max(1) as f64).collect())
}

/// The number of rows of each episode (the terminal row included); rows after the last terminal are left out.
fn episode_lengths(input: &Path, term: &ArrayHeader) -> Result<Vec<usize>, IngestError> {
    let row_bytes = term.row_bytes().max(1);
    let mut lengths = Vec::new();
    let mut run = 0usize;
    each_chunk(input, term, |chunk| {
        for flag in chunk.chunks_exact(row_bytes) {
            run += 1;
            if flag.iter().any(|&b| b != 0) {
                lengths.push(run);
                run = 0;
            }
        }
    })?;
    Ok(lengths)
}

/// The most common length and the share of episodes that have it (the shortest on a tie).
fn modal_length(lengths: &[usize]) -> Option<(usize, f64)> {
    let mut sorted = lengths.to_vec();
    sorted.sort_unstable();
    let mut best: Option<(usize, usize)> = None;
    for run in sorted.chunk_by(|a, b| a == b) {
        if best.is_none_or(|(_, n)| run.len() > n) {
            best = Some((run[0], run.len()));
        }
    }
    best.map(|(len, n)| (len, n as f64 / lengths.len() as f64))
}

/// Stream the array `h` of `input` through `f`, chunk by chunk.
fn each_chunk(input: &Path, h: &ArrayHeader, mut f: impl FnMut(&[u8])) -> Result<(), IngestError> {
    let chunk_rows = ((8usize << 20) / h.row_bytes().max(1)).clamp(16, 65536);
    std::thread::scope(|scope| {
        let (tx, rx) = sync_channel(2);
        scope.spawn(move || npz::stream_rows(input, &h.key, chunk_rows, tx));
        for msg in rx {
            f(&msg.map_err(archive_err(input))?);
        }
        Ok(())
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_modal_length_is_the_most_common_one_with_its_share() {
        assert_eq!(modal_length(&[]), None);
        assert_eq!(modal_length(&[201, 201, 201, 150]), Some((201, 0.75)));
        assert_eq!(modal_length(&[501, 1001]), Some((501, 0.5)));
    }

    #[test]
    fn free_cells_follow_ogbench_xy_to_ij() {
        let medium = ogbench::maze_map("medium").unwrap();
        // cell (1, 1) is free and centred at (0, 0); (0, 0) is the outer wall at (-4, -4)
        assert!(ogbench::in_free_cell(&medium, [0.0, 0.0]));
        assert!(ogbench::in_free_cell(&medium, [1.9, -1.9]));
        assert!(!ogbench::in_free_cell(&medium, [-4.0, -4.0]));
        assert!(
            !ogbench::in_free_cell(&medium, [-6.5, 0.0]),
            "left of the map"
        );
        assert!(
            !ogbench::in_free_cell(&medium, [100.0, 0.0]),
            "right of the map"
        );
        assert!(!ogbench::in_free_cell(&medium, [f32::NAN, 0.0]));
        // every free cell's centre is free in its own map, every wall's centre is not
        for m in ogbench::MAZES {
            let map = ogbench::maze_map(m).unwrap();
            for (i, row) in map.iter().enumerate() {
                for (j, &c) in row.iter().enumerate() {
                    let xy = [4.0 * j as f32 - 4.0, 4.0 * i as f32 - 4.0];
                    assert_eq!(ogbench::in_free_cell(&map, xy), c == 0, "{m} ({i}, {j})");
                }
            }
        }
    }
}
