//! ψ's update without autodiff: the expectile loss of [`super::loss`], its gradient written out by hand, Adam
//! and the Polyak average, over the flat networks of [`crate::nn::fast`], one ensemble member per core.
//!
//! Per step, each member (in parallel): its target network's pass over [s′; s; g] and its online network's
//! pass over [s; g]. Then the weights of the expectile loss from every member's target values (the one point
//! where the members meet), and again per member: the loss's gradient at the online outputs, the backward
//! pass, Adam and the Polyak step, on that member's own buffers. The members' arithmetic is independent, so
//! the weights are the same on any number of threads.
//!
//! The gradient, for V = −√max(‖ψ(s) − ψ(g)‖², 10⁻⁶) and the loss mean_i w_i (q_i − V_i)²:
//! ∂L/∂V_i = −2 w_i (q_i − V_i) / B; ∂V/∂ψ(s) = (ψ(s) − ψ(g)) / V where d² > 10⁻⁶ (0 below, as the clamp's
//! gradient), and ∂V/∂ψ(g) its negative. The values are the burn path's to float rounding (a test holds a
//! run of steps to burn's autodiff).

use burn::optim::ModuleOptimizer;
use rayon::prelude::*;

use super::{Batch, PsiObjective, Tdr, TdrConfig, TdrError};
use crate::nn::fast::{FastMlp, Tape, flat_params, with_params};
use crate::training::AdamParams;
use crate::training::adam::{FusedAdam, adam_block};
use crate::training::flat::{AdamSlots, Cached, FlatLearner};

/// The clamp under the square root of V (as in [`super::model::value`]).
const MIN_D2: f32 = 1e-6;

/// One ensemble member's weights, optimiser state and buffers.
struct Member {
    online: Vec<f32>,
    target: Vec<f32>,
    moment_1: Vec<f32>,
    moment_2: Vec<f32>,
    grads: Vec<f32>,
    target_tape: Tape,
    online_tape: Tape,
    v_next: Vec<f32>,
    v_cur: Vec<f32>,
    dout: Vec<f32>,
    loss: f32,
    dist: f32,
}

/// ψ's ensemble, its target and Adam's state as flat buffers, stepped by [`PsiLearner::step`].
pub struct PsiLearner {
    net: FastMlp,
    members: Vec<Member>,
    adam: FusedAdam,
    adam_params: AdamParams,
    /// Adam steps taken.
    time: usize,
    lr: f64,
    tau: f64,
    gamma: f32,
    expectile: f32,
    x3: Vec<f32>,
    x2: Vec<f32>,
    weight: Vec<f32>,
}

/// −√max(‖a_i − b_i‖², 10⁻⁶) for the rows of `a` and `b` (rows of `d` values) into `out`.
fn values(a: &[f32], b: &[f32], d: usize, out: &mut Vec<f32>) {
    out.clear();
    for (ra, rb) in a.chunks_exact(d).zip(b.chunks_exact(d)) {
        let mut s = 0f32;
        for (x, y) in ra.iter().zip(rb) {
            let e = x - y;
            s += e * e;
        }
        out.push(-(s.max(MIN_D2)).sqrt());
    }
}

impl Member {
    /// The expectile loss of this member's online values against its target's, its mean ψ-distance, and the
    /// loss's gradient at the online outputs ψ(s) and ψ(g) into `dout`.
    fn loss_gradient(&mut self, batch: &Batch, weight: &[f32], out: usize, gamma: f32) {
        let b = batch.reward.len();
        let m = self;
        let p = &m.online_tape.out;
        let (ps, pg) = p.split_at(b * out);
        m.dout.resize(2 * b * out, 0.0);
        let (ds, dg) = m.dout.split_at_mut(b * out);
        let (mut loss, mut dist) = (0f32, 0f32);
        for i in 0..b {
            let (rs, rg) = (&ps[i * out..(i + 1) * out], &pg[i * out..(i + 1) * out]);
            let mut d2 = 0f32;
            for (x, y) in rs.iter().zip(rg) {
                let e = x - y;
                d2 += e * e;
            }
            let v = -(d2.max(MIN_D2)).sqrt();
            let q = batch.reward[i] + batch.mask[i] * m.v_next[i] * gamma;
            let diff = q - v;
            loss += weight[i] * diff * diff;
            dist += -v;
            // ∂L/∂V, then through V = −√d² onto ψ(s) and ψ(g)
            let dv = -2.0 * weight[i] * diff / b as f32;
            let coef = if d2 > MIN_D2 { dv / v } else { 0.0 };
            for j in 0..out {
                let g = coef * (rs[j] - rg[j]);
                ds[i * out + j] = g;
                dg[i * out + j] = -g;
            }
        }
        m.loss = loss / b as f32;
        m.dist = dist / b as f32;
    }
}

impl PsiLearner {
    /// The learner holding `online`, `target` and the Adam state `slots` (in the ensemble's visiting order).
    pub fn new(online: &Tdr, target: &Tdr, slots: AdamSlots, cfg: &TdrConfig) -> Self {
        let net = FastMlp::of(&online.members[0]);
        let k = net.len();
        let members = online
            .members
            .iter()
            .zip(&target.members)
            .enumerate()
            .map(|(i, (o, t))| {
                let on = flat_params(o);
                assert_eq!(on.len(), k, "ψ's members differ in shape");
                Member {
                    online: on,
                    target: flat_params(t),
                    moment_1: slots.moment_1[i * k..(i + 1) * k].to_vec(),
                    moment_2: slots.moment_2[i * k..(i + 1) * k].to_vec(),
                    grads: vec![0.0; k],
                    target_tape: Tape::default(),
                    online_tape: Tape::for_backward(),
                    v_next: Vec::new(),
                    v_cur: Vec::new(),
                    dout: Vec::new(),
                    loss: 0.0,
                    dist: 0.0,
                }
            })
            .collect();
        Self {
            net,
            members,
            adam: cfg.adam.fused(),
            adam_params: cfg.adam,
            time: slots.time,
            lr: cfg.lr,
            tau: cfg.polyak,
            gamma: cfg.gamma as f32,
            expectile: cfg.expectile as f32,
            x3: Vec::new(),
            x2: Vec::new(),
            weight: Vec::new(),
        }
    }

    /// One update on `batch`: `Some((loss, mean ψ-distance of member 0))`, or `None` (and nothing updated)
    /// when the loss is not finite.
    pub fn step(&mut self, batch: &Batch) -> Option<(f64, f64)> {
        let b = batch.reward.len();
        let Self {
            net,
            members,
            x3,
            x2,
            weight,
            ..
        } = self;
        let d = net.input;
        let out = net.output;
        x3.clear();
        x3.extend_from_slice(&batch.s_next);
        x3.extend_from_slice(&batch.s);
        x3.extend_from_slice(&batch.g);
        x2.clear();
        x2.extend_from_slice(&batch.s);
        x2.extend_from_slice(&batch.g);
        debug_assert_eq!(x3.len(), 3 * b * d);
        // one member per thread: each product on its member's thread, unless there are threads to spare
        let serial = rayon::current_num_threads() <= members.len();
        let (net, x3, x2) = (&*net, &*x3, &*x2);
        members.par_iter_mut().for_each(|m| {
            net.forward(&m.target, x3, &mut m.target_tape, serial);
            let p = &m.target_tape.out;
            let (pn, rest) = p.split_at(b * out);
            let (ps, pg) = rest.split_at(b * out);
            values(pn, pg, out, &mut m.v_next);
            values(ps, pg, out, &mut m.v_cur);
            net.forward(&m.online, x2, &mut m.online_tape, serial);
        });
        // the expectile weights from every member's target values: min over members of V̄(s′), mean of V̄(s)
        let kf = members.len() as f32;
        let (gamma, tau) = (self.gamma, self.expectile);
        weight.clear();
        for i in 0..b {
            let min_next = members[1..]
                .iter()
                .fold(members[0].v_next[i], |a, m| a.min(m.v_next[i]));
            let mean_cur = members[1..]
                .iter()
                .fold(members[0].v_cur[i], |a, m| a + m.v_cur[i])
                / kf;
            let adv = batch.reward[i] + batch.mask[i] * min_next * gamma - mean_cur;
            let above = if adv >= 0.0 { 1.0 } else { 0.0 };
            weight.push(above * (2.0 * tau - 1.0) + (1.0 - tau));
        }
        let weight = &*weight;
        members
            .par_iter_mut()
            .for_each(|m| m.loss_gradient(batch, weight, out, gamma));
        let total: f32 = members.iter().map(|m| m.loss).sum();
        if !total.is_finite() {
            return None;
        }
        let first = self.time == 0;
        let coef = self.adam.coef(self.time + 1, self.lr);
        let (a, c) = ((1.0 - self.tau) as f32, self.tau as f32);
        members.par_iter_mut().for_each(|m| {
            net.backward(
                &m.online,
                x2,
                &mut m.online_tape,
                &m.dout,
                Some(&mut m.grads),
                None,
                serial,
            );
            adam_block(
                &mut m.online,
                &m.grads,
                &mut m.moment_1,
                &mut m.moment_2,
                &coef,
                first,
            );
            for (t, &o) in m.target.iter_mut().zip(&m.online) {
                *t = *t * a + o * c;
            }
        });
        self.time += 1;
        Some((total as f64, self.members[0].dist as f64))
    }
}

impl<'a> FlatLearner<PsiObjective<'a>, 2> for PsiLearner {
    fn step(&mut self, batch: &Batch) -> Option<[f64; 2]> {
        PsiLearner::step(self, batch).map(|(loss, dist)| [loss, dist])
    }

    /// `online` (the ensemble the learner was made from, or one of its shape and ids) holding the learner's
    /// weights.
    fn online(&self, online: Tdr) -> Tdr {
        let flat: Vec<f32> = self.members.iter().flat_map(|m| m.online.clone()).collect();
        with_params(online, &flat)
    }

    /// The same for the target network.
    fn target(&self, target: Tdr) -> Tdr {
        let flat: Vec<f32> = self.members.iter().flat_map(|m| m.target.clone()).collect();
        with_params(target, &flat)
    }

    /// Adam's state, in the ensemble's visiting order.
    fn slots(&self) -> AdamSlots {
        AdamSlots {
            time: self.time,
            moment_1: self
                .members
                .iter()
                .flat_map(|m| m.moment_1.clone())
                .collect(),
            moment_2: self
                .members
                .iter()
                .flat_map(|m| m.moment_2.clone())
                .collect(),
        }
    }

    /// Adam's settings.
    fn adam(&self) -> &AdamParams {
        &self.adam_params
    }
}

/// ψ's fast trainer for the training loop, continuing `online`, `target` and `optim`.
pub(super) fn learner<'a>(
    online: Tdr,
    target: Tdr,
    optim: ModuleOptimizer,
    cfg: &TdrConfig,
) -> Result<Cached<PsiLearner, PsiObjective<'a>, 2>, TdrError> {
    Ok(Cached::new(online, target, optim, |o, t, slots| {
        PsiLearner::new(o, t, slots, cfg)
    })?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::fast::max_rel;
    use crate::tdr::{TdrParams, init_nets, loss};
    use crate::training::{ScalarF64, polyak};
    use burn::optim::GradientsParams;
    use burn::tensor::Device;
    use rand_chacha::ChaCha8Rng;
    use rand_core::{Rng, SeedableRng};

    fn batch(b: usize, d: usize, rng: &mut ChaCha8Rng) -> Batch {
        let mut v = |n: usize, s: f32| -> Vec<f32> {
            (0..n)
                .map(|_| ((rng.next_u64() >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0) * s)
                .collect()
        };
        let s = v(b * d, 3.0);
        let mut g = v(b * d, 3.0);
        let s_next: Vec<f32> = s.iter().zip(v(b * d, 0.1)).map(|(a, e)| a + e).collect();
        // a few goals equal to their state: reward 0, mask 0, and d² at the clamp for ψ(s) = ψ(g)
        let hit: Vec<bool> = (0..b).map(|i| i == 0 || i % 7 == 3).collect();
        for (i, &h) in hit.iter().enumerate() {
            if h {
                g[i * d..(i + 1) * d].copy_from_slice(&s[i * d..(i + 1) * d]);
            }
        }
        Batch {
            reward: hit.iter().map(|&h| if h { 0.0 } else { -1.0 }).collect(),
            mask: hit.iter().map(|&h| if h { 0.0 } else { 1.0 }).collect(),
            s,
            s_next,
            g,
        }
    }

    /// Ten updates through the fast learner and through burn's autodiff (the loop of `training::fit`) from the
    /// same weights and batches: losses, weights, targets and Adam's moments agree to float rounding, and the
    /// learner's state written back into burn's modules and optimiser continues the burn path.
    #[test]
    fn steps_match_burns_autodiff() {
        let cfg = TdrParams {
            hidden: vec![64, 64],
            batch: 48,
            ..TdrParams::default()
        }
        .check()
        .unwrap();
        let d = 7;
        let device = Device::default().autodiff();
        let (mut online, mut target, mut optim) = init_nets(&cfg, d, &device);
        let mut fast = PsiLearner::new(
            &online,
            &target,
            AdamSlots::fresh(flat_params(&online).len()),
            &cfg,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for step in 0..10 {
            let bt = batch(cfg.batch, d, &mut rng);
            let (total, dist) = loss(&online, &target, &bt, &cfg, &device);
            let (lb, db) = (total.clone().into_scalar_f64(), dist.into_scalar_f64());
            let grads = GradientsParams::from_grads(total.backward(), &online);
            online = optim.step(cfg.lr, online, grads);
            target = polyak(&online, target, cfg.polyak);
            let (lf, df) = fast.step(&bt).expect("finite loss");
            assert!(
                (lf - lb).abs() <= 1e-4 * lb.abs(),
                "step {step}: loss {lf} vs burn's {lb}"
            );
            assert!(
                (df - db).abs() <= 1e-4 * db.abs(),
                "step {step}: distance {df} vs burn's {db}"
            );
        }
        crate::training::flat::assert_state_agrees(
            (
                &flat_params(&fast.online(online.clone())),
                &flat_params(&online),
            ),
            (
                &flat_params(&fast.target(target.clone())),
                &flat_params(&target),
            ),
            (&fast.slots(), &AdamSlots::of(&optim, &online).unwrap()),
        );
        // the learner's state as burn's modules and optimiser: burn's next step from it matches the learner's
        let on2 = fast.online(online.clone());
        let ta2 = fast.target(target.clone());
        let mut op2 = fast.slots().optimizer(&on2, fast.adam()).unwrap();
        let bt = batch(cfg.batch, d, &mut rng);
        let (total, _) = loss(&on2, &ta2, &bt, &cfg, &device);
        let grads = GradientsParams::from_grads(total.backward(), &on2);
        let on2 = op2.step(cfg.lr, on2, grads);
        fast.step(&bt).unwrap();
        let (a, b) = (flat_params(&fast.online(online)), flat_params(&on2));
        assert!(max_rel(&a, &b) < 1e-5, "continued: {}", max_rel(&a, &b));
    }

    #[test]
    fn results_are_the_same_on_one_thread_and_two() {
        let cfg = TdrParams {
            hidden: vec![32, 32],
            batch: 40,
            ..TdrParams::default()
        }
        .check()
        .unwrap();
        let device = Device::default().autodiff();
        let run = |threads: usize| {
            let (online, target, _) = init_nets(&cfg, 5, &device);
            let n = flat_params(&online).len();
            let mut fast = PsiLearner::new(&online, &target, AdamSlots::fresh(n), &cfg);
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap();
            pool.install(|| {
                for _ in 0..4 {
                    fast.step(&batch(cfg.batch, 5, &mut rng)).unwrap();
                }
            });
            flat_params(&fast.online(online))
                .iter()
                .map(|v| v.to_bits())
                .collect::<Vec<_>>()
        };
        assert_eq!(run(1), run(2));
    }
}
