//! Does ψ measure temporal distance? `gas-etl tdr-eval` compares ‖ψ(s) − ψ(g)‖ with the true shortest
//! free-space distance through an OGBench maze, against the straight-line xy baseline.
//!
//! Ground truth is exact for the point agent: free space is the union of the maze's free cells (cell (i, j) of
//! side 4 centred at (4j − 4, 4i − 4), maps in [`crate::ogbench::maze_map`]), and a shortest path between two
//! points bends only at wall corners, so distances come from the visibility graph of the wall corners
//! (Floyd–Warshall once) plus each point's visible corners.

use serde::Serialize;

use crate::ogbench::{
    DatasetId, Family, ObjectKind, SCENE_OBJECTS, SCENE_OBS_WIDTH, SCENE_TOLERANCE_M,
};

/// Exact shortest paths through a maze.
pub struct Maze {
    walls: Vec<[f64; 4]>, // x0, y0, x1, y1
    corners: Vec<[f64; 2]>,
    dist: Vec<f64>, // corner × corner
}

impl Maze {
    pub fn new(map: &[Vec<u8>]) -> Self {
        // Walls are grown by DELTA so that two walls sharing an edge leave no gap between them, and path
        // vertices sit EPS off each wall corner, inside the free quadrant (distances change by O(EPS)).
        const DELTA: f64 = 5e-5;
        const EPS: f64 = 1e-4;
        let mut walls = Vec::new();
        let mut raw_corners: Vec<[f64; 2]> = Vec::new();
        for (i, row) in map.iter().enumerate() {
            for (j, &c) in row.iter().enumerate() {
                if c == 1 {
                    let (cx, cy) = (4.0 * j as f64 - 4.0, 4.0 * i as f64 - 4.0);
                    walls.push([
                        cx - 2.0 - DELTA,
                        cy - 2.0 - DELTA,
                        cx + 2.0 + DELTA,
                        cy + 2.0 + DELTA,
                    ]);
                    for (dx, dy) in [(-2.0, -2.0), (-2.0, 2.0), (2.0, -2.0), (2.0, 2.0)] {
                        let p = [cx + dx, cy + dy];
                        if !raw_corners.iter().any(|q| q[0] == p[0] && q[1] == p[1]) {
                            raw_corners.push(p);
                        }
                    }
                }
            }
        }
        let inside_wall = |q: [f64; 2]| {
            walls
                .iter()
                .any(|w| q[0] > w[0] && q[0] < w[2] && q[1] > w[1] && q[1] < w[3])
        };
        let mut corners = Vec::new();
        for p in &raw_corners {
            for (dx, dy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                if !inside_wall([p[0] + 0.5 * dx, p[1] + 0.5 * dy]) {
                    corners.push([p[0] + EPS * dx, p[1] + EPS * dy]);
                }
            }
        }
        let n = corners.len();
        let mut m = Maze {
            walls,
            corners,
            dist: vec![f64::INFINITY; n * n],
        };
        for a in 0..n {
            m.dist[a * n + a] = 0.0;
            for b in a + 1..n {
                if m.visible(m.corners[a], m.corners[b]) {
                    let d = euclid(m.corners[a], m.corners[b]);
                    m.dist[a * n + b] = d;
                    m.dist[b * n + a] = d;
                }
            }
        }
        for k in 0..n {
            for a in 0..n {
                let ak = m.dist[a * n + k];
                if !ak.is_finite() {
                    continue;
                }
                for b in 0..n {
                    let v = ak + m.dist[k * n + b];
                    if v < m.dist[a * n + b] {
                        m.dist[a * n + b] = v;
                    }
                }
            }
        }
        m
    }

    /// Does the segment p–q avoid every wall's open interior?
    pub fn visible(&self, p: [f64; 2], q: [f64; 2]) -> bool {
        !self.walls.iter().any(|w| crosses_interior(p, q, w))
    }

    fn visible_corners(&self, p: [f64; 2]) -> Vec<(usize, f64)> {
        (0..self.corners.len())
            .filter(|&c| self.visible(p, self.corners[c]))
            .map(|c| (c, euclid(p, self.corners[c])))
            .collect()
    }

    /// Shortest free-space distance from p to each of `goals`.
    pub fn distances(&self, p: [f64; 2], goals: &[[f64; 2]]) -> Vec<f64> {
        let n = self.corners.len();
        let vp = self.visible_corners(p);
        // distance from p to every corner
        let mut to_corner = vec![f64::INFINITY; n];
        for (c, best) in to_corner.iter_mut().enumerate() {
            for &(a, da) in &vp {
                let v = da + self.dist[a * n + c];
                if v < *best {
                    *best = v;
                }
            }
        }
        goals
            .iter()
            .map(|&g| {
                if self.visible(p, g) {
                    return euclid(p, g);
                }
                self.visible_corners(g)
                    .iter()
                    .map(|&(b, db)| to_corner[b] + db)
                    .fold(f64::INFINITY, f64::min)
            })
            .collect()
    }
}

fn euclid(a: [f64; 2], b: [f64; 2]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt()
}

/// Liang–Barsky clip of p–q against the rectangle; true when the clipped part has its midpoint strictly inside.
fn crosses_interior(p: [f64; 2], q: [f64; 2], w: &[f64; 4]) -> bool {
    let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (pk, qk) in [
        (-dx, p[0] - w[0]),
        (dx, w[2] - p[0]),
        (-dy, p[1] - w[1]),
        (dy, w[3] - p[1]),
    ] {
        if pk == 0.0 {
            if qk < 0.0 {
                return false;
            }
        } else {
            let r = qk / pk;
            if pk < 0.0 {
                t0 = t0.max(r);
            } else {
                t1 = t1.min(r);
            }
        }
    }
    if t0 >= t1 {
        return false;
    }
    let tm = 0.5 * (t0 + t1);
    let (x, y) = (p[0] + tm * dx, p[1] + tm * dy);
    x > w[0] && x < w[2] && y > w[1] && y < w[3]
}

/// Spearman rank correlation (average ranks for ties).
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    fn ranks(v: &[f64]) -> Vec<f64> {
        let mut idx: Vec<usize> = (0..v.len()).collect();
        idx.sort_by(|&i, &j| v[i].total_cmp(&v[j]));
        let mut r = vec![0.0; v.len()];
        let mut k = 0;
        while k < idx.len() {
            let mut e = k;
            while e + 1 < idx.len() && v[idx[e + 1]] == v[idx[k]] {
                e += 1;
            }
            let avg = (k + e) as f64 / 2.0;
            for &i in &idx[k..=e] {
                r[i] = avg;
            }
            k = e + 1;
        }
        r
    }
    let (ra, rb) = (ranks(a), ranks(b));
    let n = a.len() as f64;
    let (ma, mb) = (ra.iter().sum::<f64>() / n, rb.iter().sum::<f64>() / n);
    let cov: f64 = ra.iter().zip(&rb).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = ra.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = rb.iter().map(|y| (y - mb).powi(2)).sum();
    cov / (va * vb).sqrt()
}

/// The two figures for one distance function.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Figures {
    /// Spearman correlation with the maze distance.
    pub spearman: f64,
    /// Fraction of wall comparisons ordered correctly.
    pub wall_order: f64,
}

/// A quality report: over all pairs, and over the local pairs alone (maze distance ≤ [`LOCAL_RADIUS`]),
/// where the graph's edges live: a value learnt with discount γ saturates near 1/(1 − γ) steps, so far pairs
/// tie while near ones must still be ordered.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    pub pairs: usize,
    pub comparisons: usize,
    pub psi: Figures,
    pub straight_line: Figures,
    /// Pairs within [`LOCAL_RADIUS`] through the maze.
    pub local_pairs: usize,
    /// Wall comparisons whose both goals lie within [`LOCAL_RADIUS`].
    pub local_comparisons: usize,
    pub local_psi: Figures,
    pub local_straight_line: Figures,
}

/// Maze distance of a "local" pair: three maze cells (cells are 4 units wide).
pub const LOCAL_RADIUS: f64 = 12.0;

/// Figures of `dist` over groups of goals per source: `maze[s][k]`, `line[s][k]`, `dist[s][k]`.
/// Comparisons (s, a, b): a closer than b through the maze by ≥ 20 % but farther in a straight line.
pub fn figures(maze: &[Vec<f64>], line: &[Vec<f64>], psi: &[Vec<f64>]) -> Report {
    let all = figures_within(maze, line, psi, f64::INFINITY);
    let local = figures_within(maze, line, psi, LOCAL_RADIUS);
    Report {
        pairs: all.0,
        comparisons: all.1,
        psi: all.2,
        straight_line: all.3,
        local_pairs: local.0,
        local_comparisons: local.1,
        local_psi: local.2,
        local_straight_line: local.3,
    }
}

/// (pairs, comparisons, ψ, straight line) over the pairs whose maze distance is at most `radius`.
fn figures_within(
    maze: &[Vec<f64>],
    line: &[Vec<f64>],
    psi: &[Vec<f64>],
    radius: f64,
) -> (usize, usize, Figures, Figures) {
    let (mut fm, mut fl, mut fp) = (Vec::new(), Vec::new(), Vec::new());
    for s in 0..maze.len() {
        for k in 0..maze[s].len() {
            if maze[s][k] <= radius {
                fm.push(maze[s][k]);
                fl.push(line[s][k]);
                fp.push(psi[s][k]);
            }
        }
    }
    let mut comparisons = 0usize;
    let (mut psi_ok, mut line_ok) = (0usize, 0usize);
    for s in 0..maze.len() {
        let k = maze[s].len();
        for a in 0..k {
            for b in 0..k {
                if a != b
                    && maze[s][b] <= radius
                    && maze[s][a] <= 0.8 * maze[s][b]
                    && line[s][a] > line[s][b]
                {
                    comparisons += 1;
                    psi_ok += (psi[s][a] < psi[s][b]) as usize;
                    line_ok += (line[s][a] < line[s][b]) as usize;
                }
            }
        }
    }
    let frac = |x: usize| {
        if comparisons == 0 {
            f64::NAN
        } else {
            x as f64 / comparisons as f64
        }
    };
    (
        fm.len(),
        comparisons,
        Figures {
            spearman: spearman(&fp, &fm),
            wall_order: frac(psi_ok),
        },
        Figures {
            spearman: spearman(&fl, &fm),
            wall_order: frac(line_ok),
        },
    )
}

/// One object of a manipulation observation: the dims that describe it, and how a twin state that differs
/// only in this object is made.
#[derive(Debug, Clone, PartialEq)]
pub struct Factor {
    pub name: &'static str,
    /// The object's dims in the observation.
    pub dims: std::ops::Range<usize>,
    pub twin: Twin,
}

/// How the twin of a state is made for one factor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Twin {
    /// A two-state one-hot (a button): swap its two values.
    Toggle,
    /// A pose: copy the dims from another dataset state whose first `measured` dims differ from this one's by
    /// at least `min_change` (Euclidean, in observation units).
    Replace { measured: usize, min_change: f32 },
}

/// The objects of a dataset's observation, with its width, for the datasets whose layout gas-etl knows.
///
/// scene: its objects ([`crate::ogbench::SCENE_OBJECTS`]); a pose's minimum change is the environment's own
/// success tolerance, 0.04 m, in observation units.
pub fn factors_of_dataset(name: &str) -> Option<(usize, Vec<Factor>)> {
    let id = DatasetId::parse(name);
    if id.visual || id.family != Family::Scene {
        return None;
    }
    let factors = SCENE_OBJECTS
        .iter()
        .map(|o| Factor {
            name: o.name,
            dims: o.dims.clone(),
            twin: match o.kind {
                ObjectKind::Button => Twin::Toggle,
                ObjectKind::Pose { measured, scale } => Twin::Replace {
                    measured,
                    min_change: SCENE_TOLERANCE_M * scale,
                },
            },
        })
        .collect();
    Some((SCENE_OBS_WIDTH, factors))
}

/// Make the twin of `obs` for `factor` in place; `other` is the donor state for [`Twin::Replace`]. Returns
/// false (and leaves `obs` as it was) when the donor's pose is too close to be a different state.
pub fn make_twin(obs: &mut [f32], factor: &Factor, other: &[f32]) -> bool {
    let d = factor.dims.clone();
    match factor.twin {
        Twin::Toggle => {
            obs.swap(d.start, d.start + 1);
            true
        }
        Twin::Replace {
            measured,
            min_change,
        } => {
            let change: f32 = (d.start..d.start + measured)
                .map(|i| (obs[i] - other[i]).powi(2))
                .sum::<f32>()
                .sqrt();
            if change < min_change {
                return false;
            }
            obs[d.clone()].copy_from_slice(&other[d]);
            true
        }
    }
}

/// ψ against time within trajectories, for one range of gaps.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct TemporalFigures {
    pub pairs: usize,
    /// Spearman correlation of ‖ψ(s_i) − ψ(s_j)‖ with |i − j|.
    pub psi_spearman: f64,
    /// The same for the raw observation distance (the baseline).
    pub observation_spearman: f64,
    /// Median of ‖ψ(s_i) − ψ(s_j)‖ / |i − j| (1 when ψ counts steps).
    pub psi_per_step: f64,
}

/// Whether ψ tells apart two states that differ only in one object.
#[derive(Debug, Clone, Serialize)]
pub struct FactorFigures {
    pub factor: String,
    /// States whose twin could be made.
    pub states: usize,
    /// Median ‖ψ(s) − ψ(twin)‖.
    pub median_psi: f64,
    /// Fraction of twins farther than H/2 from their state in ψ: the clustering puts them in different nodes.
    pub separated: f64,
}

/// ψ on held-back trajectories: short gaps (1..=H), long gaps (> H), and the object twins.
#[derive(Debug, Clone, Serialize)]
pub struct TrajectoryReport {
    pub way_steps: f64,
    pub short: TemporalFigures,
    pub long: TemporalFigures,
    pub factors: Vec<FactorFigures>,
}

/// Median (NaN for no values).
pub fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Figures of within-trajectory pairs `(gap, ψ distance, observation distance)` with gaps up to `h` (short)
/// or beyond it (long).
pub fn temporal_figures(pairs: &[(u32, f64, f64)], h: f64) -> (TemporalFigures, TemporalFigures) {
    let of = |keep: &dyn Fn(f64) -> bool| {
        let sel: Vec<&(u32, f64, f64)> = pairs.iter().filter(|p| keep(p.0 as f64)).collect();
        let gap: Vec<f64> = sel.iter().map(|p| p.0 as f64).collect();
        let psi: Vec<f64> = sel.iter().map(|p| p.1).collect();
        let obs: Vec<f64> = sel.iter().map(|p| p.2).collect();
        TemporalFigures {
            pairs: sel.len(),
            psi_spearman: spearman(&psi, &gap),
            observation_spearman: spearman(&obs, &gap),
            psi_per_step: median(sel.iter().map(|p| p.1 / p.0 as f64).collect()),
        }
    };
    (of(&|g| g >= 1.0 && g <= h), of(&|g| g > h))
}

/// Figures of one factor from the ψ distances between states and their twins.
pub fn factor_figures(factor: &str, psi: &[f64], h: f64) -> FactorFigures {
    let separated = psi.iter().filter(|&&d| d > h / 2.0).count();
    FactorFigures {
        factor: factor.to_string(),
        states: psi.len(),
        median_psi: median(psi.to_vec()),
        separated: if psi.is_empty() {
            f64::NAN
        } else {
            separated as f64 / psi.len() as f64
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ogbench::{maze_map, maze_of_dataset};

    #[test]
    fn maze_distance_goes_around_walls() {
        // 3×3 free cells with a wall in the middle of a 5×5 map
        let map: Vec<Vec<u8>> = ["11111", "10001", "10101", "10001", "11111"]
            .iter()
            .map(|r| r.bytes().map(|b| b - b'0').collect())
            .collect();
        let m = Maze::new(&map);
        // free cells centred at x, y ∈ {0, 4, 8}; the wall cell (2, 2) is centred at (4, 4)
        let d = m.distances([0.0, 4.0], &[[8.0, 4.0], [0.0, 0.0]]);
        assert!((d[1] - 4.0).abs() < 1e-9, "visible: {}", d[1]);
        // two walls sharing an edge leave no gap: medium maze, (0, 0) → (20, 0) goes down and around
        let medium = Maze::new(&maze_map("medium").unwrap());
        let far = medium.distances([0.0, 0.0], &[[20.0, 0.0]])[0];
        assert!(far > 23.0, "{far}");
        // around the wall through corner (2, 2) and (6, 2): 2√8 + 4
        let expect = 2.0 * 8f64.sqrt() + 4.0;
        assert!((d[0] - expect).abs() < 1e-3, "{} vs {expect}", d[0]);
    }

    #[test]
    fn spearman_of_monotone_is_one() {
        assert!((spearman(&[1.0, 2.0, 3.0, 4.0], &[10.0, 20.0, 30.0, 41.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
    }

    #[test]
    fn local_figures_keep_only_near_pairs() {
        // one source, goals at maze distances 2, 5, 30 (straight lines 2, 1, 1.5): the far goal drops out
        let maze = vec![vec![2.0, 5.0, 30.0]];
        let line = vec![vec![2.0, 1.0, 1.5]];
        let psi = vec![vec![1.0, 2.0, 0.5]];
        let r = figures(&maze, &line, &psi);
        assert_eq!((r.pairs, r.local_pairs), (3, 2));
        // (a=0, b=1) is a wall comparison (2 ≤ 0.8·5, line 2 > 1), ψ orders it right; (a=0, b=2) too, wrong
        assert_eq!((r.comparisons, r.local_comparisons), (2, 1));
        assert_eq!(r.local_psi.wall_order, 1.0);
        assert_eq!(r.psi.wall_order, 0.5);
        assert!((r.local_psi.spearman - 1.0).abs() < 1e-12);
    }

    #[test]
    fn maps_parse() {
        assert_eq!(maze_map("giant").unwrap().len(), 12);
        assert_eq!(maze_map("medium").unwrap()[1], vec![1, 0, 0, 1, 1, 0, 0, 1]);
        assert_eq!(maze_of_dataset("pointmaze-giant-stitch-v0"), Some("giant"));
    }

    #[test]
    fn temporal_figures_split_gaps_at_h() {
        // ψ counts steps exactly for short gaps and saturates for long ones; observations are noise
        let mut pairs = Vec::new();
        for g in 1..=20u32 {
            let psi = if g <= 8 {
                g as f64
            } else {
                8.0 + (g as f64).ln()
            };
            pairs.push((g, psi, ((g * 7919) % 13) as f64));
        }
        let (short, long) = temporal_figures(&pairs, 8.0);
        assert_eq!((short.pairs, long.pairs), (8, 12));
        assert!((short.psi_spearman - 1.0).abs() < 1e-12);
        assert!((short.psi_per_step - 1.0).abs() < 1e-12);
        assert!((long.psi_spearman - 1.0).abs() < 1e-12);
        assert!(short.observation_spearman < 0.9);
    }

    #[test]
    fn twins_toggle_buttons_and_replace_poses() {
        let (width, factors) = factors_of_dataset("scene-play-v0").unwrap();
        assert_eq!(width, 40);
        assert!(factors_of_dataset("pointmaze-medium-stitch-v0").is_none());
        let button = factors.iter().find(|f| f.name == "button_0").unwrap();
        let mut s: Vec<f32> = (0..40).map(|i| i as f32).collect();
        assert!(make_twin(&mut s, button, &[]));
        assert_eq!((s[28], s[29]), (29.0, 28.0));
        let cube = factors.iter().find(|f| f.name == "cube").unwrap();
        let mut donor = s.clone();
        donor[19] += 0.1; // 1 cm: the same state for the environment's success check
        let before = s.clone();
        assert!(!make_twin(&mut s, cube, &donor));
        assert_eq!(s, before);
        donor[19] += 1.0;
        donor[25] = -5.0;
        assert!(make_twin(&mut s, cube, &donor));
        assert_eq!(&s[19..28], &donor[19..28]);
        assert_eq!(&s[..19], &before[..19]);
        assert_eq!(&s[28..], &before[28..]);
        let f = factor_figures("cube", &[1.0, 30.0, 50.0], 48.0);
        assert_eq!((f.states, f.median_psi), (3, 30.0));
        assert!((f.separated - 2.0 / 3.0).abs() < 1e-12);
    }
}
