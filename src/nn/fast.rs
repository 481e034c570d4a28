//! The crate's MLP ([`Mlp`]) without autodiff: forward and backward written for its fixed architecture
//! (Linear → GELU → LayerNorm hidden layers, or Linear → GELU for the actor, then a linear head) over one flat
//! parameter buffer per network, with every activation buffer allocated once per run ([`Tape`]).
//!
//! The fast trainers (ψ in [`crate::tdr::fast`], the agent in [`crate::policy::fast`]) hold their networks this
//! way between checkpoints; burn's modules stay the model and checkpoint format: [`flat_params`] reads a
//! module's parameters into a buffer in burn's visiting order, [`with_params`] writes a buffer back into a
//! module (ids kept), so a checkpoint written from either path is the same kind of file.
//!
//! The kernels are those the burn path runs: the products of [`crate::kernels::f32`] (or bf16 for the
//! hidden-to-hidden layers, as [`Mlp::forward`] multiplies them), the row kernels of GELU → LayerNorm with the
//! same fixed 32-row chunks for dγ and dβ, and the bias gradients as the same column sums, so a network's
//! gradients are the burn path's to float rounding (a test holds them to it).

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param, ParamId};
use burn::tensor::{Tensor, TensorData};

use super::linear::{Matmul, column_sums};
use super::mlp::Mlp;
use crate::kernels::rows::{
    Level, backward_rows, backward_rows_kept, forward_rows, forward_rows_keep, gelu_block,
};
use crate::kernels::{MatRef, bf16, f32 as f32k};

/// Rows per partial sum of dγ and dβ: the burn path's chunk (`nn::fused`), so the sums add in its order.
const CHUNK_ROWS: usize = 32;

/// One MLP's widths and where each parameter lies in its flat buffer. The buffer is in burn's visiting order
/// of [`Mlp`]: each hidden layer's weight [in, out] and bias, then each LayerNorm's γ and β, then the head's
/// weight and bias.
#[derive(Clone, Debug, PartialEq)]
pub struct FastMlp {
    pub input: usize,
    pub hidden: Vec<usize>,
    pub output: usize,
    /// The LayerNorms' ε; `None`: hidden layers without LayerNorm (the actor).
    pub layer_norm: Option<f32>,
    /// The hidden-to-hidden layers' products; the input layer and the head multiply in f32, as in
    /// [`Mlp::forward`].
    pub matmul: Matmul,
    w: Vec<usize>,
    b: Vec<usize>,
    gamma: Vec<usize>,
    beta: Vec<usize>,
    head_w: usize,
    head_b: usize,
    len: usize,
}

impl FastMlp {
    pub fn new(
        input: usize,
        hidden: &[usize],
        output: usize,
        layer_norm: Option<f32>,
        matmul: Matmul,
    ) -> Self {
        let mut at = 0;
        let (mut w, mut b, mut gamma, mut beta) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        let mut din = input;
        for &h in hidden {
            w.push(at);
            at += din * h;
            b.push(at);
            at += h;
            din = h;
        }
        if layer_norm.is_some() {
            for &h in hidden {
                gamma.push(at);
                at += h;
                beta.push(at);
                at += h;
            }
        }
        let head_w = at;
        at += din * output;
        let head_b = at;
        at += output;
        Self {
            input,
            hidden: hidden.to_vec(),
            output,
            layer_norm,
            matmul,
            w,
            b,
            gamma,
            beta,
            head_w,
            head_b,
            len: at,
        }
    }

    /// The shape of `m` (its widths, LayerNorms and products).
    pub fn of(m: &Mlp) -> Self {
        let hidden: Vec<usize> = m.hidden.iter().map(|l| l.weight.dims()[1]).collect();
        let head = m.head.weight.dims();
        let input = m.hidden.first().map_or(head[0], |l| l.weight.dims()[0]);
        let layer_norm = (!m.norms.is_empty()).then_some(m.ln_eps as f32);
        Self::new(input, &hidden, head[1], layer_norm, m.matmul)
    }

    /// Values in the flat buffer.
    pub fn len(&self) -> usize {
        self.len
    }

    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Width into hidden layer `i` (or into the head, for `i` = the number of hidden layers).
    fn width_in(&self, i: usize) -> usize {
        if i == 0 {
            self.input
        } else {
            self.hidden[i - 1]
        }
    }

    /// The products of hidden layer `i` (the input layer's are f32).
    fn layer_matmul(&self, i: usize) -> Matmul {
        if i == 0 { Matmul::F32 } else { self.matmul }
    }

    /// Forward over the rows of `x` (`rows × input`, row-major), keeping what the backward pass reads in
    /// `tape`; the outputs are `tape.out` (`rows × output`). `serial`: every product on the calling thread.
    pub fn forward(&self, params: &[f32], x: &[f32], tape: &mut Tape, serial: bool) {
        assert_eq!(params.len(), self.len, "FastMlp: parameter buffer size");
        assert_eq!(x.len() % self.input.max(1), 0, "FastMlp: input width");
        let n = x.len() / self.input.max(1);
        tape.resize(self, n);
        let level = Level::detected();
        for (i, &h) in self.hidden.iter().enumerate() {
            let din = self.width_in(i);
            let (before, from_here) = tape.act.split_at_mut(i);
            let a_in: &[f32] = if i == 0 { x } else { &before[i - 1] };
            let pre = &mut tape.pre[i];
            product(
                self.layer_matmul(i),
                serial,
                MatRef::row_major(a_in, n, din),
                MatRef::row_major(&params[self.w[i]..self.w[i] + din * h], din, h),
                &params[self.b[i]..self.b[i] + h],
                pre,
            );
            let act = &mut from_here[0];
            let Some(eps) = self.layer_norm else {
                gelu_block(level, pre, None, act);
                continue;
            };
            let gamma = &params[self.gamma[i]..self.gamma[i] + h];
            let beta = &params[self.beta[i]..self.beta[i] + h];
            if tape.keep {
                let (nrm, dgelu, rstd) = (&mut tape.nrm[i], &mut tape.dgelu[i], &mut tape.rstd[i]);
                forward_rows_keep(level, pre, gamma, beta, eps, act, nrm, dgelu, rstd);
            } else {
                forward_rows(level, pre, gamma, beta, eps, act);
            }
        }
        let last = self.width_in(self.hidden.len());
        let h_last: &[f32] = match tape.act.last() {
            Some(a) => a,
            None => x,
        };
        product(
            Matmul::F32,
            serial,
            MatRef::row_major(h_last, n, last),
            MatRef::row_major(
                &params[self.head_w..self.head_w + last * self.output],
                last,
                self.output,
            ),
            &params[self.head_b..self.head_b + self.output],
            &mut tape.out,
        );
    }

    /// Backward of the last [`FastMlp::forward`] over `x` for the upstream gradient `dout` of its outputs:
    /// the parameters' gradients into `grads` (a buffer of [`FastMlp::len`], overwritten) when given, and the
    /// input's into `dx` when given (a frozen network's input gradient, as the actor's loss needs the critic's).
    #[allow(clippy::too_many_arguments)]
    pub fn backward(
        &self,
        params: &[f32],
        x: &[f32],
        tape: &mut Tape,
        dout: &[f32],
        mut grads: Option<&mut [f32]>,
        dx: Option<&mut [f32]>,
        serial: bool,
    ) {
        let n = tape.rows;
        assert_eq!(x.len(), n * self.input, "FastMlp: backward input size");
        assert_eq!(dout.len(), n * self.output, "FastMlp: dout size");
        if let Some(g) = grads.as_deref() {
            assert_eq!(g.len(), self.len, "FastMlp: gradient buffer size");
        }
        let nh = self.hidden.len();
        let last = self.width_in(nh);
        let h_last: &[f32] = match tape.act.last() {
            Some(a) => a,
            None => x,
        };
        if let Some(g) = grads.as_deref_mut() {
            // dW = hᵀ · dy, db = column sums of dy
            let (w, b) = (self.head_w, self.head_b);
            let rows = MatRef::row_major(h_last, n, last).t();
            let dy = MatRef::row_major(dout, n, self.output);
            product(
                Matmul::F32,
                serial,
                rows,
                dy,
                &[],
                &mut g[w..w + last * self.output],
            );
            g[b..b + self.output].copy_from_slice(&column_sums(dout, self.output));
        }
        let head_wt = MatRef::row_major(
            &params[self.head_w..self.head_w + last * self.output],
            last,
            self.output,
        )
        .t();
        // the gradient of the last hidden layer's output (without hidden layers, of the input)
        let mut dx = dx;
        let into = if nh == 0 {
            dx.take()
        } else {
            tape.dact.resize(n * last, 0.0);
            Some(&mut tape.dact[..])
        };
        if let Some(d) = into {
            let dy = MatRef::row_major(dout, n, self.output);
            product(Matmul::F32, serial, dy, head_wt, &[], d);
        }
        for i in (0..nh).rev() {
            let (h, din) = (self.hidden[i], self.width_in(i));
            tape.dpre.resize(n * h, 0.0);
            self.activation_backward(params, i, tape, grads.as_deref_mut());
            let a_in: &[f32] = if i == 0 { x } else { &tape.act[i - 1] };
            if let Some(g) = grads.as_deref_mut() {
                product(
                    self.layer_matmul(i),
                    serial,
                    MatRef::row_major(a_in, n, din).t(),
                    MatRef::row_major(&tape.dpre, n, h),
                    &[],
                    &mut g[self.w[i]..self.w[i] + din * h],
                );
                g[self.b[i]..self.b[i] + h].copy_from_slice(&column_sums(&tape.dpre, h));
            }
            let wt = MatRef::row_major(&params[self.w[i]..self.w[i] + din * h], din, h).t();
            // the gradient of the layer's input: the layer below's output, or the network's input
            let into = if i > 0 {
                tape.dact.resize(n * din, 0.0);
                Some(&mut tape.dact[..])
            } else {
                dx.take()
            };
            if let Some(d) = into {
                let dpre = MatRef::row_major(&tape.dpre, n, h);
                product(self.layer_matmul(i), serial, dpre, wt, &[], d);
            }
        }
    }
}

impl FastMlp {
    /// Hidden layer `i`'s element-wise tail backward: the gradient of its pre-activation into `tape.dpre`
    /// from that of its output in `tape.dact`, and (with LayerNorm) dγ and dβ into `grads`, summed over fixed
    /// 32-row chunks as the burn path sums them.
    fn activation_backward(
        &self,
        params: &[f32],
        i: usize,
        tape: &mut Tape,
        grads: Option<&mut [f32]>,
    ) {
        let level = Level::detected();
        let h = self.hidden[i];
        let pre = &tape.pre[i];
        let Some(eps) = self.layer_norm else {
            gelu_block(level, pre, Some(&tape.dact), &mut tape.dpre);
            return;
        };
        let gamma = &params[self.gamma[i]..self.gamma[i] + h];
        // dγ and dβ (adjacent in the buffer) summed chunk by chunk from zero, in the burn path's order
        let mut sums = grads.map(|g| {
            debug_assert_eq!(self.beta[i], self.gamma[i] + h);
            let s = &mut g[self.gamma[i]..self.gamma[i] + 2 * h];
            s.fill(0.0);
            s
        });
        tape.acc.resize(2 * h, 0.0);
        for (c, (dp, g)) in tape
            .dpre
            .chunks_mut(CHUNK_ROWS * h)
            .zip(tape.dact.chunks(CHUNK_ROWS * h))
            .enumerate()
        {
            tape.acc.fill(0.0);
            let (at, len) = (c * CHUNK_ROWS * h, dp.len());
            if tape.keep {
                let rows = at / h..(at + len) / h;
                backward_rows_kept(
                    level,
                    &tape.nrm[i][at..at + len],
                    &tape.dgelu[i][at..at + len],
                    &tape.rstd[i][rows],
                    gamma,
                    g,
                    dp,
                    &mut tape.acc,
                );
            } else {
                backward_rows(level, &pre[at..at + len], gamma, g, eps, dp, &mut tape.acc);
            }
            if let Some(s) = sums.as_deref_mut() {
                for (t, a) in s.iter_mut().zip(&tape.acc) {
                    *t += a;
                }
            }
        }
    }
}

/// `out = a · b (+ bias on every row)` with the given products; f32 rounds the product, then adds the bias, as
/// the burn path does.
fn product(matmul: Matmul, serial: bool, a: MatRef, b: MatRef, bias: &[f32], out: &mut [f32]) {
    match matmul {
        Matmul::F32 => {
            if serial {
                f32k::matmul_serial(a, b, out);
            } else {
                f32k::matmul(a, b, out);
            }
            if !bias.is_empty() {
                for row in out.chunks_exact_mut(bias.len()) {
                    for (y, &c) in row.iter_mut().zip(bias) {
                        *y += c;
                    }
                }
            }
        }
        Matmul::Bf16(isa) => bf16::matmul_bias(isa, a, b, bias, out),
    }
}

/// What one forward pass keeps for its backward pass, and the backward pass's scratch; sized on first use and
/// reused from step to step.
#[derive(Default, Debug, Clone)]
pub struct Tape {
    /// Whether the forward pass also keeps each LayerNorm layer's normalised values, GELU derivatives and 1/σ,
    /// so that the backward pass reads them instead of recomputing them ([`Tape::for_backward`]); a tape of a
    /// forward-only pass (a target network) leaves it off and writes less.
    keep: bool,
    rows: usize,
    /// Each hidden layer's pre-activation.
    pre: Vec<Vec<f32>>,
    /// Each hidden layer's output.
    act: Vec<Vec<f32>>,
    /// The network's outputs, `rows × output`.
    pub out: Vec<f32>,
    dact: Vec<f32>,
    dpre: Vec<f32>,
    acc: Vec<f32>,
    /// With `keep`, per LayerNorm layer: the normalised GELU outputs and GELU's derivative (`rows × width`),
    /// and each row's 1/σ.
    nrm: Vec<Vec<f32>>,
    dgelu: Vec<Vec<f32>>,
    rstd: Vec<Vec<f32>>,
}

impl Tape {
    /// A tape for a pass whose backward runs: its forward keeps what the backward would recompute (the same
    /// bits either way).
    pub fn for_backward() -> Self {
        Self {
            keep: true,
            ..Self::default()
        }
    }

    fn resize(&mut self, net: &FastMlp, rows: usize) {
        self.rows = rows;
        let layers = net.hidden.len();
        self.pre.resize(layers, Vec::new());
        self.act.resize(layers, Vec::new());
        for (i, &h) in net.hidden.iter().enumerate() {
            self.pre[i].resize(rows * h, 0.0);
            self.act[i].resize(rows * h, 0.0);
        }
        if self.keep && net.layer_norm.is_some() {
            for v in [&mut self.nrm, &mut self.dgelu, &mut self.rstd] {
                v.resize(layers, Vec::new());
            }
            for (i, &h) in net.hidden.iter().enumerate() {
                self.nrm[i].resize(rows * h, 0.0);
                self.dgelu[i].resize(rows * h, 0.0);
                self.rstd[i].resize(rows, 0.0);
            }
        }
        self.out.resize(rows * net.output, 0.0);
    }
}

/// A module's parameter values, concatenated in burn's visiting order.
pub fn flat_params<M: Module>(m: &M) -> Vec<f32> {
    struct Flatten(Vec<f32>);
    impl ModuleVisitor for Flatten {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let v = param
                .val()
                .into_data()
                .try_to_vec::<f32>()
                .expect("f32 parameters");
            self.0.extend_from_slice(&v);
        }
    }
    let mut f = Flatten(Vec::new());
    m.visit(&mut f);
    f.0
}

/// The ids and sizes of a module's parameters, in visiting order.
pub fn param_slots<M: Module>(m: &M) -> Vec<(ParamId, usize)> {
    struct Slots(Vec<(ParamId, usize)>);
    impl ModuleVisitor for Slots {
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            self.0.push((param.id, param.val().shape().num_elements()));
        }
    }
    let mut s = Slots(Vec::new());
    m.visit(&mut s);
    s.0
}

/// `m` with its parameters' values taken from `flat` (in visiting order; ids, shapes, devices and whether
/// each takes gradients kept). Panics if `flat` does not hold exactly the module's values.
pub fn with_params<M: Module>(m: M, flat: &[f32]) -> M {
    struct Fill<'a> {
        flat: &'a [f32],
        at: usize,
    }
    impl ModuleMapper for Fill<'_> {
        fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
            let (id, value, mapper) = param.consume();
            let shape = value.shape();
            let n = shape.num_elements();
            let device = value.device();
            let grad = value.is_require_grad();
            let v = self.flat[self.at..self.at + n].to_vec();
            self.at += n;
            let t: Tensor<D> = Tensor::from_data(TensorData::new(v, shape), &device);
            let t = if grad { t.require_grad() } else { t };
            Param::from_mapped_value(id, t, mapper)
        }
    }
    let mut f = Fill { flat, at: 0 };
    let m = m.map(&mut f);
    assert_eq!(
        f.at,
        flat.len(),
        "with_params: {} values for a module of {}",
        flat.len(),
        f.at
    );
    m
}

/// The largest difference between `a` and `b`, relative to `b`'s largest magnitude (the tests' measure of
/// agreement between the fast trainers and burn's autodiff).
#[cfg(test)]
pub(crate) fn max_rel(a: &[f32], b: &[f32]) -> f32 {
    let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-6);
    a.iter()
        .zip(b)
        .fold(0f32, |m, (x, y)| m.max((x - y).abs() / scale))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::bf16::Isa;
    use burn::tensor::Device;
    use rand_chacha::ChaCha8Rng;
    use rand_core::{Rng, SeedableRng};

    fn randv(n: usize, scale: f32, rng: &mut ChaCha8Rng) -> Vec<f32> {
        (0..n)
            .map(|_| ((rng.next_u64() >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0) * scale)
            .collect()
    }

    fn vals<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap()
    }

    /// (outputs, parameter gradients in visiting order, input gradient) of sum(mlp(x) ⊙ r) through burn's
    /// autodiff.
    fn burn_run(m: &Mlp, x: &[f32], r: &[f32], n: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let device = Device::default().autodiff();
        let din = x.len() / n;
        let xt: Tensor<2> =
            Tensor::from_data(TensorData::new(x.to_vec(), [n, din]), &device).require_grad();
        let y = m.forward(xt.clone());
        let dout = y.dims()[1];
        let rt: Tensor<2> = Tensor::from_data(TensorData::new(r.to_vec(), [n, dout]), &device);
        let loss = (y.clone() * rt).sum();
        let grads = loss.backward();
        let dx = vals(xt.grad(&grads).unwrap());
        let params = burn::optim::GradientsParams::from_grads(grads, m);
        let mut g = Vec::new();
        struct G<'a>(&'a burn::optim::GradientsParams, &'a mut Vec<f32>);
        impl ModuleVisitor for G<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                let v = self
                    .0
                    .get::<D>(param.id)
                    .expect("a gradient for every parameter");
                self.1.extend(vals(v));
            }
        }
        m.visit(&mut G(&params, &mut g));
        (vals(y), g, dx)
    }

    fn assert_close(what: &str, a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len(), "{what}: lengths");
        let scale = b.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-3);
        for (i, (&p, &q)) in a.iter().zip(b).enumerate() {
            assert!(
                (p - q).abs() <= tol * scale,
                "{what}: element {i} is {p}, burn's {q} (tolerance {tol} × {scale})"
            );
        }
    }

    fn check(m: Mlp, n: usize, tol: f32) {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let net = FastMlp::of(&m);
        let x = randv(n * net.input, 2.0, &mut rng);
        let r = randv(n * net.output, 1.0, &mut rng);
        let (y, g, dx) = burn_run(&m, &x, &r, n);
        let params = flat_params(&m);
        assert_eq!(params.len(), net.len());
        for serial in [false, true] {
            let mut bits = Vec::new();
            for mut tape in [Tape::default(), Tape::for_backward()] {
                net.forward(&params, &x, &mut tape, serial);
                assert_close("outputs", &tape.out, &y, tol);
                let mut grads = vec![f32::NAN; net.len()];
                let mut gx = vec![f32::NAN; x.len()];
                net.backward(
                    &params,
                    &x,
                    &mut tape,
                    &r,
                    Some(&mut grads),
                    Some(&mut gx),
                    serial,
                );
                assert_close("parameter gradients", &grads, &g, tol);
                assert_close("input gradient", &gx, &dx, tol);
                let all = tape.out.iter().chain(&grads).chain(&gx);
                bits.push(all.map(|v| v.to_bits()).collect::<Vec<_>>());
            }
            // a tape that keeps the forward's values gives the bits of one that recomputes them
            assert_eq!(
                bits[0], bits[1],
                "kept and recomputed backward (serial {serial})"
            );
        }
    }

    #[test]
    fn forward_and_backward_match_burns_autodiff() {
        let device = Device::default().autodiff();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        // ψ's and the critics' shape (LayerNorm), and the actor's (no LayerNorm, small head)
        check(
            Mlp::new(29, &[64, 48], 32, 1e-6, &mut rng, &device),
            70,
            1e-5,
        );
        check(
            Mlp::build(61, &[64, 64, 40], 8, None, 1e-2, &mut rng, &device),
            100,
            1e-5,
        );
        // more rows than one 32-row chunk and an odd remainder
        check(Mlp::new(5, &[33], 1, 1e-6, &mut rng, &device), 257, 1e-5);
    }

    #[test]
    fn bf16_hidden_layers_match_burns_bf16_path() {
        for isa in [Isa::Amx, Isa::Avx512Bf16] {
            if !bf16::supports(isa) {
                crate::kernels::skip_or_require(isa.name(), isa.cpu_feature());
                continue;
            }
            let device = Device::default().autodiff();
            let mut rng = ChaCha8Rng::seed_from_u64(4);
            let m =
                Mlp::new(29, &[64, 64], 32, 1e-6, &mut rng, &device).with_matmul(Matmul::Bf16(isa));
            check(m, 96, 1e-5);
        }
    }

    #[test]
    fn params_round_trip_through_a_module_with_their_ids() {
        let device = Device::default().autodiff();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let m = Mlp::new(7, &[9, 9], 3, 1e-6, &mut rng, &device)
            .map(&mut crate::nn::mlp::SequentialIds(1));
        let before = param_slots(&m);
        let flat: Vec<f32> = (0..FastMlp::of(&m).len()).map(|i| i as f32).collect();
        let m = with_params(m, &flat);
        assert_eq!(flat_params(&m), flat);
        assert_eq!(param_slots(&m), before);
        assert_eq!(before[0].0, ParamId::from(1u64));
    }
}
