//! The agent's update without autodiff: the three losses of [`super::losses`] with their gradients written out
//! by hand over the flat networks of [`crate::nn::fast`], Adam and the target critics' Polyak step; the
//! independent passes (the critics, the value, the actor) run side by side on the loop's threads.
//!
//! With Q̄ the target critics, V the value, Q_j the critics, π the actor (all on rows of n):
//! - value: d = min_j Q̄_j(s, a, z) − V(s, z), L_V = mean w d², w the expectile weight; ∂L_V/∂V = −2 w d / n.
//! - critics: y = r + γ V(s′, z) (no gradient), L_Q = Σ_j mean (Q_j − y)²; ∂L_Q/∂Q_j = 2 (Q_j − y) / n.
//! - actor: μ = π(s, z_a), q = min_j Q_j(s, clip(μ), z_a) with the critics frozen, c = mean |q| plus 10⁻⁶
//!   (no gradient); L_π = −mean q / c − α mean log N(a; μ, 1). ∂L_π/∂q = −1 / (n c) onto the smaller critic,
//!   through its input gradient onto clip(μ), through the clip (1 inside [−1, 1], 0 outside) onto μ, plus the
//!   BC part −α (a − μ) / n.
//!
//! The values are the burn path's to float rounding (a test holds a run of steps to burn's autodiff).

use burn::optim::ModuleOptimizer;
use rayon::prelude::*;

use super::{Agent, AgentNet, AgentObjective, Critics, PolicyBatch, PolicyConfig, PolicyError};
use crate::nn::fast::{FastMlp, Tape, flat_params, with_params};
use crate::training::AdamParams;
use crate::training::adam::{FusedAdam, adam_block};
use crate::training::flat::{AdamSlots, Cached, FlatLearner};

/// One network's weights, gradients, Adam moments and the tape of its trained pass.
struct Net {
    shape: FastMlp,
    params: Vec<f32>,
    grads: Vec<f32>,
    moment_1: Vec<f32>,
    moment_2: Vec<f32>,
    tape: Tape,
}

impl Net {
    fn new(shape: FastMlp, params: Vec<f32>, slots: &AdamSlots, at: usize) -> Self {
        let k = params.len();
        Self {
            shape,
            grads: vec![0.0; k],
            moment_1: slots.moment_1[at..at + k].to_vec(),
            moment_2: slots.moment_2[at..at + k].to_vec(),
            params,
            tape: Tape::for_backward(),
        }
    }

    fn adam(&mut self, coef: &crate::training::adam::Coef, first: bool) {
        adam_block(
            &mut self.params,
            &self.grads,
            &mut self.moment_1,
            &mut self.moment_2,
            coef,
            first,
        );
    }
}

/// A critic: its trained pass over (s, a, z), its frozen pass over (s, clip(μ), z_a) for the actor's loss,
/// and its target copy's pass.
struct Critic {
    net: Net,
    target: Vec<f32>,
    target_tape: Tape,
    frozen_tape: Tape,
    dq: Vec<f32>,
    /// The gradient of the actor's loss at the frozen pass's input.
    dx: Vec<f32>,
}

/// The agent (value, two critics, actor), the target critics and Adam's state as flat buffers.
pub struct AgentLearner {
    value: Net,
    critics: Vec<Critic>,
    actor: Net,
    value_next: Tape,
    adam: FusedAdam,
    adam_params: AdamParams,
    time: usize,
    lr: f64,
    tau: f64,
    gamma: f32,
    expectile: f32,
    alpha: f32,
    dims: (usize, usize, usize),
    // the batch's inputs, row-major: [s | a | z], [s | z], [s′ | z], [s | z_a], [s | clip(μ) | z_a]
    saz: Vec<f32>,
    sz: Vec<f32>,
    snz: Vec<f32>,
    sza: Vec<f32>,
    sapz: Vec<f32>,
    dv: Vec<f32>,
    dmean: Vec<f32>,
    clipped: Vec<f32>,
    argmin: Vec<usize>,
}

/// Rows of `parts` (each `(values, width)`, all of `n` rows) side by side into `out`.
fn concat_rows(parts: &[(&[f32], usize)], n: usize, out: &mut Vec<f32>) {
    out.clear();
    for i in 0..n {
        for (v, w) in parts {
            out.extend_from_slice(&v[i * w..(i + 1) * w]);
        }
    }
}

impl AgentLearner {
    /// The learner holding `agent`, `target` and the Adam state `slots` (in the agent's visiting order:
    /// value, critics, actor), for the widths of `net`.
    pub fn new(
        agent: &Agent,
        target: &Critics,
        slots: AdamSlots,
        cfg: &PolicyConfig,
        net: &AgentNet,
    ) -> Self {
        let mut at = 0;
        let mut flat_net = |m: &crate::nn::mlp::Mlp| {
            let n = Net::new(FastMlp::of(m), flat_params(m), &slots, at);
            at += n.params.len();
            n
        };
        let value = flat_net(&agent.value);
        let critic_nets: Vec<Net> = agent.critics.iter().map(&mut flat_net).collect();
        let actor = flat_net(&agent.actor);
        let critics = critic_nets
            .into_iter()
            .zip(&target.members)
            .map(|(net, t)| Critic {
                net,
                target: flat_params(t),
                target_tape: Tape::default(),
                frozen_tape: Tape::for_backward(),
                dq: Vec::new(),
                dx: Vec::new(),
            })
            .collect();
        Self {
            value,
            critics,
            actor,
            value_next: Tape::default(),
            adam: cfg.adam.fused(),
            adam_params: cfg.adam,
            time: slots.time,
            lr: cfg.lr,
            tau: cfg.polyak,
            gamma: cfg.gamma as f32,
            expectile: cfg.value_expectile as f32,
            alpha: cfg.alpha as f32,
            dims: (net.obs_dim, net.action_dim, net.psi_dim),
            saz: Vec::new(),
            sz: Vec::new(),
            snz: Vec::new(),
            sza: Vec::new(),
            sapz: Vec::new(),
            dv: Vec::new(),
            dmean: Vec::new(),
            clipped: Vec::new(),
            argmin: Vec::new(),
        }
    }

    /// One update on `b`: `Some([total, L_V, L_Q, L_π])`, or `None` (and nothing updated) when the total is not
    /// finite.
    pub fn step(&mut self, b: &PolicyBatch) -> Option<[f64; 4]> {
        let (o, ad, k) = self.dims;
        let n = b.r.len();
        concat_rows(&[(&b.s, o), (&b.a, ad), (&b.z, k)], n, &mut self.saz);
        concat_rows(&[(&b.s, o), (&b.z, k)], n, &mut self.sz);
        concat_rows(&[(&b.s_next, o), (&b.z, k)], n, &mut self.snz);
        concat_rows(&[(&b.s, o), (&b.z_actor, k)], n, &mut self.sza);
        // up to four passes side by side (two critics, the value, the actor): each product on its pass's
        // thread, unless there are threads to spare
        let serial = rayon::current_num_threads() <= 4;
        let Self {
            value,
            critics,
            actor,
            value_next,
            saz,
            sz,
            snz,
            sza,
            sapz,
            dv,
            dmean,
            clipped,
            argmin,
            ..
        } = self;
        let (saz, sz, snz, sza) = (&*saz, &*sz, &*snz, &*sza);
        // the passes that read only the batch, side by side
        rayon::scope(|sc| {
            for c in critics.iter_mut() {
                sc.spawn(move |_| {
                    c.net
                        .shape
                        .forward(&c.target, saz, &mut c.target_tape, serial);
                    c.net
                        .shape
                        .forward(&c.net.params, saz, &mut c.net.tape, serial);
                });
            }
            let value = &mut *value;
            let value_next = &mut *value_next;
            sc.spawn(move |_| {
                value
                    .shape
                    .forward(&value.params, sz, &mut value.tape, serial);
                value.shape.forward(&value.params, snz, value_next, serial);
            });
            let actor = &mut *actor;
            sc.spawn(move |_| {
                actor
                    .shape
                    .forward(&actor.params, sza, &mut actor.tape, serial)
            });
        });
        // value: expectile regression towards min_j Q̄_j(s, a, z)
        let (tau, gamma, nf) = (self.expectile, self.gamma, n as f32);
        let mut l_v = 0f32;
        dv.clear();
        for i in 0..n {
            let qt = critics[1..]
                .iter()
                .fold(critics[0].target_tape.out[i], |m, c| {
                    m.min(c.target_tape.out[i])
                });
            let d = qt - value.tape.out[i];
            let w = if d >= 0.0 { 1.0 } else { 0.0 } * (2.0 * tau - 1.0) + (1.0 - tau);
            l_v += w * d * d;
            dv.push(-2.0 * w * d / nf);
        }
        let l_v = l_v / nf;
        // critics: towards y = r + γ V(s′, z)
        let mut l_q = 0f32;
        for c in critics.iter_mut() {
            c.dq.clear();
            let mut l = 0f32;
            for i in 0..n {
                let y = b.r[i] + value_next.out[i] * gamma;
                let e = c.net.tape.out[i] - y;
                l += e * e;
                c.dq.push(2.0 * e / nf);
            }
            l_q += l / nf;
        }
        // the actor's action, clipped, beside s and z_a for the frozen critics
        clipped.clear();
        clipped.extend(actor.tape.out.iter().map(|m| m.clamp(-1.0, 1.0)));
        concat_rows(&[(&b.s, o), (clipped, ad), (&b.z_actor, k)], n, sapz);
        let sapz = &*sapz;
        let (value_tape_in, dv) = (sz, &*dv);
        rayon::scope(|sc| {
            for c in critics.iter_mut() {
                sc.spawn(move |_| {
                    let net = &mut c.net;
                    net.shape.backward(
                        &net.params,
                        saz,
                        &mut net.tape,
                        &c.dq,
                        Some(&mut net.grads),
                        None,
                        serial,
                    );
                    net.shape
                        .forward(&net.params, sapz, &mut c.frozen_tape, serial);
                });
            }
            let value = &mut *value;
            sc.spawn(move |_| {
                value.shape.backward(
                    &value.params,
                    value_tape_in,
                    &mut value.tape,
                    dv,
                    Some(&mut value.grads),
                    None,
                    serial,
                );
            });
        });
        // actor: q = min of the frozen critics at (s, clip(μ), z_a)
        let mut q_sum = 0f32;
        let mut q_abs = 0f32;
        for i in 0..n {
            let q = critics[1..]
                .iter()
                .fold(critics[0].frozen_tape.out[i], |m, c| {
                    m.min(c.frozen_tape.out[i])
                });
            q_sum += q;
            q_abs += q.abs();
        }
        let scale = q_abs / nf + 1e-6;
        // which critic is the minimum per row, and so takes the gradient: the first on a tie
        argmin.clear();
        argmin.extend((0..n).map(|i| {
            let mut best = 0;
            for (j, c) in critics.iter().enumerate().skip(1) {
                if c.frozen_tape.out[i] < critics[best].frozen_tape.out[i] {
                    best = j;
                }
            }
            best
        }));
        let dq_row = -1.0 / (nf * scale);
        for (j, c) in critics.iter_mut().enumerate() {
            c.dq.clear();
            c.dq.extend(argmin.iter().map(|&m| if m == j { dq_row } else { 0.0 }));
        }
        critics.par_iter_mut().for_each(|c| {
            c.dx.resize(sapz.len(), 0.0);
            let net = &c.net;
            net.shape.backward(
                &net.params,
                sapz,
                &mut c.frozen_tape,
                &c.dq,
                None,
                Some(&mut c.dx),
                serial,
            );
        });
        let (mut bc, alpha) = (0f32, self.alpha);
        let half_ln_tau = 0.5 * std::f32::consts::TAU.ln();
        let w_in = o + ad + k;
        dmean.clear();
        for i in 0..n {
            let mut lp = 0f32;
            for j in 0..ad {
                let mu = actor.tape.out[i * ad + j];
                let e = b.a[i * ad + j] - mu;
                lp += -0.5 * e * e - half_ln_tau;
                let inside = (-1.0..=1.0).contains(&mu);
                let dq: f32 = critics.iter().map(|c| c.dx[i * w_in + o + j]).sum();
                dmean.push(if inside { dq } else { 0.0 } - alpha * e / nf);
            }
            bc += lp;
        }
        let l_pi = -(q_sum / nf) / scale - alpha * (bc / nf);
        let total = l_v + l_q + l_pi;
        if !total.is_finite() {
            return None;
        }
        actor.shape.backward(
            &actor.params,
            sza,
            &mut actor.tape,
            dmean,
            Some(&mut actor.grads),
            None,
            false,
        );
        let first = self.time == 0;
        let coef = self.adam.coef(self.time + 1, self.lr);
        let (pa, pb) = ((1.0 - self.tau) as f32, self.tau as f32);
        rayon::scope(|sc| {
            for c in critics.iter_mut() {
                sc.spawn(move |_| {
                    c.net.adam(&coef, first);
                    for (t, &p) in c.target.iter_mut().zip(&c.net.params) {
                        *t = *t * pa + p * pb;
                    }
                });
            }
            let value = &mut *value;
            sc.spawn(move |_| value.adam(&coef, first));
            let actor = &mut *actor;
            sc.spawn(move |_| actor.adam(&coef, first));
        });
        self.time += 1;
        Some([total as f64, l_v as f64, l_q as f64, l_pi as f64])
    }
}

impl<'a> FlatLearner<AgentObjective<'a>, 4> for AgentLearner {
    fn step(&mut self, batch: &PolicyBatch) -> Option<[f64; 4]> {
        AgentLearner::step(self, batch)
    }

    /// `agent` (the one the learner was made from, or one of its shape and ids) holding the learner's weights.
    fn online(&self, agent: Agent) -> Agent {
        let mut flat = self.value.params.clone();
        for c in &self.critics {
            flat.extend_from_slice(&c.net.params);
        }
        flat.extend_from_slice(&self.actor.params);
        with_params(agent, &flat)
    }

    /// The same for the target critics.
    fn target(&self, target: Critics) -> Critics {
        let flat: Vec<f32> = self.critics.iter().flat_map(|c| c.target.clone()).collect();
        with_params(target, &flat)
    }

    /// Adam's state, in the agent's visiting order.
    fn slots(&self) -> AdamSlots {
        let nets: Vec<&Net> = std::iter::once(&self.value)
            .chain(self.critics.iter().map(|c| &c.net))
            .chain(std::iter::once(&self.actor))
            .collect();
        AdamSlots {
            time: self.time,
            moment_1: nets.iter().flat_map(|n| n.moment_1.clone()).collect(),
            moment_2: nets.iter().flat_map(|n| n.moment_2.clone()).collect(),
        }
    }

    fn adam(&self) -> &AdamParams {
        &self.adam_params
    }
}

/// The agent's fast trainer for the training loop, continuing `agent`, `target` and `optim`.
pub(super) fn learner<'a>(
    agent: Agent,
    target: Critics,
    optim: ModuleOptimizer,
    cfg: &PolicyConfig,
    net: &AgentNet,
) -> Result<Cached<AgentLearner, AgentObjective<'a>, 4>, PolicyError> {
    Ok(Cached::new(agent, target, optim, |a, t, slots| {
        AgentLearner::new(a, t, slots, cfg, net)
    })?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::policy::{PolicyParams, init_nets, losses};
    use crate::training::{ScalarF64, polyak};
    use burn::optim::GradientsParams;
    use burn::tensor::Device;
    use rand_chacha::ChaCha8Rng;
    use rand_core::{Rng, SeedableRng};

    fn batch(n: usize, net: &AgentNet, rng: &mut ChaCha8Rng) -> PolicyBatch {
        let mut v = |len: usize, s: f32| -> Vec<f32> {
            (0..len)
                .map(|_| ((rng.next_u64() >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0) * s)
                .collect()
        };
        let unit = |v: Vec<f32>, k: usize| -> Vec<f32> {
            v.chunks(k)
                .flat_map(|r| {
                    let l = r.iter().map(|x| x * x).sum::<f32>().sqrt().max(1e-6);
                    r.iter().map(move |x| x / l).collect::<Vec<_>>()
                })
                .collect()
        };
        let (o, ad, k) = (net.obs_dim, net.action_dim, net.psi_dim);
        PolicyBatch {
            s: v(n * o, 3.0),
            s_next: v(n * o, 3.0),
            a: v(n * ad, 1.0),
            z: unit(v(n * k, 1.0), k),
            z_actor: unit(v(n * k, 1.0), k),
            r: v(n, 0.3),
        }
    }

    fn cfg_net(actor: Option<Vec<usize>>) -> (PolicyConfig, AgentNet) {
        let p = PolicyParams {
            hidden: vec![48, 48],
            actor_hidden: actor,
            batch: 40,
            ..PolicyParams::default()
        };
        let cfg = p.check().unwrap();
        let net = AgentNet {
            obs_dim: 9,
            action_dim: 3,
            psi_dim: 5,
            hidden: p.hidden.clone(),
            actor_hidden: p.actor_widths().to_vec(),
        };
        (cfg, net)
    }

    /// Ten updates through the fast learner and through burn's autodiff from the same weights and batches:
    /// the four losses, the agent's weights, the target critics and Adam's moments agree to float rounding.
    #[test]
    fn steps_match_burns_autodiff() {
        for actor in [None, Some(vec![64, 32, 32])] {
            let (cfg, net) = cfg_net(actor);
            let device = Device::default().autodiff();
            let (mut agent, mut target, mut optim) = init_nets(&cfg, &net, &device);
            let n = flat_params(&agent).len();
            let mut fast = AgentLearner::new(&agent, &target, AdamSlots::fresh(n), &cfg, &net);
            let mut rng = ChaCha8Rng::seed_from_u64(21);
            for step in 0..10 {
                let b = batch(cfg.batch, &net, &mut rng);
                let (total, parts) = losses(&agent, &target, &b, &cfg, &net, &device);
                let lb: Vec<f64> = std::iter::once(total.clone())
                    .chain(parts)
                    .map(|t| t.into_scalar_f64())
                    .collect();
                let grads = GradientsParams::from_grads(total.backward(), &agent);
                agent = optim.step(cfg.lr, agent, grads);
                target = polyak(&agent, target, cfg.polyak);
                let lf = fast.step(&b).expect("finite losses");
                for (what, (f, b)) in ["total", "value", "critics", "actor"]
                    .iter()
                    .zip(lf.iter().zip(&lb))
                {
                    assert!(
                        (f - b).abs() <= 1e-4 * b.abs().max(1e-2),
                        "step {step}: {what} loss {f} against burn's {b}"
                    );
                }
            }
            crate::training::flat::assert_state_agrees(
                (
                    &flat_params(&fast.online(agent.clone())),
                    &flat_params(&agent),
                ),
                (
                    &flat_params(&fast.target(target.clone())),
                    &flat_params(&target),
                ),
                (&fast.slots(), &AdamSlots::of(&optim, &agent).unwrap()),
            );
        }
    }

    #[test]
    fn results_are_the_same_on_one_thread_and_two() {
        let (cfg, net) = cfg_net(None);
        let device = Device::default().autodiff();
        let run = |threads: usize| {
            let (agent, target, _) = init_nets(&cfg, &net, &device);
            let n = flat_params(&agent).len();
            let mut fast = AgentLearner::new(&agent, &target, AdamSlots::fresh(n), &cfg, &net);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                for _ in 0..4 {
                    fast.step(&batch(cfg.batch, &net, &mut rng)).unwrap();
                }
            });
            flat_params(&fast.online(agent))
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(2));
    }
}
