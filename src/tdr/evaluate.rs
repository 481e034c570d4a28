//! `gas-etl tdr-eval`: how well ψ measures temporal distance, against the true maze distance on random state
//! pairs and against time within trajectories (the measures themselves are in [`super::quality`]).

use super::*;

/// `gas-etl tdr-eval`: ψ against the true maze distance on `sources × goals` random dataset state pairs.
pub fn evaluate_quality(
    tdr_dir: &Path,
    transitions: &Path,
    maze: &str,
    sources: usize,
    goals: usize,
    seed: u64,
) -> Result<quality::Report, TdrError> {
    let map = crate::ogbench::maze_map(maze).ok_or_else(|| {
        ParamError::new(
            "maze",
            format!("`{maze}` is not a maze gas-etl knows"),
            "use medium, large or giant",
        )
    })?;
    let model = TdrModel::load(tdr_dir)?;
    let data = read_transitions(transitions)?;
    let xy = read_xy(transitions)?;
    let m = quality::Maze::new(&map);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = data.len();
    let pick = |rng: &mut ChaCha8Rng| (uniform(rng) * n as f64) as usize % n;
    let groups: Vec<(usize, Vec<usize>)> = (0..sources)
        .map(|_| (pick(&mut rng), (0..goals).map(|_| pick(&mut rng)).collect()))
        .collect();
    let mut rows: Vec<usize> = Vec::new();
    for (s, gs) in &groups {
        rows.push(*s);
        rows.extend(gs);
    }
    let obs: Vec<f32> = rows.iter().flat_map(|&r| data.row(r).to_vec()).collect();
    let psi = model.embed_rows(&obs, &ProgressBar::hidden());
    let k = model.config.params.out_dim;
    let prow = |i: usize| &psi[i * k..(i + 1) * k];
    let (mut md, mut ld, mut pd) = (Vec::new(), Vec::new(), Vec::new());
    let mut at = 0;
    for (s, gs) in &groups {
        let si = at;
        at += 1;
        let gxy: Vec<[f64; 2]> = gs.iter().map(|&g| xy[g]).collect();
        md.push(m.distances(xy[*s], &gxy));
        ld.push(
            gxy.iter()
                .map(|g| ((g[0] - xy[*s][0]).powi(2) + (g[1] - xy[*s][1]).powi(2)).sqrt())
                .collect(),
        );
        pd.push(
            (0..gs.len())
                .map(|j| crate::graph::embeddings::dist(prow(si), prow(at + j)))
                .collect(),
        );
        at += gs.len();
    }
    Ok(quality::figures(&md, &ld, &pd))
}

/// A source state, an object factor and the donor state whose values of that factor its twin takes.
pub(super) type Twin = (usize, usize, usize);

/// `tdr-eval`'s random pairs: per source state, `goals` partners in its own trajectory (half within `h` steps,
/// half farther), and per object factor one donor state for its twin; drawn from `seed`.
pub(super) fn sample_pairs(
    data: &TransitionData,
    h: u32,
    sources: usize,
    goals: usize,
    n_factors: usize,
    seed: u64,
) -> (Vec<(usize, usize)>, Vec<Twin>) {
    let n = data.len();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut pick = |lo: usize, hi: usize| {
        lo + (uniform(&mut rng) * (hi - lo + 1) as f64) as usize % (hi - lo + 1)
    };
    // (source, partner) pairs, then (source, factor, donor) twins
    let mut pairs: Vec<(usize, usize)> = Vec::new();
    let mut twins: Vec<Twin> = Vec::new();
    for _ in 0..sources {
        let s = pick(0, n - 1);
        // a trajectory's rows are contiguous and count t = 0, 1, 2, … (ingest checks it)
        let (lo, hi) = (s - data.t[s] as usize, data.traj_end[s] as usize);
        for k in 0..goals {
            if k < goals / 2 {
                let g = pick(1, h as usize);
                if s + g <= hi {
                    pairs.push((s, s + g));
                } else if s >= lo + g {
                    pairs.push((s, s - g));
                }
            } else if hi - lo > h as usize {
                // a partner more than h steps away: a few tries, then none
                for _ in 0..8 {
                    let j = pick(lo, hi);
                    if j.abs_diff(s) > h as usize {
                        pairs.push((s, j));
                        break;
                    }
                }
            }
        }
        for f in 0..n_factors {
            twins.push((s, f, pick(0, n - 1)));
        }
    }
    (pairs, twins)
}

/// `gas-etl tdr-eval` without a maze: ψ against time on `sources` random states of `transitions` (best the
/// held-back validation trajectories), each paired with `goals` states of its own trajectory (half within `h`
/// steps, half farther), plus, where [`quality::factors_of_dataset`] knows the layout of `dataset`, each
/// source's twin per object.
pub fn evaluate_trajectories(
    tdr_dir: &Path,
    transitions: &Path,
    dataset: Option<&str>,
    h: u32,
    sources: usize,
    goals: usize,
    seed: u64,
) -> Result<quality::TrajectoryReport, TdrError> {
    let model = TdrModel::load(tdr_dir)?;
    let data = read_transitions(transitions)?;
    model.check_observation(
        &format!("{} (observation)", transitions.display()),
        data.row(0),
    )?;
    let factors = match dataset.and_then(quality::factors_of_dataset) {
        Some((width, f)) if width == data.dim => f,
        Some((width, _)) => {
            return Err(TdrError::Width {
                what: format!("{} (observation)", transitions.display()),
                got: data.dim,
                want: width,
            });
        }
        None => Vec::new(),
    };
    let (pairs, twins) = sample_pairs(&data, h, sources, goals, factors.len(), seed);
    let mut obs: Vec<f32> = Vec::with_capacity((2 * pairs.len() + 2 * twins.len()) * data.dim);
    for &(a, b) in &pairs {
        obs.extend_from_slice(data.row(a));
        obs.extend_from_slice(data.row(b));
    }
    let mut twin_names: Vec<usize> = Vec::new();
    for &(s, f, donor) in &twins {
        let mut t = data.row(s).to_vec();
        if quality::make_twin(&mut t, &factors[f], data.row(donor)) {
            obs.extend_from_slice(data.row(s));
            obs.extend_from_slice(&t);
            twin_names.push(f);
        }
    }
    let psi = model.embed_rows(&obs, &ProgressBar::hidden());
    let k = model.config.params.out_dim;
    let d = data.dim;
    let pair_dist = |m: usize, v: &[f32], w: usize| {
        let (a, b) = (
            &v[2 * m * w..(2 * m + 1) * w],
            &v[(2 * m + 1) * w..(2 * m + 2) * w],
        );
        crate::graph::embeddings::dist(a, b)
    };
    let temporal: Vec<(u32, f64, f64)> = pairs
        .iter()
        .enumerate()
        .map(|(m, &(a, b))| {
            (
                a.abs_diff(b) as u32,
                pair_dist(m, &psi, k),
                pair_dist(m, &obs, d),
            )
        })
        .collect();
    let (short, long) = quality::temporal_figures(&temporal, h as f64);
    let factors = factors
        .iter()
        .enumerate()
        .map(|(f, factor)| {
            let dists: Vec<f64> = twin_names
                .iter()
                .enumerate()
                .filter(|&(_, &g)| g == f)
                .map(|(m, _)| pair_dist(pairs.len() + m, &psi, k))
                .collect();
            quality::factor_figures(factor.name, &dists, h as f64)
        })
        .collect();
    Ok(quality::TrajectoryReport {
        way_steps: h as f64,
        short,
        long,
        factors,
    })
}
