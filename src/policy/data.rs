//! The policy's training data (transitions with ψ of both observations and the subgoal index) and its batches.

use super::*;

/// Training data: transitions with ψ of every observation and next observation, and F_sub.
pub struct PolicyData {
    pub obs: Vec<f32>,
    pub next_obs: Vec<f32>,
    pub actions: Vec<f32>,
    pub psi: Vec<f32>,
    pub next_psi: Vec<f32>,
    pub traj_end: Vec<u32>,
    pub f_sub: Vec<u32>,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub psi_dim: usize,
}

/// Load transitions and embed them with the frozen TDR; F_sub(i) = first j ≥ i with d(i, j) ≥ H (else the end).
pub fn load_data(
    transitions: &Path,
    model: &TdrModel,
    h: f64,
    progress: &ProgressBar,
) -> Result<PolicyData, PolicyError> {
    let data = read_transitions(transitions)?;
    if data.dim != model.config.obs_dim {
        return Err(TransitionsError::Data {
            path: transitions.to_path_buf(),
            msg: format!(
                "observation width {} but the TDR takes {}; fix: train the policy on the TDR's dataset",
                data.dim, model.config.obs_dim
            ),
        }
        .into());
    }
    let mut actions = Vec::new();
    let mut a_dim = 0;
    for b in artifact::read_batches_parallel(transitions, 1 << 16)? {
        a_dim = table::extend_f32_list(&b, "action", &mut actions).map_err(|source| {
            TransitionsError::Column {
                path: transitions.to_path_buf(),
                source,
            }
        })?;
    }
    progress.set_length(2 * data.len() as u64);
    let psi = model.embed_rows(&data.obs, progress);
    let next_psi = model.embed_rows(&data.next_obs, progress);
    let k = model.config.params.out_dim;
    let mut f_sub = vec![0u32; data.len()];
    for w in table::trajectory_starts(&data.episode).windows(2) {
        let far = crate::graph::te::first_far(&psi[w[0] * k..w[1] * k], k, h);
        for (i, f) in far.into_iter().enumerate() {
            f_sub[w[0] + i] = (w[0] + f) as u32;
        }
    }
    Ok(PolicyData {
        obs: data.obs,
        next_obs: data.next_obs,
        actions,
        psi,
        next_psi,
        traj_end: data.traj_end,
        f_sub,
        obs_dim: data.dim,
        action_dim: a_dim,
        psi_dim: k,
    })
}

pub(super) fn unit(v: &mut [f32]) {
    let n: f32 = v.iter().map(|x| x * x).sum::<f32>().sqrt();
    for x in v {
        *x /= n + 1e-10;
    }
}

pub(super) fn random_unit(rng: &mut ChaCha8Rng, k: usize) -> Vec<f32> {
    let mut v: Vec<f32> = (0..k)
        .map(|_| {
            let (a, b) = (1.0 - uniform(rng), uniform(rng));
            ((-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()) as f32
        })
        .collect();
    unit(&mut v);
    v
}

/// The index of transition i's actor subgoal under `rule` (None for the random rule).
pub fn subgoal_index(
    d: &PolicyData,
    i: usize,
    rule: Subgoal,
    gamma: f64,
    rng: &mut ChaCha8Rng,
) -> Option<usize> {
    match rule {
        Subgoal::Ref => {
            let off = ((1.0 - uniform(rng)).ln() / gamma.ln()).floor() as usize + 1;
            Some((i + off).min(d.f_sub[i] as usize))
        }
        Subgoal::Paper => Some(d.f_sub[i] as usize),
        Subgoal::Step(c) => Some((i + c as usize).min(d.traj_end[i] as usize)),
        Subgoal::Random => None,
    }
}

/// One training batch, rows flattened: states, next states, actions, the critics' random directions, the actor's
/// subgoal directions and the rewards ⟨ψ(s′) − ψ(s), z⟩.
pub struct PolicyBatch {
    pub(super) s: Vec<f32>,
    pub(super) s_next: Vec<f32>,
    pub(super) a: Vec<f32>,
    pub(super) z: Vec<f32>,
    pub(super) z_actor: Vec<f32>,
    pub(super) r: Vec<f32>,
}

/// Sample a batch (docs/method.md, Low-level policy): transitions uniform, a random unit direction per row for
/// the value and critics, and the actor's subgoal direction under `cfg.subgoal`.
pub fn sample_batch(d: &PolicyData, cfg: &PolicyConfig, rng: &mut ChaCha8Rng) -> PolicyBatch {
    let n = d.traj_end.len();
    let (o, ad, k) = (d.obs_dim, d.action_dim, d.psi_dim);
    let mut b = PolicyBatch {
        s: Vec::new(),
        s_next: Vec::new(),
        a: Vec::new(),
        z: Vec::new(),
        z_actor: Vec::new(),
        r: Vec::new(),
    };
    for _ in 0..cfg.batch {
        let i = (uniform(rng) * n as f64) as usize % n;
        b.s.extend_from_slice(&d.obs[i * o..(i + 1) * o]);
        b.s_next.extend_from_slice(&d.next_obs[i * o..(i + 1) * o]);
        b.a.extend_from_slice(&d.actions[i * ad..(i + 1) * ad]);
        let z = random_unit(rng, k);
        let p = &d.psi[i * k..(i + 1) * k];
        let pn = &d.next_psi[i * k..(i + 1) * k];
        b.r.push(
            pn.iter()
                .zip(p)
                .zip(&z)
                .map(|((x, y), w)| (x - y) * w)
                .sum(),
        );
        b.z.extend(z);
        let za = match subgoal_index(d, i, cfg.subgoal, cfg.gamma, rng) {
            Some(j) => {
                let mut v: Vec<f32> = d.psi[j * k..(j + 1) * k]
                    .iter()
                    .zip(p)
                    .map(|(x, y)| x - y)
                    .collect();
                unit(&mut v);
                v
            }
            None => random_unit(rng, k),
        };
        b.z_actor.extend(za);
    }
    b
}
