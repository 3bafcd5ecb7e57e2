//! [`LstmStep`]: one step of one layer, for generation, with the arithmetic of
//! [`super::LstmSequence`]'s forward.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape};

use super::{add_recurrent, cell_forward, member_panels, project, Dims, MemberPanels};
use crate::contiguous;
use crate::kernels::{dispatch_with, simd, Isa, Real, Simd};
use tvsyn_team::{self as team, Member, Shared};

/// One step of one layer without autograd, for generation: inputs x (B, I), the packed
/// parameters, the state (2, B, H) (h then c); output the next state (2, B, H). The same
/// arithmetic as [`LstmSequence`]'s forward. The op keeps the parameters as its first
/// call packed them (about a third of a step's time): make one per generation run, for
/// parameters that do not change during it.
pub struct LstmStep {
    panels: Mutex<Option<PanelsAny>>,
}

enum PanelsAny {
    F32(Vec<MemberPanels<f32>>),
    F64(Vec<MemberPanels<f64>>),
}

impl LstmStep {
    pub fn new() -> Self {
        LstmStep { panels: Mutex::new(None) }
    }
}

/// Each member's panels.
pub(super) struct PackMember<'a, T> {
    pub(super) m: &'a Member<'a>,
    pub(super) params: &'a [T],
    pub(super) d: Dims,
}

impl<T: Real> Simd for PackMember<'_, T> {
    type Output = MemberPanels<T>;

    #[inline(always)]
    fn run<const TILE: usize>(self) -> MemberPanels<T> {
        let units = self.m.share(self.d.h);
        member_panels::<T, TILE>(self.params, self.d, units.start, units.len())
    }
}

pub(super) fn step<T: Real>(x: &[T], panels: &[MemberPanels<T>], state: &[T], d: Dims, isa: Isa) -> Vec<T> {
    let bh = d.b * d.h;
    let mut next = vec![T::ZERO; 2 * bh];
    let shared = Shared::new(&mut next);
    team::run(panels.len(), |m| {
        dispatch_with(isa, StepMember { m, x, panels: &panels[m.index], state, next: &shared, d })
    });
    next
}

/// One member's units of one step.
struct StepMember<'a, T> {
    m: &'a Member<'a>,
    x: &'a [T],
    panels: &'a MemberPanels<T>,
    state: &'a [T],
    next: &'a Shared<'a, T>,
    d: Dims,
}

impl<T: Real> Simd for StepMember<'_, T> {
    type Output = ();

    #[inline(always)]
    fn run<const TILE: usize>(self) {
        let StepMember { m, x, panels, state, next, d } = self;
        assert_eq!(panels.tile, TILE, "packed for another instruction set");
        let units = m.share(d.h);
        let (u0, hh, bh) = (units.start, units.len(), d.b * d.h);
        let mut gates = Vec::with_capacity(d.b * 4 * hh);
        project::<T, TILE>(&mut gates, x, panels, d, (hh, d.b));
        add_recurrent::<T, TILE>(&mut gates, &state[..bh], panels, d, hh);
        for r in 0..d.b {
            let start = r * d.h + u0;
            // SAFETY: this member's units of the next state; nobody reads it here.
            let (h_next, c_next) =
                unsafe { (next.part_mut(start..start + hh), next.part_mut(bh + start..bh + start + hh)) };
            cell_forward(&mut gates[r * 4 * hh..(r + 1) * 4 * hh], &state[bh + start..][..hh], c_next, h_next);
        }
    }
}

impl CustomOp3 for LstmStep {
    fn name(&self) -> &'static str {
        "lstm-step"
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
        let (b, i) = l1.shape().dims2()?;
        let d = Dims::new(1, b, i, l2, "lstm step")?;
        if l3.shape().dims() != [2, b, d.h] {
            candle_core::bail!("lstm step: state {:?}", l3.shape());
        }
        let members = team::members_for(b * (i + d.h) * 4 * d.h, d.h);
        let isa = simd().isa;
        let mut cache = self.panels.lock().expect("not poisoned");
        macro_rules! run {
            ($variant:ident, $x:expr, $p:expr, $s:expr) => {{
                let (x, p, s) = (contiguous($x, l1)?, contiguous($p, l2)?, contiguous($s, l3)?);
                if !matches!(&*cache, Some(PanelsAny::$variant(panels)) if panels.len() == members) {
                    *cache = Some(PanelsAny::$variant(team::run(members, |m| dispatch_with(isa, PackMember { m, params: p, d }))));
                }
                let Some(PanelsAny::$variant(panels)) = &*cache else { unreachable!("just packed") };
                CpuStorage::$variant(step(x, panels, s, d, isa))
            }};
        }
        let out = match (s1, s2, s3) {
            (CpuStorage::F32(x), CpuStorage::F32(p), CpuStorage::F32(s)) => run!(F32, x, p, s),
            (CpuStorage::F64(x), CpuStorage::F64(p), CpuStorage::F64(s)) => run!(F64, x, p, s),
            _ => candle_core::bail!("lstm step: f32 or f64, all alike"),
        };
        Ok((out, Shape::from((2, b, d.h))))
    }
}
