//! Adam on tensors, written here because tch exposes no optimizer state; the moments are
//! plain tensors that checkpoints save and restore exactly.
use std::sync::Mutex;

use tch::Tensor;

use crate::crew::{HelperPanicked, Offer};
use crate::slices::{slice, slice_mut};

/// Adam (Kingma & Ba) with bias correction and no weight decay.
pub struct Adam {
    params: Vec<(String, Tensor)>,
    /// First moments, one per parameter.
    pub m: Vec<Tensor>,
    /// Second moments, one per parameter.
    pub v: Vec<Tensor>,
    /// Optimizer steps taken (for bias correction).
    pub t: i64,
    beta1: f64,
    beta2: f64,
    eps: f64,
}

impl Adam {
    /// Adam over `params` (name-sorted, so that moment order is stable across runs).
    pub fn new(params: Vec<(String, Tensor)>) -> Self {
        let m = params.iter().map(|(_, p)| p.zeros_like()).collect();
        let v = params.iter().map(|(_, p)| p.zeros_like()).collect();
        Self {
            params,
            m,
            v,
            t: 0,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
        }
    }

    /// Parameter names, in moment order.
    pub fn names(&self) -> Vec<String> {
        self.params.iter().map(|(n, _)| n.clone()).collect()
    }

    /// Clears every gradient.
    pub fn zero_grad(&mut self) {
        zero_grads(&mut self.params);
    }

    /// Leaves every parameter without a gradient, as libtorch's own optimizers do: the next
    /// backward then hands each parameter its gradient instead of adding it into zeros, a
    /// fill and an add pass fewer per parameter. [`Adam::step_with`] steps a parameter that got
    /// no gradient as with a zero one, so the result is the same to the bit as after
    /// [`Adam::zero_grad`].
    pub fn clear_grads(&mut self) -> Result<(), tch::TchError> {
        // tch has no call that undefines a gradient; an optimizer's zero_grad does it.
        let mut optimizer = tch::COptimizer::sgd(0.0, 0.0, 0.0, 0.0, false)?;
        for (_, p) in &self.params {
            optimizer.add_parameters(p, 0)?;
        }
        optimizer.zero_grad()
    }

    /// The global L2 norm of the gradients, with the parameters `part` summed on whichever
    /// thread takes them from `helper` (the same to the bit). The squares are f32 and their
    /// sums f64, so it is non-finite when some gradient is (or is beyond 1.8e19, where its
    /// square overflows): the caller then skips the update. This doubles as the NaN check,
    /// with no separate pass.
    pub fn grad_norm_with(
        &self,
        helper: Option<(&Offer, &[usize])>,
    ) -> Result<f64, HelperPanicked> {
        let _guard = tch::no_grad_guard();
        let sums = self.split(helper, |idx| self.grad_square_sums(idx))?;
        // Summed in parameter order, whichever thread computed each term.
        Ok(sums.into_iter().flatten().sum::<f64>().sqrt())
    }

    /// Σ g² of the parameters in `part` as their gradients are now, for
    /// [`Adam::grad_norm_given`]: a thread whose gradients are final takes them while others
    /// still work on theirs.
    pub fn square_sums(&self, part: &[usize]) -> SquareSums {
        SquareSums(self.grad_square_sums(part))
    }

    /// [`Adam::grad_norm_with`] with the sums of `done` already taken (their gradients must
    /// not have changed since) and the others taken here: the same value to the bit.
    pub fn grad_norm_given(&self, done: SquareSums) -> f64 {
        let own: Vec<usize> = (0..self.params.len())
            .filter(|i| done.0.iter().all(|(j, _)| j != i))
            .collect();
        let mut sums = self.grad_square_sums(&own);
        sums.extend(done.0);
        sums.sort_by_key(|(i, _)| *i);
        sums.into_iter().filter_map(|(_, s)| s).sum::<f64>().sqrt()
    }

    /// Runs `f` on all parameter indices, or on all but `part` here and on `part` on the
    /// helper's thread, and returns the results in index order.
    fn split<R: Send>(
        &self,
        helper: Option<(&Offer, &[usize])>,
        f: impl Fn(&[usize]) -> Vec<(usize, R)>,
    ) -> Result<Vec<R>, HelperPanicked> {
        let n = self.params.len();
        let mut parts = match helper {
            None => f(&(0..n).collect::<Vec<_>>()),
            Some((offer, part)) => {
                let own: Vec<usize> = (0..n).filter(|i| !part.contains(i)).collect();
                let theirs = Mutex::new(Vec::new());
                let shared = SharedSteps(&f);
                let job = || {
                    let r = shared.run(part);
                    *theirs.lock().unwrap_or_else(|e| e.into_inner()) = r;
                };
                let mut mine = offer.split(|| f(&own), &job)?;
                mine.extend(theirs.into_inner().unwrap_or_else(|e| e.into_inner()));
                mine
            }
        };
        parts.sort_by_key(|(i, _)| *i);
        Ok(parts.into_iter().map(|(_, r)| r).collect())
    }

    /// Σ g² in f64 of each parameter in `idx` that has a gradient.
    fn grad_square_sums(&self, idx: &[usize]) -> Vec<(usize, Option<f64>)> {
        // Grad mode is per thread: these may run on the helper's.
        let _guard = tch::no_grad_guard();
        idx.iter()
            .map(|&i| {
                let g = self.params[i].1.grad();
                let s = g.defined().then(|| square_sum(&g));
                (i, s)
            })
            .collect()
    }

    /// Copies of the parameters and moments, for [`Adam::restore`].
    pub fn snapshot(&self) -> Vec<Tensor> {
        let _guard = tch::no_grad_guard();
        self.params
            .iter()
            .map(|(_, p)| p)
            .chain(&self.m)
            .chain(&self.v)
            .map(|t| t.copy())
            .collect()
    }

    /// Puts back parameters and moments saved by [`Adam::snapshot`], and the step count.
    pub fn restore(&mut self, saved: &[Tensor], t: i64) {
        let _guard = tch::no_grad_guard();
        let live = self
            .params
            .iter_mut()
            .map(|(_, p)| p)
            .chain(&mut self.m)
            .chain(&mut self.v);
        for (dst, src) in live.zip(saved) {
            dst.copy_(src);
        }
        self.t = t;
    }

    /// True when every parameter is finite.
    pub fn params_finite(&self) -> bool {
        let _guard = tch::no_grad_guard();
        self.params
            .iter()
            .all(|(_, p)| p.isfinite().all().int64_value(&[]) != 0)
    }

    /// Every gradient, flattened in parameter order into one f64 buffer, for an allreduce.
    pub fn flat_grads(&self) -> Vec<f64> {
        flat_grads(&self.params)
    }

    /// Writes `flat` (as from [`Adam::flat_grads`]) back into the gradients.
    pub fn set_flat_grads(&mut self, flat: &[f64]) {
        set_flat_grads(&mut self.params, flat);
    }

    /// Every parameter, flattened in order into one f32 buffer.
    pub fn flat_params(&self) -> Vec<f32> {
        flat_params(&self.params)
    }

    /// Overwrites every parameter from `flat` (as from [`Adam::flat_params`]).
    pub fn set_flat_params(&mut self, flat: &[f32]) {
        set_flat_params(&mut self.params, flat);
    }

    /// Number of scalar parameters.
    pub fn numel(&self) -> usize {
        numel(&self.params)
    }

    /// One Adam step with learning rate `lr` on the gradients times `grad_scale` (1 for
    /// none; see [`clip_scale`]), with the parameters `part` stepped on whichever thread
    /// takes them from `helper`; the result is the same to the bit. The gradients are read,
    /// not scaled in place: the scaling is the f32 product a scaling in place would store.
    pub fn step_with(
        &mut self,
        lr: f64,
        grad_scale: f64,
        helper: Option<(&Offer, &[usize])>,
    ) -> Result<(), HelperPanicked> {
        let _guard = tch::no_grad_guard();
        self.t += 1;
        let bc1 = 1.0 - self.beta1.powi(self.t as i32);
        let bc2 = 1.0 - self.beta2.powi(self.t as i32);
        let coefs = StepCoefs {
            beta1: self.beta1,
            beta2: self.beta2,
            eps: self.eps,
            lr,
            bc1,
            bc2,
            grad_scale,
        };
        self.split(helper, |idx| self.step_params(idx, &coefs))?;
        Ok(())
    }

    /// The Adam update of the parameters in `idx`.
    fn step_params(&self, idx: &[usize], coefs: &StepCoefs) -> Vec<(usize, ())> {
        let _guard = tch::no_grad_guard();
        for &i in idx {
            // Shallow clones share storage with the parameter and its moments, so the
            // updates below write into them.
            let mut p = self.params[i].1.shallow_clone();
            let mut g = p.grad();
            if !g.defined() {
                // No gradient reached it: Adam's step with a zero one still moves it by its
                // momentum (and does nothing while its moments are zero).
                g = p.zeros_like();
            }
            let (mut m, mut v) = (self.m[i].shallow_clone(), self.v[i].shallow_clone());
            if !fused_step(&mut p, &g, &mut m, &mut v, coefs) {
                tensor_step(&mut p, &g, &mut m, &mut v, coefs);
            }
        }
        Vec::new()
    }

    /// Indices of the parameters whose names satisfy `pred`.
    pub fn indices(&self, pred: impl Fn(&str) -> bool) -> Vec<usize> {
        (0..self.params.len())
            .filter(|&i| pred(&self.params[i].0))
            .collect()
    }
}

/// `g.square().sum(Kind::Double)`: one pass of [`torch_square_sum`] for a contiguous f32
/// CPU tensor, libtorch's ops for any other.
fn square_sum(g: &Tensor) -> f64 {
    if g.device() == tch::Device::Cpu && g.kind() == tch::Kind::Float && g.is_contiguous() {
        if g.numel() == 0 {
            return 0.0;
        }
        // SAFETY: a contiguous f32 CPU tensor, only read here; its gradient is final.
        return torch_square_sum(unsafe { slice(g) });
    }
    g.square().sum(tch::Kind::Double).double_value(&[])
}

/// Σ x² as libtorch's `x.square().sum(Kind::Double)` computes it on one CPU thread, to the
/// bit, in one pass and with no temporaries (libtorch makes three passes and two tensors).
/// Each square is rounded to f32 and widened; then comes ATen's `cascade_sum` over doubles
/// as dispatched here (AVX2's 4-lane vectors): rows of 16 values added lane-wise into a first
/// level of accumulators, carried into the next level every 2^p rows (`p = max(4,
/// ⌈log₂ rows⌉ / 4)`), the levels added together, the leftover vectors added to the first
/// vector and the other three to it, then the scalar tail and the four lanes added in order.
/// Tested against libtorch over many lengths.
fn torch_square_sum(x: &[f32]) -> f64 {
    const LEVELS: usize = 4;
    let sq = |v: f32| (v * v) as f64;
    let n = x.len();
    if n < 4 {
        // Shorter than one vector: a running sum (the zero partial sums it adds change nothing).
        return x.iter().fold(0.0, |acc, &v| acc + sq(v));
    }
    let vectors = n / 4;
    let rows = vectors / 4;
    let ceil_log2 = if rows <= 2 {
        1
    } else {
        usize::BITS - (rows - 1).leading_zeros()
    } as usize;
    let power = (ceil_log2 / LEVELS).max(4);
    let (step, mask) = (1usize << power, (1usize << power) - 1);
    let mut acc = [[0f64; 16]; LEVELS];
    let add_row = |level0: &mut [f64; 16], r: usize| {
        for (a, &v) in level0.iter_mut().zip(&x[16 * r..16 * r + 16]) {
            *a += sq(v);
        }
    };
    let mut r = 0;
    while r + step <= rows {
        for _ in 0..step {
            add_row(&mut acc[0], r);
            r += 1;
        }
        for j in 1..LEVELS {
            let (lower, upper) = acc.split_at_mut(j);
            for (u, l) in upper[0].iter_mut().zip(lower[j - 1].iter_mut()) {
                *u += *l;
                *l = 0.0;
            }
            if r & (mask << (j * power)) != 0 {
                break;
            }
        }
    }
    while r < rows {
        add_row(&mut acc[0], r);
        r += 1;
    }
    let mut first = acc[0];
    for level in &acc[1..] {
        for (f, &a) in first.iter_mut().zip(level) {
            *f += a;
        }
    }
    // `first` holds four 4-lane vectors; the leftover vectors go into the first of them.
    let mut lanes = [first[0], first[1], first[2], first[3]];
    for v in rows * 4..vectors {
        for (l, &e) in lanes.iter_mut().zip(&x[4 * v..4 * v + 4]) {
            *l += sq(e);
        }
    }
    for k in 1..4 {
        for (l, &e) in lanes.iter_mut().zip(&first[4 * k..4 * k + 4]) {
            *l += e;
        }
    }
    let tail = x[vectors * 4..].iter().fold(0.0, |acc, &v| acc + sq(v));
    lanes.iter().fold(tail, |acc, &l| acc + l)
}

/// Per-parameter Σ g², taken by [`Adam::square_sums`].
pub struct SquareSums(Vec<(usize, Option<f64>)>);

/// The factor that brings gradients of global norm `norm` down to `max_norm`, or 1 when
/// they are within it.
pub fn clip_scale(norm: f64, max_norm: f64) -> f64 {
    if norm > max_norm {
        max_norm / (norm + 1e-6)
    } else {
        1.0
    }
}

/// The scalars of one Adam step, as the f64 values that tensor ops take.
struct StepCoefs {
    beta1: f64,
    beta2: f64,
    eps: f64,
    lr: f64,
    bc1: f64,
    bc2: f64,
    /// The factor the gradients are multiplied by first (1 for none).
    grad_scale: f64,
}

/// The Adam step as libtorch tensor ops, one pass over memory per op.
fn tensor_step(p: &mut Tensor, g: &Tensor, m: &mut Tensor, v: &mut Tensor, c: &StepCoefs) {
    let scaled;
    let g = if c.grad_scale == 1.0 {
        g
    } else {
        scaled = g * c.grad_scale;
        &scaled
    };
    *m *= c.beta1;
    *m += g * (1.0 - c.beta1);
    *v *= c.beta2;
    *v += g.square() * (1.0 - c.beta2);
    let denom = (&*v / c.bc2).sqrt() + c.eps;
    let update = (&*m / c.bc1) / denom * c.lr;
    *p -= update;
}

/// [`tensor_step`] in two passes over the buffers around one libtorch op, for contiguous
/// f32 tensors on the CPU; returns false (touching nothing) for any other. Each operation
/// is the f32 one that libtorch's kernel performs, in the same order and with its scalars
/// rounded to f32 as libtorch rounds them. The square root stays libtorch's: its kernel is
/// not the correctly rounded one (it differs from `f32::sqrt` in about 0.7% of values).
/// So the result is the same to the bit (tested against [`tensor_step`]). Three passes
/// over memory replace ten, and two temporaries the tensor ops' nine.
fn fused_step(p: &mut Tensor, g: &Tensor, m: &mut Tensor, v: &mut Tensor, c: &StepCoefs) -> bool {
    let n = p.numel();
    let plain = |t: &Tensor| {
        t.device() == tch::Device::Cpu
            && t.kind() == tch::Kind::Float
            && t.is_contiguous()
            && t.numel() == n
    };
    if ![&*p, g, &*m, &*v].into_iter().all(plain) {
        return false;
    }
    if n == 0 {
        // An empty tensor's data pointer may be null, which no slice may hold.
        return true;
    }
    let f = |x: f64| x as f32;
    let (b1, one_b1) = (f(c.beta1), f(1.0 - c.beta1));
    let (b2, one_b2) = (f(c.beta2), f(1.0 - c.beta2));
    let (bc1, bc2, eps, lr) = (f(c.bc1), f(c.bc2), f(c.eps), f(c.lr));
    // Times 1 is exact, so an unscaled step needs no branch.
    let scale = f(c.grad_scale);
    let scaled_v = Tensor::empty([n as i64], (tch::Kind::Float, tch::Device::Cpu));
    // SAFETY (both blocks): every tensor here is a contiguous f32 CPU tensor of `n`
    // elements with its own storage (a parameter, its gradient, its two moments and two
    // fresh temporaries), and nothing else reads or writes them during the step: the
    // helper of `Adam::split` works on other parameters.
    unsafe {
        let (g, m, v, q) = (slice(g), slice_mut(m), slice_mut(v), slice_mut(&scaled_v));
        for (((&g, m), v), q) in g.iter().zip(m).zip(v).zip(q) {
            let g = g * scale;
            *m = *m * b1 + g * one_b1;
            *v = *v * b2 + (g * g) * one_b2;
            *q = *v / bc2;
        }
    }
    let root = scaled_v.sqrt();
    unsafe {
        let (p, m, root) = (slice_mut(p), slice(m), slice(&root));
        for ((p, &m), &r) in p.iter_mut().zip(m).zip(root) {
            *p -= m / bc1 / (r + eps) * lr;
        }
    }
    true
}

/// A step function shared with the helper thread of [`Adam::split`].
struct SharedSteps<'a, F>(&'a F);

// SAFETY: `Adam::split` hands the helper a set of parameter indices disjoint from its own,
// and every step function touches only the tensors (parameter, gradient, moments) of the
// indices it is given. libtorch allows concurrent operations on distinct tensors.
unsafe impl<F> Sync for SharedSteps<'_, F> {}

impl<F> SharedSteps<'_, F> {
    fn run<R>(&self, idx: &[usize]) -> Vec<(usize, R)>
    where
        F: Fn(&[usize]) -> Vec<(usize, R)>,
    {
        (self.0)(idx)
    }
}

/// Appends `t`'s elements, converted to `T`, to `out`.
fn append_flat<T: tch::kind::Element + Default + Clone>(t: &Tensor, out: &mut Vec<T>) {
    let n = t.numel();
    let start = out.len();
    out.resize(start + n, T::default());
    t.to_device(tch::Device::Cpu)
        .to_kind(T::KIND)
        .contiguous()
        .view([-1])
        .copy_data(&mut out[start..], n);
}

/// Number of scalar parameters.
pub fn numel(params: &[(String, Tensor)]) -> usize {
    params.iter().map(|(_, p)| p.numel()).sum()
}

/// Clears every gradient.
pub fn zero_grads(params: &mut [(String, Tensor)]) {
    for (_, p) in params.iter_mut() {
        p.zero_grad();
    }
}

/// Every gradient, flattened in parameter order into one f64 buffer (zeros where a
/// parameter has no gradient yet), for an allreduce.
pub fn flat_grads(params: &[(String, Tensor)]) -> Vec<f64> {
    let _guard = tch::no_grad_guard();
    let mut out = Vec::with_capacity(numel(params));
    for (_, p) in params {
        let g = p.grad();
        if g.defined() {
            append_flat(&g, &mut out);
        } else {
            out.resize(out.len() + p.numel(), 0.0);
        }
    }
    out
}

/// Writes `flat` (as from [`flat_grads`]) back into the gradients. A parameter
/// without a gradient yet gets one.
pub fn set_flat_grads(params: &mut [(String, Tensor)], flat: &[f64]) {
    let mut off = 0;
    for (_, p) in params.iter_mut() {
        let n = p.numel();
        let src = Tensor::from_slice(&flat[off..off + n])
            .to_device(p.device())
            .to_kind(p.kind())
            .view(p.size().as_slice());
        off += n;
        let mut g = p.grad();
        if !g.defined() {
            // Autograd defines a gradient only through a backward pass.
            (p.sum(p.kind()) * 0.0).backward();
            g = p.grad();
        }
        let _guard = tch::no_grad_guard();
        g.copy_(&src);
    }
}

/// Every parameter, flattened in order into one f32 buffer.
pub fn flat_params(params: &[(String, Tensor)]) -> Vec<f32> {
    let _guard = tch::no_grad_guard();
    let mut out = Vec::with_capacity(numel(params));
    for (_, p) in params {
        append_flat(p, &mut out);
    }
    out
}

/// Overwrites every parameter from `flat` (as from [`flat_params`]).
pub fn set_flat_params(params: &mut [(String, Tensor)], flat: &[f32]) {
    let _guard = tch::no_grad_guard();
    let mut off = 0;
    for (_, p) in params.iter_mut() {
        let n = p.numel();
        let src = Tensor::from_slice(&flat[off..off + n])
            .to_device(p.device())
            .view(p.size().as_slice());
        off += n;
        p.copy_(&src);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fused_step_equals_the_tensor_ops_to_the_bit() {
        let _guard = tch::no_grad_guard();
        let opts = (tch::Kind::Float, tch::Device::Cpu);
        // Moments [m, v] as after some earlier steps (v is never negative). Enough values
        // that a kernel which rounds differently in a few per thousand is caught.
        let n = 100_003;
        let m = Tensor::randn([n], opts);
        let v = Tensor::randn([n], opts).abs() * 0.01;
        let mut fused = [m.copy(), v.copy()];
        let mut tensor = [m, v];
        for t in 1..=20 {
            let g = Tensor::randn([n], opts) * (t as f64).sqrt();
            let bc = |b: f64| 1.0 - b.powi(t);
            let c = StepCoefs {
                beta1: 0.9,
                beta2: 0.999,
                eps: 1e-8,
                lr: 3e-4 * t as f64,
                bc1: bc(0.9),
                bc2: bc(0.999),
                // Clipped on some steps, as by a norm of 2.7·t against a bound of 1.
                grad_scale: if t % 3 == 0 {
                    1.0
                } else {
                    clip_scale(2.7 * t as f64, 1.0)
                },
            };
            // From zero, the new parameter is minus the update, every bit of it.
            let mut p = if t % 2 == 0 {
                Tensor::zeros([n], opts)
            } else {
                Tensor::randn([n], opts)
            };
            let mut q = p.copy();
            let [m, v] = &mut fused;
            assert!(fused_step(&mut p, &g, m, v, &c));
            // The tensor side scales the gradient in place first, as clipping used to.
            let mut scaled = g.copy();
            scaled *= c.grad_scale;
            let unscaled = StepCoefs {
                grad_scale: 1.0,
                ..c
            };
            let [m, v] = &mut tensor;
            tensor_step(&mut q, &scaled, m, v, &unscaled);
            for (x, y) in [(&p, &q), (&fused[0], &tensor[0]), (&fused[1], &tensor[1])] {
                assert!(
                    x.equal(y),
                    "step {t}: the fused step differs from the tensor ops"
                );
            }
        }
    }

    #[test]
    fn the_one_pass_square_sum_is_libtorchs_to_the_bit() {
        let _guard = tch::no_grad_guard();
        tch::set_num_threads(1);
        let opts = (tch::Kind::Float, tch::Device::Cpu);
        let mut lengths: Vec<i64> = (0..70).collect();
        // Around every carry of the cascade (16-value rows, carries every 16 rows and at
        // powers of 16 of them) and the policies' own parameter sizes.
        for base in [256i64, 4096, 65_536, 1 << 20, 2176, 32_768, 49_152, 89_088] {
            lengths.extend([
                base - 17,
                base - 1,
                base,
                base + 1,
                base + 3,
                base + 16,
                base + 19,
            ]);
        }
        for n in lengths {
            // Values over many magnitudes, so that the order of additions shows in the bits.
            let g = Tensor::randn([n], opts) * Tensor::randn([n], opts).exp() * 1e-2;
            let want = g.square().sum(tch::Kind::Double).double_value(&[]);
            let got = square_sum(&g);
            assert_eq!(
                got.to_bits(),
                want.to_bits(),
                "length {n}: {got} against {want}"
            );
        }
    }

    #[test]
    fn a_norm_from_sums_taken_early_equals_the_whole_norm_to_the_bit() {
        let opts = (tch::Kind::Float, tch::Device::Cpu);
        let params: Vec<(String, Tensor)> = [40_000i64, 17, 3000, 5]
            .iter()
            .enumerate()
            .map(|(i, &n)| {
                (
                    format!("p{i}"),
                    Tensor::randn([n], opts).set_requires_grad(true),
                )
            })
            .collect();
        // All but the last get a gradient: one without must count as none.
        let loss = params[..3]
            .iter()
            .map(|(_, p)| (p * p * 1.7).sum(tch::Kind::Float))
            .reduce(|a, b| a + b)
            .unwrap();
        loss.backward();
        let adam = Adam::new(params);
        let whole = adam.grad_norm_with(None).unwrap();
        assert!(whole > 0.0);
        for part in [vec![], vec![1], vec![0, 3], vec![0, 1, 2, 3]] {
            let given = adam.grad_norm_given(adam.square_sums(&part));
            assert_eq!(given.to_bits(), whole.to_bits(), "early sums of {part:?}");
        }
    }

    #[test]
    fn fused_step_declines_what_it_cannot_read_as_f32() {
        let _guard = tch::no_grad_guard();
        let opts = (tch::Kind::Double, tch::Device::Cpu);
        let mut t = [0; 4].map(|_| Tensor::zeros([4], opts));
        let c = StepCoefs {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            lr: 1e-3,
            bc1: 0.1,
            bc2: 0.001,
            grad_scale: 1.0,
        };
        let [p, g, m, v] = &mut t;
        assert!(!fused_step(p, g, m, v, &c));
    }
}
