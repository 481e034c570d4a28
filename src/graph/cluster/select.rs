//! The node selectors over a list of states: leader clustering (with its brute-force twin), farthest-point
//! sampling and k-means++, and the node means.

use super::*;

/// The result of a clustering over a list of states.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Assignment {
    /// Node of each clustered state (same order as the input list).
    pub node: Vec<u32>,
    /// For each node, the position (in the input list) of the state that created it.
    pub seed: Vec<usize>,
}

/// Leader clustering of rows `rows` (indices into `emb`, in dataset order) with join radius `radius` (= H/2).
pub fn leader(emb: &Embeddings, rows: &[usize], radius: f64) -> Assignment {
    let proj = Projection::principal(&gather(emb, rows), emb.dim);
    let mut grid = Grid::new(proj, radius);
    let mut seed_rows: Vec<usize> = Vec::new();
    let mut seed = Vec::new();
    let mut node = Vec::with_capacity(rows.len());
    for (pos, &r) in rows.iter().enumerate() {
        let x = emb.row(r);
        let mut best = (f64::INFINITY, u32::MAX);
        grid.candidates(x, |id| {
            let d = dist(x, emb.row(seed_rows[id as usize]));
            if d < best.0 || (d == best.0 && id < best.1) {
                best = (d, id);
            }
        });
        if best.1 != u32::MAX && best.0 <= radius {
            node.push(best.1);
        } else {
            let id = grid.insert(x);
            seed_rows.push(r);
            seed.push(pos);
            node.push(id);
        }
    }
    Assignment { node, seed }
}

/// Brute-force twin of [`leader`]: scans every seed for every state. For tests.
pub fn leader_brute_force(emb: &Embeddings, rows: &[usize], radius: f64) -> Assignment {
    let mut seed_rows: Vec<usize> = Vec::new();
    let mut seed = Vec::new();
    let mut node = Vec::with_capacity(rows.len());
    for (pos, &r) in rows.iter().enumerate() {
        let x = emb.row(r);
        let mut best = (f64::INFINITY, u32::MAX);
        for (id, &s) in seed_rows.iter().enumerate() {
            let d = dist(x, emb.row(s));
            if d < best.0 {
                best = (d, id as u32);
            }
        }
        if best.1 != u32::MAX && best.0 <= radius {
            node.push(best.1);
        } else {
            node.push(seed_rows.len() as u32);
            seed_rows.push(r);
            seed.push(pos);
        }
    }
    Assignment { node, seed }
}

pub(super) fn gather(emb: &Embeddings, rows: &[usize]) -> Vec<f32> {
    let mut v = Vec::with_capacity(rows.len() * emb.dim);
    for &r in rows {
        v.extend_from_slice(emb.row(r));
    }
    v
}

/// Farthest-point sampling of `k` centres (the first state first; ties: lowest position), members assigned
/// to their nearest centre (ties: lowest centre id).
pub fn fps(emb: &Embeddings, rows: &[usize], k: usize) -> Assignment {
    let k = k.min(rows.len());
    let mut mind = vec![f64::INFINITY; rows.len()];
    let mut node = vec![0u32; rows.len()];
    let mut seed = Vec::with_capacity(k);
    let mut next = 0usize;
    for c in 0..k {
        seed.push(next);
        let cx = emb.row(rows[next]);
        mind.par_iter_mut()
            .zip(node.par_iter_mut())
            .zip(rows.par_iter())
            .for_each(|((m, n), &r)| {
                let d = dist2(cx, emb.row(r));
                if d < *m {
                    *m = d;
                    *n = c as u32;
                }
            });
        next = argmax(&mind);
    }
    Assignment { node, seed }
}

/// Position of the largest value (ties: lowest position).
pub(super) fn argmax(v: &[f64]) -> usize {
    v.par_iter()
        .enumerate()
        .map(|(i, &x)| (x, i))
        .reduce(
            || (f64::NEG_INFINITY, usize::MAX),
            |a, b| {
                if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) {
                    b
                } else {
                    a
                }
            },
        )
        .1
}

/// k-means++ seeding (ChaCha8 from `seed`) then `iters` Lloyd iterations; empty clusters are dropped.
pub fn kmeans_pp(
    emb: &Embeddings,
    rows: &[usize],
    k: usize,
    seed: u64,
    iters: usize,
) -> Assignment {
    let k = k.min(rows.len());
    let dim = emb.dim;
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let uniform = |rng: &mut ChaCha8Rng| (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    let mut seeds = Vec::with_capacity(k);
    let first = (uniform(&mut rng) * rows.len() as f64) as usize;
    seeds.push(first.min(rows.len() - 1));
    let mut mind: Vec<f64> = rows
        .par_iter()
        .map(|&r| dist2(emb.row(rows[seeds[0]]), emb.row(r)))
        .collect();
    while seeds.len() < k {
        let total: f64 = mind.iter().sum();
        let pick = if total > 0.0 {
            let target = uniform(&mut rng) * total;
            let mut acc = 0.0;
            let mut p = mind.len() - 1;
            for (i, &m) in mind.iter().enumerate() {
                acc += m;
                if acc > target {
                    p = i;
                    break;
                }
            }
            p
        } else {
            argmax(&mind)
        };
        seeds.push(pick);
        let cx = emb.row(rows[pick]);
        mind.par_iter_mut()
            .zip(rows.par_iter())
            .for_each(|(m, &r)| {
                let d = dist2(cx, emb.row(r));
                if d < *m {
                    *m = d;
                }
            });
    }
    let mut centres: Vec<f32> = seeds
        .iter()
        .flat_map(|&s| emb.row(rows[s]).to_vec())
        .collect();
    let assign = |centres: &[f32]| -> Vec<u32> {
        rows.par_iter()
            .map(|&r| {
                let x = emb.row(r);
                let mut best = (f64::INFINITY, 0u32);
                for c in 0..centres.len() / dim {
                    let d = dist2(x, &centres[c * dim..(c + 1) * dim]);
                    if d < best.0 {
                        best = (d, c as u32);
                    }
                }
                best.1
            })
            .collect()
    };
    let mut node = assign(&centres);
    for _ in 0..iters {
        let means = node_means(emb, rows, &node, centres.len() / dim);
        for (c, m) in means.iter().enumerate() {
            if let Some(m) = m {
                for k in 0..dim {
                    centres[c * dim + k] = m[k] as f32;
                }
            }
        }
        let next = assign(&centres);
        if next == node {
            break;
        }
        node = next;
    }
    // Drop empty clusters, renumbering in order of centre id.
    let mut counts = vec![0usize; seeds.len()];
    for &n in &node {
        counts[n as usize] += 1;
    }
    let mut remap = vec![u32::MAX; seeds.len()];
    let mut kept_seeds = Vec::new();
    for (c, &cnt) in counts.iter().enumerate() {
        if cnt > 0 {
            remap[c] = kept_seeds.len() as u32;
            kept_seeds.push(seeds[c]);
        }
    }
    Assignment {
        node: node.iter().map(|&n| remap[n as usize]).collect(),
        seed: kept_seeds,
    }
}

/// Mean ψ (f64) of each node's members; None for empty nodes.
pub(super) fn node_means(
    emb: &Embeddings,
    rows: &[usize],
    node: &[u32],
    k: usize,
) -> Vec<Option<Vec<f64>>> {
    let dim = emb.dim;
    let mut sums = vec![0.0f64; k * dim];
    let mut counts = vec![0usize; k];
    for (&r, &n) in rows.iter().zip(node) {
        let n = n as usize;
        counts[n] += 1;
        for (s, v) in sums[n * dim..(n + 1) * dim].iter_mut().zip(emb.row(r)) {
            *s += *v as f64;
        }
    }
    (0..k)
        .map(|n| {
            (counts[n] > 0).then(|| {
                sums[n * dim..(n + 1) * dim]
                    .iter()
                    .map(|s| s / counts[n] as f64)
                    .collect()
            })
        })
        .collect()
}

/// Whether a table's (episode, t) rows are the embeddings' rows, one for one; the first difference otherwise.
pub(super) fn same_rows(ep: &[u32], t: &[u32], emb: &Embeddings) -> Result<(), String> {
    if ep.len() != emb.len() {
        return Err(format!(
            "it has {} rows, the embeddings table has {}",
            ep.len(),
            emb.len()
        ));
    }
    match (0..ep.len()).find(|&i| ep[i] != emb.episode[i] || t[i] != emb.t[i]) {
        Some(i) => Err(format!(
            "row {i} is (episode {}, t {}), the embeddings have (episode {}, t {})",
            ep[i], t[i], emb.episode[i], emb.t[i]
        )),
        None => Ok(()),
    }
}
