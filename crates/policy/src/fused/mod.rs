//! The LSTM layer as candle ops with hand-written arithmetic: [`LstmSequence`], a whole
//! sequence with its backward through time, and [`LstmStep`], one step for generation.
//!
//! candle's autograd over per-step ops stores every step's graph and allocates a fresh
//! weight gradient per step. Here one op does the layer: the recurrence step by step
//! (each step's input projection and recurrent product accumulated into its gates while
//! they are in cache) with the activated gates and cell states saved, and backward step
//! by step for the gate gradients, then the weight gradients of all steps in one product.
//! The hidden units are split among the members of a [`team`](crate::team) (one per core):
//! each computes its units' gates and states, and the members meet once per time step. It
//! computes in the model's dtype (f32 for training, f64 for the gradient tests).
//!
//! Both ops take a layer's parameters packed as one (I + H + 2, 4H) tensor: the rows of
//! W_ih (I x 4H), of W_hh (H x 4H), then b_ih and b_hh (see `LstmLayer::packed`).

use std::ops::Range;
use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};

use crate::contiguous;
use crate::kernels::{
    dispatch_with, gemm_acc, pack_columns, pack_row_groups, pack_transposed, packed_index, sigmoid, simd, tanh, Isa,
    Lhs, Real, Simd,
};
use tvsyn_team::{self as team, Member, Shared};

mod step;
pub use step::LstmStep;

/// The sizes of one call: steps, batch, input and hidden units.
#[derive(Clone, Copy, Debug)]
struct Dims {
    t: usize,
    b: usize,
    i: usize,
    h: usize,
}

impl Dims {
    /// From the input (T, B, I) or (B, I) dims and the packed parameters (I + H + 2, 4H).
    fn new(t: usize, b: usize, i: usize, params: &Layout, what: &str) -> candle_core::Result<Self> {
        let (rows, four_h) = params.shape().dims2()?;
        let h = four_h / 4;
        if t == 0 || b == 0 {
            candle_core::bail!("{what}: {t} steps of {b} rows");
        }
        if four_h % 4 != 0 || h == 0 || rows != i + h + 2 {
            candle_core::bail!("{what}: parameters {rows} x {four_h} do not pack an LSTM layer of input {i}");
        }
        Ok(Dims { t, b, i, h })
    }
}

/// The parameters' parts: W_ih, W_hh, and the two bias rows.
fn split_params<T>(params: &[T], d: Dims) -> (&[T], &[T], &[T]) {
    let (w_ih, rest) = params.split_at(d.i * 4 * d.h);
    let (w_hh, biases) = rest.split_at(d.h * 4 * d.h);
    (w_ih, w_hh, biases)
}

/// One member's parameters, packed for its products: its units' columns of W_ih and of
/// W_hh, gate after gate (i, f, g, o: the layout of a row of `gates`), and the sum of
/// both biases.
struct MemberPanels<T> {
    /// The column tile they are packed for (the instruction set's).
    tile: usize,
    w_ih: Vec<T>,
    w_hh: Vec<T>,
    /// b_ih + b_hh for (i, f, g, o) of the member's units.
    bias: Vec<T>,
}

/// The columns of a (., 4H) matrix that hold the gates of units `u0..u0 + hh`, gate after gate.
fn gate_columns(d: Dims, u0: usize, hh: usize) -> [Range<usize>; 4] {
    std::array::from_fn(|q| q * d.h + u0..q * d.h + u0 + hh)
}

#[inline(always)]
fn member_panels<T: Real, const TILE: usize>(params: &[T], d: Dims, u0: usize, hh: usize) -> MemberPanels<T> {
    let (w_ih, w_hh, biases) = split_params(params, d);
    let (four_h, columns) = (4 * d.h, gate_columns(d, u0, hh));
    let bias = columns.iter().flat_map(|c| c.clone()).map(|j| biases[j] + biases[four_h + j]).collect();
    MemberPanels {
        tile: TILE,
        w_ih: pack_columns::<T, TILE>(w_ih, four_h, d.i, &columns),
        w_hh: pack_columns::<T, TILE>(w_hh, four_h, d.h, &columns),
        bias,
    }
}

/// Appends to `gates` the pre-activations of one member's gates for `rows` inputs x
/// (rows x I): both biases plus x W_ih, laid out per row as (i, f, g, o) of its `hh` units.
#[inline(always)]
fn project<T: Real, const TILE: usize>(
    gates: &mut Vec<T>,
    x: &[T],
    panels: &MemberPanels<T>,
    d: Dims,
    (hh, rows): (usize, usize),
) {
    let (width, start) = (4 * hh, gates.len());
    for _ in 0..rows {
        gates.extend_from_slice(&panels.bias);
    }
    gemm_acc::<T, TILE>(&mut gates[start..], width, Lhs::RowMajor(x, d.i), &panels.w_ih, rows, d.i, width);
}

/// Adds h (B x H) W_hh, restricted to the member's units, to `gates`.
#[inline(always)]
fn add_recurrent<T: Real, const TILE: usize>(gates: &mut [T], h: &[T], panels: &MemberPanels<T>, d: Dims, hh: usize) {
    gemm_acc::<T, TILE>(gates, 4 * hh, Lhs::RowMajor(h, d.h), &panels.w_hh, d.b, d.h, 4 * hh);
}

/// One row of one step: pre-activations `gates` (i, f, g, o, each of the member's units)
/// become activations, and the cell and hidden states follow. A function of its own so
/// the compiler knows the slices are disjoint and vectorises the loops.
#[inline(always)]
fn cell_forward<T: Real>(gates: &mut [T], c_prev: &[T], c_next: &mut [T], h_next: &mut [T]) {
    let hd = c_prev.len();
    let (input_forget, rest) = gates.split_at_mut(2 * hd);
    let (cand, output) = rest.split_at_mut(hd);
    // One plain loop per activation: each vectorises on its own (iterator adapters
    // would leave calls outside the SIMD-compiled function).
    for x in input_forget.iter_mut() {
        *x = sigmoid(*x);
    }
    for x in output.iter_mut() {
        *x = sigmoid(*x);
    }
    for x in cand.iter_mut() {
        *x = tanh(*x);
    }
    let (gi, gf) = input_forget.split_at(hd);
    let (c_next, h_next) = (&mut c_next[..hd], &mut h_next[..hd]);
    for j in 0..hd {
        c_next[j] = gf[j].mul_add(c_prev[j], gi[j] * cand[j]);
    }
    for j in 0..hd {
        h_next[j] = output[j] * tanh(c_next[j]);
    }
}

/// The gate gradients of one row of one step, from the gradient reaching its hidden
/// state (`dh_t` from the output plus `dh_next` from the next step) and its cell state;
/// writes them to `d_gates` (i, f, g, o, like `gates`), leaves the cell gradient for the
/// step before in `dc_next` and zeroes `dh_next`.
#[inline(always)]
fn cell_backward<T: Real>(
    gates: &[T],
    c_prev: &[T],
    c_now: &[T],
    dh_t: &[T],
    d_gates: &mut [T],
    dh_next: &mut [T],
    dc_next: &mut [T],
) {
    let hd = c_prev.len();
    let (gi, gf, gg, go) = (&gates[..hd], &gates[hd..2 * hd], &gates[2 * hd..3 * hd], &gates[3 * hd..4 * hd]);
    let (di, rest) = d_gates.split_at_mut(hd);
    let (df, rest) = rest.split_at_mut(hd);
    let (dgg, dgo) = rest.split_at_mut(hd);
    let dgo = &mut dgo[..hd];
    let (c_now, dh_t, dh_next, dc_next) = (&c_now[..hd], &dh_t[..hd], &mut dh_next[..hd], &mut dc_next[..hd]);
    for j in 0..hd {
        let (i, f, g, o) = (gi[j], gf[j], gg[j], go[j]);
        let dh = dh_t[j] + dh_next[j];
        let tc = tanh(c_now[j]);
        let dc = (dh * o).mul_add(T::ONE - tc * tc, dc_next[j]);
        di[j] = dc * g * i * (T::ONE - i);
        df[j] = dc * c_prev[j] * f * (T::ONE - f);
        dgg[j] = dc * i * (T::ONE - g * g);
        dgo[j] = dh * tc * o * (T::ONE - o);
        dc_next[j] = dc * f;
        dh_next[j] = T::ZERO;
    }
}

/// What one member keeps for the backward pass, for its units only.
struct MemberSaved<T> {
    /// Activated gates per step and row, (i, f, g, o) of its units: T x B x 4hh.
    gates: Vec<T>,
    /// Cell states, the initial one first: (T + 1) x B x hh.
    c: Vec<T>,
}

/// What the forward pass keeps for the backward pass (the inputs and parameters come back
/// to the backward as its arguments).
struct Saved<T> {
    /// Hidden states of all units, the initial one first: (T + 1) x B x H.
    h: Vec<T>,
    members: Vec<MemberSaved<T>>,
    /// The instruction set the forward ran with; the backward runs with it too.
    isa: Isa,
    /// The outputs' order, and so their gradient's.
    order: Order,
}

/// The order of a sequence op's outputs: (T, B, H) for a layer that feeds another, (B, T,
/// H) for the last, whose outputs go to the head batch by batch (the model would otherwise
/// transpose them, and candle's backward the gradient, a megabyte copied and accumulated each).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Order {
    TimeMajor,
    BatchMajor,
}

impl Order {
    /// Where row `r`'s output at step `t` starts.
    fn start(self, t: usize, r: usize, d: Dims) -> usize {
        match self {
            Order::TimeMajor => (t * d.b + r) * d.h,
            Order::BatchMajor => (r * d.t + t) * d.h,
        }
    }

    fn shape(self, d: Dims) -> Shape {
        match self {
            Order::TimeMajor => Shape::from((d.t, d.b, d.h)),
            Order::BatchMajor => Shape::from((d.b, d.t, d.h)),
        }
    }

    /// The outputs in this order from the hidden states after the initial one (T x B x H).
    fn outputs<T: Copy>(self, states: &[T], d: Dims) -> Vec<T> {
        match self {
            Order::TimeMajor => states.to_vec(),
            Order::BatchMajor => {
                let mut out = Vec::with_capacity(states.len());
                for r in 0..d.b {
                    for t in 0..d.t {
                        out.extend_from_slice(&states[Order::TimeMajor.start(t, r, d)..][..d.h]);
                    }
                }
                out
            }
        }
    }
}

enum SavedAny {
    F32(Saved<f32>),
    F64(Saved<f64>),
}

/// Forward through time; returns the hidden states (T x B x H, or B x T x H) and what
/// backward needs.
fn forward<T: Real>(
    x: &[T],
    params: &[T],
    init: &[T],
    d: Dims,
    members: usize,
    isa: Isa,
    order: Order,
) -> (Vec<T>, Saved<T>) {
    let bh = d.b * d.h;
    let mut h = vec![T::ZERO; (d.t + 1) * bh];
    h[..bh].copy_from_slice(&init[..bh]);
    let shared_h = Shared::new(&mut h);
    let parts = team::run(members, |m| dispatch_with(isa, ForwardMember { m, x, params, init, h: &shared_h, d }));
    (order.outputs(&h[bh..], d), Saved { h, members: parts, isa, order })
}

/// One member's forward pass over its units.
struct ForwardMember<'a, T> {
    m: &'a Member<'a>,
    x: &'a [T],
    params: &'a [T],
    init: &'a [T],
    h: &'a Shared<'a, T>,
    d: Dims,
}

impl<T: Real> Simd for ForwardMember<'_, T> {
    type Output = MemberSaved<T>;

    #[inline(always)]
    fn run<const TILE: usize>(self) -> MemberSaved<T> {
        let ForwardMember { m, x, params, init, h, d } = self;
        let units = m.share(d.h);
        let (u0, hh, bh) = (units.start, units.len(), d.b * d.h);
        let width = 4 * hh;
        let panels = member_panels::<T, TILE>(params, d, u0, hh);
        let mut gates = Vec::with_capacity(d.t * d.b * width);
        let mut c = vec![T::ZERO; (d.t + 1) * d.b * hh];
        for r in 0..d.b {
            c[r * hh..(r + 1) * hh].copy_from_slice(&init[bh + r * d.h + u0..][..hh]);
        }
        for t in 0..d.t {
            // Each step projects its own inputs: done for all steps at once before the
            // loop, the projection was one more pass over the megabytes of gates.
            project::<T, TILE>(&mut gates, &x[t * d.b * d.i..(t + 1) * d.b * d.i], &panels, d, (hh, d.b));
            let g = &mut gates[t * d.b * width..(t + 1) * d.b * width];
            // SAFETY: h[t] was written before the last barrier and is not written again.
            add_recurrent::<T, TILE>(g, unsafe { h.part(t * bh..(t + 1) * bh) }, &panels, d, hh);
            let (c_prev, c_next) = c[t * d.b * hh..(t + 2) * d.b * hh].split_at_mut(d.b * hh);
            for r in 0..d.b {
                let start = (t + 1) * bh + r * d.h + u0;
                // SAFETY: this member's units of h[t + 1]: nobody else writes them, and the
                // others read them only after the barrier below.
                let h_next = unsafe { h.part_mut(start..start + hh) };
                let rows = r * hh..(r + 1) * hh;
                cell_forward(&mut g[r * width..(r + 1) * width], &c_prev[rows.clone()], &mut c_next[rows], h_next);
            }
            m.wait();
        }
        MemberSaved { gates, c }
    }
}

/// The gradients (dx or nothing, d_params, d_init) for the gradient `dh_out` of the outputs,
/// the forward pass having run on inputs `x` with `params`.
fn backward<T: Real>(
    saved: &Saved<T>,
    x: &[T],
    params: &[T],
    dh_out: &[T],
    d: Dims,
    input_grad: bool,
) -> (Option<Vec<T>>, Vec<T>, Vec<T>) {
    let (tb, four_h) = (d.t * d.b, 4 * d.h);
    let mut d_gates = vec![T::ZERO; tb * four_h];
    let mut d_params = vec![T::ZERO; (d.i + d.h + 2) * four_h];
    let mut d_init = vec![T::ZERO; 2 * d.b * d.h];
    let mut dx = vec![T::ZERO; if input_grad { tb * d.i } else { 0 }];
    let shared = Grads {
        d_gates: Shared::new(&mut d_gates),
        d_params: Shared::new(&mut d_params),
        d_init: Shared::new(&mut d_init),
        dx: input_grad.then(|| Shared::new(&mut dx)),
    };
    team::run(saved.members.len(), |m| {
        dispatch_with(saved.isa, BackwardMember { m, saved, x, params, dh_out, out: &shared, d })
    });
    (input_grad.then_some(dx), d_params, d_init)
}

/// The backward pass's buffers, shared by the members.
struct Grads<'a, T> {
    /// All steps' gate gradients, T x B x 4H in (i, f, g, o) order.
    d_gates: Shared<'a, T>,
    d_params: Shared<'a, T>,
    d_init: Shared<'a, T>,
    dx: Option<Shared<'a, T>>,
}

/// One member's backward pass over its units, then its share of the weight gradients.
struct BackwardMember<'a, T> {
    m: &'a Member<'a>,
    saved: &'a Saved<T>,
    x: &'a [T],
    params: &'a [T],
    dh_out: &'a [T],
    out: &'a Grads<'a, T>,
    d: Dims,
}

impl<T: Real> Simd for BackwardMember<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<const TILE: usize>(self) {
        let BackwardMember { m, saved, x, params, dh_out, out, d } = self;
        let units = m.share(d.h);
        let (u0, hh, bh, tb, four_h) = (units.start, units.len(), d.b * d.h, d.t * d.b, 4 * d.h);
        let width = 4 * hh;
        let mine = &saved.members[m.index];
        let (w_ih, w_hh, _) = split_params(params, d);
        // W_hh's rows of this member's units, transposed: dh[:, units] = dG W_hh[units, :]^T
        // becomes a plain product.
        let w_t = pack_transposed::<T, TILE>(w_hh, four_h, units.clone());
        // This member's gate gradients again, packed (steps and rows by its 4 hh gate
        // columns), for its weight gradients, and their sums over steps and rows, the bias
        // gradients.
        let mut own = vec![T::ZERO; width.div_ceil(TILE) * TILE * tb];
        let mut bias_sums = vec![T::ZERO; width];
        let mut d_row = vec![T::ZERO; width];
        let mut dh_next = vec![T::ZERO; d.b * hh];
        let mut dc_next = vec![T::ZERO; d.b * hh];
        for t in (0..d.t).rev() {
            let gates = &mine.gates[t * d.b * width..(t + 1) * d.b * width];
            let (c_prev, c_now) = (&mine.c[t * d.b * hh..(t + 1) * d.b * hh], &mine.c[(t + 1) * d.b * hh..]);
            for r in 0..d.b {
                let rows = r * hh..(r + 1) * hh;
                cell_backward(
                    &gates[r * width..(r + 1) * width],
                    &c_prev[rows.clone()],
                    &c_now[rows.clone()],
                    &dh_out[saved.order.start(t, r, d) + u0..][..hh],
                    &mut d_row,
                    &mut dh_next[rows.clone()],
                    &mut dc_next[rows],
                );
                for (sum, &g) in bias_sums.iter_mut().zip(&d_row) {
                    *sum += g;
                }
                let step_row = t * d.b + r;
                for (q, gate) in d_row.chunks_exact(hh).enumerate() {
                    let start = step_row * four_h + q * d.h + u0;
                    // SAFETY: this member's columns of row (t, r): nobody else writes them,
                    // and they are read only after the barrier below.
                    unsafe { out.d_gates.part_mut(start..start + hh) }.copy_from_slice(gate);
                }
                for (n, segment) in d_row.chunks(TILE).enumerate() {
                    let at = packed_index::<TILE>(tb, step_row, n * TILE);
                    match <&[T; TILE]>::try_from(segment) {
                        // A copy of known length is a few vector moves, not a call to
                        // memcpy per tile (measured: those calls were 5 % of a step).
                        Ok(&tile) => *<&mut [T; TILE]>::try_from(&mut own[at..at + TILE]).expect("a tile") = tile,
                        Err(_) => own[at..at + segment.len()].copy_from_slice(segment),
                    }
                }
            }
            m.wait();
            // SAFETY: step t's gate gradients are complete (barrier) and not written again.
            let dg_t = unsafe { out.d_gates.part(t * d.b * four_h..(t + 1) * d.b * four_h) };
            gemm_acc::<T, TILE>(&mut dh_next, hh, Lhs::RowMajor(dg_t, four_h), &w_t, d.b, four_h, hh);
        }
        for r in 0..d.b {
            let start = r * d.h + u0;
            // SAFETY: this member's units of the initial state's gradient.
            unsafe {
                out.d_init.part_mut(start..start + hh).copy_from_slice(&dh_next[r * hh..(r + 1) * hh]);
                out.d_init.part_mut(bh + start..bh + start + hh).copy_from_slice(&dc_next[r * hh..(r + 1) * hh]);
            }
        }
        weight_gradients::<T, TILE>(saved, x, &own, &bias_sums, out, d, units);
        if let Some(dx) = &out.dx {
            input_gradient::<T, TILE>(m, w_ih, &out.d_gates, dx, d);
        }
    }
}

/// dW[k][j] = sum over steps and rows of z[k] dG[j], z = (x, h_prev), for the gate
/// columns of `units`: the left operands are x and h transposed, packed; `own` holds
/// these columns' gate gradients packed, `bias_sums` their sums.
#[inline(always)]
fn weight_gradients<T: Real, const TILE: usize>(
    saved: &Saved<T>,
    x: &[T],
    own: &[T],
    bias_sums: &[T],
    out: &Grads<'_, T>,
    d: Dims,
    units: std::ops::Range<usize>,
) {
    let (u0, hh, tb, four_h) = (units.start, units.len(), d.t * d.b, 4 * d.h);
    let width = 4 * hh;
    let mut dw = vec![T::ZERO; (d.i + d.h) * width];
    let (dw_ih, dw_hh) = dw.split_at_mut(d.i * width);
    let x_t = pack_row_groups(x, d.i, d.i, tb);
    gemm_acc::<T, TILE>(dw_ih, width, Lhs::RowGroups(&x_t), own, d.i, tb, width);
    let h_t = pack_row_groups(&saved.h, d.h, d.h, tb);
    gemm_acc::<T, TILE>(dw_hh, width, Lhs::RowGroups(&h_t), own, d.h, tb, width);
    // The weights' rows, then both bias rows (b_ih and b_hh get the same gradient).
    for (k, row) in dw.chunks_exact(width).chain([bias_sums, bias_sums]).enumerate() {
        for q in 0..4 {
            let start = k * four_h + q * d.h + u0;
            // SAFETY: these units' columns of d_params: no other member writes them.
            unsafe { out.d_params.part_mut(start..start + hh) }.copy_from_slice(&row[q * hh..(q + 1) * hh]);
        }
    }
}

/// dx = dG W_ih^T, the steps split among the members. Called after every member passed
/// the last step's barrier after its last write of the gate gradients: they are complete.
#[inline(always)]
fn input_gradient<T: Real, const TILE: usize>(
    m: &Member<'_>,
    w_ih: &[T],
    d_gates: &Shared<'_, T>,
    dx: &Shared<'_, T>,
    d: Dims,
) {
    let (tb, four_h) = (d.t * d.b, 4 * d.h);
    // SAFETY: as said, nobody writes the gate gradients any more.
    let d_gates = unsafe { d_gates.part(0..tb * four_h) };
    let w_ih_t = pack_transposed::<T, TILE>(w_ih, four_h, 0..d.i);
    let steps = m.share(tb);
    // SAFETY: this member's rows of dx.
    let part = unsafe { dx.part_mut(steps.start * d.i..steps.end * d.i) };
    let dg = Lhs::RowMajor(&d_gates[steps.start * four_h..], four_h);
    gemm_acc::<T, TILE>(part, d.i, dg, &w_ih_t, steps.len(), four_h, d.i);
}

/// A whole sequence through one layer. Inputs: x (T, B, I) time-major, the packed
/// parameters (I + H + 2, 4H), the initial state (2, B, H) (h0 then c0); output: the
/// hidden states, (T, B, H) or (B, T, H) as `order` says.
pub struct LstmSequence {
    /// Whether backward computes the input's gradient (not for the first layer, whose
    /// input is data).
    input_grad: bool,
    order: Order,
    saved: Mutex<Option<SavedAny>>,
}

impl LstmSequence {
    pub fn new(input_grad: bool, order: Order) -> Self {
        LstmSequence { input_grad, order, saved: Mutex::new(None) }
    }
}

impl CustomOp3 for LstmSequence {
    fn name(&self) -> &'static str {
        "lstm-sequence"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (t, b, i) = l1.shape().dims3()?;
        let d = Dims::new(t, b, i, l2, "lstm sequence")?;
        if l3.shape().dims() != [2, b, d.h] {
            candle_core::bail!("lstm sequence: initial state {:?}", l3.shape());
        }
        let members = team::members_for(t * b * (i + d.h) * 4 * d.h, d.h);
        let mut saved = self.saved.lock().expect("not poisoned");
        macro_rules! run {
            ($x:expr, $p:expr, $s:expr, $kind:ident) => {{
                let (x, p, s) = (contiguous($x, l1)?, contiguous($p, l2)?, contiguous($s, l3)?);
                let (out, kept) = forward(x, p, s, d, members, simd().isa, self.order);
                *saved = Some(SavedAny::$kind(kept));
                CpuStorage::$kind(out)
            }};
        }
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(p), CpuStorage::F32(s)) => run!(x, p, s, F32),
            (CpuStorage::F64(x), CpuStorage::F64(p), CpuStorage::F64(s)) => run!(x, p, s, F64),
            _ => candle_core::bail!("lstm sequence: f32 or f64, all alike"),
        };
        Ok((out, self.order.shape(d)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        _init: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let guard = self.saved.lock().expect("not poisoned");
        let (t, b, i) = x.dims3()?;
        let d = Dims::new(t, b, i, params.layout(), "lstm sequence")?;
        let device = x.device();
        // The inputs, parameters and output gradient read in place, not copied.
        let grad = grad.contiguous()?;
        let ((xs, xl), (ps, pl), (gs, gl)) =
            (x.storage_and_layout(), params.storage_and_layout(), grad.storage_and_layout());
        macro_rules! run {
            ($saved:expr, $x:expr, $p:expr, $g:expr) => {{
                let (x, p, dh) = (contiguous($x, xl)?, contiguous($p, pl)?, contiguous($g, gl)?);
                let (dx, dp, di) = backward($saved, x, p, dh, d, self.input_grad);
                (
                    dx.map(|dx| Tensor::from_vec(dx, (t, b, i), device)).transpose()?,
                    Tensor::from_vec(dp, params.shape(), device)?,
                    Tensor::from_vec(di, (2, b, d.h), device)?,
                )
            }};
        }
        use candle_core::Storage::Cpu;
        let (dx, dp, di) = match (guard.as_ref(), &*xs, &*ps, &*gs) {
            (Some(SavedAny::F32(s)), Cpu(CpuStorage::F32(x)), Cpu(CpuStorage::F32(p)), Cpu(CpuStorage::F32(g))) => {
                run!(s, x, p, g)
            }
            (Some(SavedAny::F64(s)), Cpu(CpuStorage::F64(x)), Cpu(CpuStorage::F64(p)), Cpu(CpuStorage::F64(g))) => {
                run!(s, x, p, g)
            }
            (None, ..) => candle_core::bail!("lstm sequence: backward before forward"),
            _ => candle_core::bail!("lstm sequence: the backward's tensors are not the forward's kind"),
        };
        Ok((dx, Some(dp), Some(di)))
    }
}

#[cfg(test)]
mod tests {
    use super::step::{step, PackMember};
    use super::*;

    #[test]
    fn the_numbers_do_not_depend_on_the_member_count_nor_the_instruction_set_nor_the_order() {
        // 70 units split 1, 2, 3 and 5 ways (tiles and edges at different places), two
        // rows, in every instruction set this CPU has (full tiles of 32, 16 and 8 gate
        // columns and their edges), outputs in either order; every output and gradient
        // must be the same bits.
        /// Outputs, input/parameter/initial-state gradients and one stepped state.
        type Numbers<T> = [Vec<T>; 5];
        /// (outer, inner, h) -> (inner, outer, h).
        fn swapped<T: Copy>(v: &[T], outer: usize, inner: usize, h: usize) -> Vec<T> {
            (0..inner).flat_map(|i| (0..outer).flat_map(move |o| &v[(o * inner + i) * h..][..h])).copied().collect()
        }
        fn run<T: Real>(d: Dims, members: usize, isa: Isa, order: Order) -> Numbers<T> {
            let values = |n: usize, seed: f64| -> Vec<T> {
                (0..n).map(|k| T::from_f64((k as f64 * 0.618 + seed).sin())).collect()
            };
            let (x, params, init) =
                (values(d.t * d.b * d.i, 0.1), values((d.i + d.h + 2) * 4 * d.h, 0.2), values(2 * d.b * d.h, 0.3));
            let mut dh_out = values(d.t * d.b * d.h, 0.4);
            if order == Order::BatchMajor {
                dh_out = swapped(&dh_out, d.t, d.b, d.h);
            }
            let (mut out, saved) = forward(&x, &params, &init, d, members, isa, order);
            if order == Order::BatchMajor {
                out = swapped(&out, d.b, d.t, d.h);
            }
            let (dx, dp, di) = backward(&saved, &x, &params, &dh_out, d, true);
            let one_step = Dims { t: 1, ..d };
            let panels = team::run(members, |m| dispatch_with(isa, PackMember { m, params: &params, d: one_step }));
            let next = step(&x[..d.b * d.i], &panels, &init, one_step, isa);
            [out, dx.unwrap(), dp, di, next]
        }
        let d = Dims { t: 6, b: 2, i: 33, h: 70 };
        let one = run::<f32>(d, 1, Isa::Baseline, Order::TimeMajor);
        assert!(one[2].iter().all(|v| v.is_finite()) && one[2].iter().any(|&v| v != 0.0));
        let one64 = run::<f64>(d, 1, Isa::Baseline, Order::TimeMajor);
        for isa in Isa::available() {
            for members in [1, 2, 3, 5] {
                for order in [Order::TimeMajor, Order::BatchMajor] {
                    let why = format!("{isa:?}, {members} members, {order:?}");
                    assert!(run::<f32>(d, members, isa, order) == one, "f32, {why} differ from one scalar");
                    assert!(run::<f64>(d, members, isa, order) == one64, "f64, {why} differ");
                }
            }
        }
    }
}
