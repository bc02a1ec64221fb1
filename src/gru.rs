//! The GRU of the PPO update on the CPU, with a hand-written backward through time.
//!
//! Autograd's backward of `nn::GRU` runs some thirty small ops per time step, and with
//! episode starts inside the chunks the sequence must also be cut into pieces. Here the
//! forward runs libtorch's own kernels in the order of its CPU GRU cell, resets the state
//! with a per-step mask, and keeps the gates; the backward then runs one matrix product per
//! step, does the gate arithmetic in one Rust pass, and leaves the weight gradients to four
//! large products after the loop. A [`Backprop`] hands the result back to autograd.
use tch::{nn, Device, Kind, Tensor};

use crate::slices::{slice, slice_mut};

/// One GRU layer's parameters, shared with the `nn::GRU` that `nn::gru` built.
#[derive(Debug)]
pub struct GruWeights {
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
}

impl GruWeights {
    /// The parameters `nn::gru` created under `p` (one layer, with biases).
    pub fn from_path(p: &nn::Path) -> Option<Self> {
        Some(Self {
            w_ih: p.get("weight_ih_l0")?,
            w_hh: p.get("weight_hh_l0")?,
            b_ih: p.get("bias_ih_l0")?,
            b_hh: p.get("bias_hh_l0")?,
        })
    }

    /// Whether [`forward`] can run on these weights: f32 on the CPU.
    pub fn on_cpu_f32(&self) -> bool {
        self.w_ih.device() == Device::Cpu && self.w_ih.kind() == Kind::Float
    }

    /// The same parameters (shallow clones: one storage, one gradient).
    fn share(&self) -> Self {
        Self {
            w_ih: self.w_ih.shallow_clone(),
            w_hh: self.w_hh.shallow_clone(),
            b_ih: self.b_ih.shallow_clone(),
            b_hh: self.b_hh.shallow_clone(),
        }
    }

    /// The same weights laid out for [`StepGru::step`], as they are now.
    pub fn for_steps(&self) -> StepGru {
        let _guard = tch::no_grad_guard();
        StepGru {
            w_ih_t: self.w_ih.tr().contiguous(),
            w_hh_t: self.w_hh.tr().contiguous(),
            b_ih: self.b_ih.detach().copy(),
            b_hh: self.b_hh.detach().copy(),
        }
    }

    fn hidden(&self) -> usize {
        self.w_hh.size()[1] as usize
    }
}

/// A copy of a GRU's weights for one step of inference, with each weight transposed into
/// a contiguous `[in, 3H]`: on the narrow batch of a step MKL multiplies that layout without
/// repacking the weight, which `nn::GRU`'s `[3H, in]` needs on every call.
#[derive(Debug)]
pub struct StepGru {
    w_ih_t: Tensor,
    w_hh_t: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
}

impl StepGru {
    /// One step from `h` (`[M, H]`) on input `x` (`[M, I]`), without gradients: the ops of
    /// libtorch's CPU GRU cell, in its order, so only the products' layout differs from it.
    pub fn step(&self, x: &Tensor, h: &Tensor) -> Tensor {
        let gi = self.b_ih.addmm(x, &self.w_ih_t);
        let gh = self.b_hh.addmm(h, &self.w_hh_t);
        let (gi, mut gh) = (gi.chunk(3, 1), gh.chunk(3, 1));
        let r = gh[0].g_add_(&gi[0]).sigmoid_();
        let z = gh[1].g_add_(&gi[1]).sigmoid_();
        let n = gi[2].g_add(&gh[2].g_mul_(&r)).tanh_();
        (h - &n).g_mul_(&z).g_add_(&n)
    }
}

/// What one taped forward keeps for its backward.
struct Tape {
    /// The GRU's input, with its autograd graph, `[L, M, I]`.
    input: Tensor,
    /// The same values, detached, `[L·M, I]`.
    x: Tensor,
    /// 0 where an episode starts (the state entering that step is zeroed), else 1; `[L·M]`.
    keep: Vec<f32>,
    /// The state entering each step, after the reset, `[L, M, H]`.
    h_in: Tensor,
    /// The output: a leaf that collects the loss's gradient, `[L, M, H]`.
    out: Tensor,
    /// Reset and update gates, `[L, M, 2H]`.
    rz: Tensor,
    /// Candidate state, `[L, M, H]`.
    n: Tensor,
    /// The hidden part of the candidate's pre-activation (`W_hn h + b_hn`), `[L, M, H]`.
    ghn: Tensor,
    weights: GruWeights,
    sizes: (usize, usize, usize, usize),
}

/// Runs the GRU over `input` (`[L, M, I]`, f32 on the CPU) from `h0` (`[1, M, H]`); the state
/// entering step t of sequence m is zeroed where `keep[t·M + m]` is 0. Returns the output
/// `[L, M, H]` and the final state `[1, M, H]`, without autograd graphs, and records in `bp`
/// what [`Backprop::backward`] needs to carry the output's gradient back.
pub fn forward(
    w: &GruWeights,
    input: &Tensor,
    h0: &Tensor,
    keep: Vec<f32>,
    bp: &mut Backprop,
) -> (Tensor, Tensor) {
    let _guard = tch::no_grad_guard();
    let dims = input.size();
    let (l, m, i) = (dims[0] as usize, dims[1] as usize, dims[2] as usize);
    let h = w.hidden();
    assert_eq!(keep.len(), l * m, "one keep flag per step and sequence");
    assert_eq!(h0.numel(), m * h, "h0 is [1, M, H]");
    let opts = (Kind::Float, Device::Cpu);
    let x = input.detach().contiguous().view([(l * m) as i64, i as i64]);
    let h0 = h0.contiguous();
    // As libtorch's CPU GRU: the input projection for every step at once, then per step
    // r = σ(gh_r + gi_r), z = σ(gh_z + gi_z), n = tanh(gi_n + gh_n·r), h' = (h − n)·z + n.
    let gi = w.b_ih.addmm(&x, &w.w_ih.tr());
    let shape = |k: usize| [l as i64, m as i64, (k * h) as i64];
    let (h_in, out, rz) = (
        Tensor::empty(shape(1), opts),
        Tensor::empty(shape(1), opts),
        Tensor::empty(shape(2), opts),
    );
    let (n, ghn) = (Tensor::empty(shape(1), opts), Tensor::empty(shape(1), opts));
    let gh = Tensor::empty([m as i64, 3 * h as i64], opts);
    // A contiguous `[H, 3H]`: MKL multiplies it without repacking, unlike the `[3H, H]` view.
    let w_hh_t = w.w_hh.tr().contiguous();
    let (mh, m2h, m3h) = (m * h, 2 * m * h, 3 * m * h);
    for t in 0..l {
        // SAFETY: every tensor here is a contiguous f32 CPU tensor made above (`h0` and
        // `gi` by `contiguous` and `addmm`), and each slice is the only access to its
        // tensor while it lives; the ranges are in bounds by the shapes.
        unsafe {
            let prev = if t == 0 {
                slice(&h0)
            } else {
                &slice(&out)[(t - 1) * mh..t * mh]
            };
            let dst = &mut slice_mut(&h_in)[t * mh..(t + 1) * mh];
            for ((d, p), &k) in dst
                .chunks_exact_mut(h)
                .zip(prev.chunks_exact(h))
                .zip(&keep[t * m..(t + 1) * m])
            {
                for (d, &p) in d.iter_mut().zip(p) {
                    *d = p * k;
                }
            }
        }
        let _ = w.b_hh.addmm_out(&gh, &h_in.get(t as i64), &w_hh_t);
        // SAFETY: as above.
        unsafe {
            let gi_t = &slice(&gi)[t * m3h..(t + 1) * m3h];
            let rz_t = &mut slice_mut(&rz)[t * m2h..(t + 1) * m2h];
            let ghn_t = &mut slice_mut(&ghn)[t * mh..(t + 1) * mh];
            for (((gi, gh), rz), ghn) in gi_t
                .chunks_exact(3 * h)
                .zip(slice(&gh).chunks_exact(3 * h))
                .zip(rz_t.chunks_exact_mut(2 * h))
                .zip(ghn_t.chunks_exact_mut(h))
            {
                for ((o, &a), &b) in rz.iter_mut().zip(&gh[..2 * h]).zip(&gi[..2 * h]) {
                    *o = a + b;
                }
                ghn.copy_from_slice(&gh[2 * h..]);
            }
        }
        let _ = rz.get(t as i64).sigmoid_();
        // SAFETY: as above.
        unsafe {
            let gi_t = &slice(&gi)[t * m3h..(t + 1) * m3h];
            let rz_t = &slice(&rz)[t * m2h..(t + 1) * m2h];
            let ghn_t = &slice(&ghn)[t * mh..(t + 1) * mh];
            let n_t = &mut slice_mut(&n)[t * mh..(t + 1) * mh];
            for (((n, gi), rz), ghn) in n_t
                .chunks_exact_mut(h)
                .zip(gi_t.chunks_exact(3 * h))
                .zip(rz_t.chunks_exact(2 * h))
                .zip(ghn_t.chunks_exact(h))
            {
                for (((n, &a), &g), &r) in n.iter_mut().zip(&gi[2 * h..]).zip(ghn).zip(&rz[..h]) {
                    *n = a + g * r;
                }
            }
        }
        let _ = n.get(t as i64).tanh_();
        // SAFETY: as above.
        unsafe {
            let rz_t = &slice(&rz)[t * m2h..(t + 1) * m2h];
            let n_t = &slice(&n)[t * mh..(t + 1) * mh];
            let h_t = &slice(&h_in)[t * mh..(t + 1) * mh];
            let out_t = &mut slice_mut(&out)[t * mh..(t + 1) * mh];
            for (((o, rz), n), hp) in out_t
                .chunks_exact_mut(h)
                .zip(rz_t.chunks_exact(2 * h))
                .zip(n_t.chunks_exact(h))
                .zip(h_t.chunks_exact(h))
            {
                for (((o, &z), &n), &hp) in o.iter_mut().zip(&rz[h..]).zip(n).zip(hp) {
                    *o = (hp - n) * z + n;
                }
            }
        }
    }
    let state = out.get(l as i64 - 1).unsqueeze(0);
    let out = out.set_requires_grad(true);
    bp.tapes.push(Tape {
        input: input.shallow_clone(),
        x,
        keep,
        h_in,
        out: out.shallow_clone(),
        rz,
        n,
        ghn,
        weights: w.share(),
        sizes: (l, m, i, h),
    });
    (out, state)
}

impl Tape {
    /// After the loss's backward: a scalar whose own backward delivers the GRU's input and
    /// weight gradients (`None` if no gradient reached the output).
    fn surrogate(self) -> Option<Tensor> {
        let d_out = self.out.grad();
        if !d_out.defined() {
            return None;
        }
        let (l, m, i, h) = self.sizes;
        let w = &self.weights;
        let grads = {
            let _guard = tch::no_grad_guard();
            let d_out = d_out.contiguous();
            let opts = (Kind::Float, Device::Cpu);
            let rows = (l * m) as i64;
            let (d_gi, d_gh) = (
                Tensor::empty([rows, 3 * h as i64], opts),
                Tensor::empty([rows, 3 * h as i64], opts),
            );
            let d_h = Tensor::zeros([m as i64, h as i64], opts);
            let d_direct = Tensor::empty([m as i64, h as i64], opts);
            let (mh, m2h, m3h) = (m * h, 2 * m * h, 3 * m * h);
            for t in (0..l).rev() {
                // SAFETY: contiguous f32 CPU tensors made here or in `forward`, one slice
                // per tensor at a time, ranges in bounds by the shapes.
                unsafe {
                    let d_h_s = slice(&d_h);
                    let d_out_t = &slice(&d_out)[t * mh..(t + 1) * mh];
                    let rz_t = &slice(&self.rz)[t * m2h..(t + 1) * m2h];
                    let n_t = &slice(&self.n)[t * mh..(t + 1) * mh];
                    let ghn_t = &slice(&self.ghn)[t * mh..(t + 1) * mh];
                    let h_t = &slice(&self.h_in)[t * mh..(t + 1) * mh];
                    let d_gi_t = &mut slice_mut(&d_gi)[t * m3h..(t + 1) * m3h];
                    let d_gh_t = &mut slice_mut(&d_gh)[t * m3h..(t + 1) * m3h];
                    let d_direct = slice_mut(&d_direct);
                    for row in 0..m {
                        let rows = row * h..(row + 1) * h;
                        let (r, z) = rz_t[2 * row * h..2 * (row + 1) * h].split_at(h);
                        let (gi_r, gi) = d_gi_t[3 * row * h..3 * (row + 1) * h].split_at_mut(h);
                        let (gi_z, gi_n) = gi.split_at_mut(h);
                        let (gh_r, gh) = d_gh_t[3 * row * h..3 * (row + 1) * h].split_at_mut(h);
                        let (gh_z, gh_n) = gh.split_at_mut(h);
                        gate_grads(
                            GateInputs {
                                d_next: &d_h_s[rows.clone()],
                                d_out: &d_out_t[rows.clone()],
                                r,
                                z,
                                n: &n_t[rows.clone()],
                                h_prev: &h_t[rows.clone()],
                                ghn: &ghn_t[rows.clone()],
                            },
                            [gi_r, gi_z, gi_n, gh_r, gh_z, gh_n, &mut d_direct[rows]],
                        );
                    }
                }
                // The gradient of the state entering step t, then of the one before the
                // reset mask: that is the previous step's output.
                let _ =
                    d_direct.addmm_out(&d_h, &d_gh.narrow(0, (t * m) as i64, m as i64), &w.w_hh);
                // SAFETY: as above.
                unsafe {
                    let d_h_s = slice_mut(&d_h);
                    for (d, &k) in d_h_s
                        .chunks_exact_mut(h)
                        .zip(&self.keep[t * m..(t + 1) * m])
                    {
                        for d in d {
                            *d *= k;
                        }
                    }
                }
            }
            let h_in = self.h_in.view([rows, h as i64]);
            [
                d_gi.mm(&w.w_ih).view([l as i64, m as i64, i as i64]),
                d_gi.tr().mm(&self.x),
                d_gh.tr().mm(&h_in),
                d_gi.sum_dim_intlist(0, false, Kind::Float),
                d_gh.sum_dim_intlist(0, false, Kind::Float),
            ]
        };
        // d/dθ Σ θ·g = g exactly, so this scalar's backward adds each gradient unchanged.
        let [d_x, d_w_ih, d_w_hh, d_b_ih, d_b_hh] = grads;
        Some(
            (&self.input * d_x).sum(Kind::Float)
                + (&w.w_ih * d_w_ih).sum(Kind::Float)
                + (&w.w_hh * d_w_hh).sum(Kind::Float)
                + (&w.b_ih * d_b_ih).sum(Kind::Float)
                + (&w.b_hh * d_b_hh).sum(Kind::Float),
        )
    }
}

/// One row of a step's saved gates and incoming gradients, each `H` long.
struct GateInputs<'a> {
    /// Gradient reaching the step's output from the next step.
    d_next: &'a [f32],
    /// Gradient reaching the step's output from the loss.
    d_out: &'a [f32],
    r: &'a [f32],
    z: &'a [f32],
    n: &'a [f32],
    /// The state entering the step, after the reset.
    h_prev: &'a [f32],
    /// `W_hn h + b_hn`.
    ghn: &'a [f32],
}

/// The gate derivatives of one row of one step, written to `[d gi_r, d gi_z, d gi_n,
/// d gh_r, d gh_z, d gh_n, d h_prev (direct part)]`. Its own function, with every slice cut
/// to one length, so that the compiler knows they are disjoint and of equal length and
/// vectorizes the loop; each element's operations are the same either way.
fn gate_grads(x: GateInputs, out: [&mut [f32]; 7]) {
    let h = x.d_out.len();
    let [gi_r, gi_z, gi_n, gh_r, gh_z, gh_n, d_dir] = out.map(|o| &mut o[..h]);
    let (d_next, d_o, r, z) = (&x.d_next[..h], &x.d_out[..h], &x.r[..h], &x.z[..h]);
    let (n, hp, ghn) = (&x.n[..h], &x.h_prev[..h], &x.ghn[..h]);
    for j in 0..h {
        let g = d_next[j] + d_o[j];
        let (r, z, n) = (r[j], z[j], n[j]);
        let d_an = g * (1.0 - z) * (1.0 - n * n);
        let d_ar = d_an * ghn[j] * (r * (1.0 - r));
        let d_az = g * (hp[j] - n) * (z * (1.0 - z));
        gi_r[j] = d_ar;
        gi_z[j] = d_az;
        gi_n[j] = d_an;
        gh_r[j] = d_ar;
        gh_z[j] = d_az;
        gh_n[j] = d_an * r;
        d_dir[j] = g * z;
    }
}

/// The GRU tapes of a forward pass for the update: call [`Backprop::backward`] on the loss
/// instead of `loss.backward()`. With no tapes (an MLP, or a GPU) it is just that.
#[derive(Default)]
pub struct Backprop {
    tapes: Vec<Tape>,
}

impl Backprop {
    /// The loss's backward, then each GRU's and the network below it.
    pub fn backward(self, loss: &Tensor) {
        loss.backward();
        let rest = self
            .tapes
            .into_iter()
            .filter_map(Tape::surrogate)
            .reduce(|a, b| a + b);
        if let Some(s) = rest {
            s.backward();
        }
    }
}
