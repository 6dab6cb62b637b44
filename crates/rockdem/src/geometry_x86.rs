//! The geometry pass of the contact law four pairs at a time with AVX2
//! ([`geometry`]), eight at a time with AVX-512 ([`geometry8`]), which on most
//! steps also applies the law to the intact bonds, the open pairs and the
//! unbonded pairs in contact.
//!
//! Each lane does exactly the scalar pass's operations in the scalar pass's
//! order (IEEE additions, multiplications, divisions and square roots, no fused
//! multiply-add), so the results are the same bits: only the instructions
//! differ. The AVX2 kernel fetches the discs with gathers. The AVX-512 kernel
//! fetches the i discs of eight pairs that lie within eight of the first with
//! one load and a lane permute, the j discs with scalar loads put together in
//! a register (on Zen 4 both take a fraction of a gather's time).

use std::arch::x86_64::*;

use crate::contact::Law;
use crate::engine::{BELOW_ONE, MAX_OVERLAP_RATIO};
use crate::shared::SharedF64;

/// The particle arrays the pass reads, all of one length `len`.
pub(crate) struct Discs<'a> {
    pub x: &'a [SharedF64],
    pub y: &'a [SharedF64],
    pub vx: &'a [SharedF64],
    pub vy: &'a [SharedF64],
    pub omega: &'a [SharedF64],
    pub radius: &'a [f64],
    /// The end of the block's discs: an i disc comes from a load of eight only
    /// if all eight lie below it (the discs beyond may be another block's, which
    /// another thread moves meanwhile).
    pub i_end: usize,
}

/// Where the pass writes the geometry of pair `t` of the tile (see `engine.rs`).
/// [`geometry8`] leaves `open`, `nx`, `ny`, `delta`, `vt`, `vn` and `a_min`
/// unwritten for a group of eight pairs that are all `ready`: the scalar law,
/// their one reader, reads them only for the pairs not ready.
pub(crate) struct Out<'a> {
    pub open: &'a mut [bool],
    pub nx: &'a mut [f64],
    pub ny: &'a mut [f64],
    pub delta: &'a mut [f64],
    pub vt: &'a mut [f64],
    pub vn: &'a mut [f64],
    pub li: &'a mut [f64],
    pub lj: &'a mut [f64],
    pub a_min: &'a mut [f64],
    /// Pairs whose law [`geometry8`] did: their force (x, y) is in `force`, its
    /// tangential part in `ft`.
    pub ready: &'a mut [bool],
    pub force: &'a mut [[f64; 2]],
    pub ft: &'a mut [f64],
}

/// What [`geometry8`] needs to apply the contact law as well: the law, the time
/// step and the tile's tangential springs.
pub(crate) struct LawLanes<'a> {
    pub law: &'a Law,
    pub dt: f64,
    pub xi: &'a mut [f64],
}

/// What a kernel did: how many of the tile's pairs (whole groups), whether an
/// unbonded pair of them touches, and the largest overlap ratio `delta / a_min`
/// of the pairs whose law it did, where it passes the overlap fault's limit
/// [`MAX_OVERLAP_RATIO`] (else 0: on those steps the fault alone reads it).
pub(crate) struct Done {
    pub pairs: usize,
    pub touched: bool,
    pub max_overlap_ratio: f64,
}

/// Checks that the particle arrays have one length that 32-bit indices reach
/// and that every output holds the tile's whole groups of `lanes` pairs;
/// returns how many pairs those are. The kernels' unchecked accesses rest on it.
#[inline(always)]
fn whole_groups(
    p: &Discs,
    ci: &[u32],
    cj: &[u32],
    bonded: &[bool],
    out: &Out,
    lanes: usize,
) -> usize {
    let np = p.x.len();
    assert!(
        p.y.len() == np
            && p.vx.len() == np
            && p.vy.len() == np
            && p.omega.len() == np
            && p.radius.len() == np
            && np <= i32::MAX as usize
    );
    let m = ci.len().min(cj.len()).min(bonded.len()).min(out.open.len()) / lanes * lanes;
    for a in [
        &out.nx, &out.ny, &out.delta, &out.vt, &out.vn, &out.li, &out.lj, &out.a_min, &out.ft,
    ] {
        assert!(a.len() >= m);
    }
    assert!(out.ready.len() >= m && out.force.len() >= m);
    m
}

/// Panics naming the first pair of the group at `t` with an index not below `np`.
#[cold]
#[inline(never)]
fn out_of_range(ci: &[u32], cj: &[u32], t: usize, lanes: usize, np: usize) -> ! {
    let k = (t..t + lanes)
        .find(|&k| ci[k] as usize >= np || cj[k] as usize >= np)
        .unwrap_or(t);
    panic!("pair ({}, {}) out of range", ci[k], cj[k]);
}

/// Byte `q` of `SPREAD[m]` is bit `q` of `m`: eight open flags as eight bools.
const SPREAD: [u64; 256] = {
    let mut t = [0u64; 256];
    let mut m = 0;
    while m < 256 {
        let mut q = 0;
        while q < 8 {
            t[m] |= ((m as u64 >> q) & 1) << (8 * q);
            q += 1;
        }
        m += 1;
    }
    t
};

/// Writes the `lanes` (4 or 8) open flags of the group at `t`, bit `q` of `bits`
/// for pair `t + q`, with one store instead of one per pair.
#[inline(always)]
fn store_open(open: &mut [bool], t: usize, bits: u8, lanes: usize) {
    let word = SPREAD[bits as usize];
    let dst = &mut open[t..t + lanes];
    // SAFETY: `dst` holds `lanes` bools, and each byte written is 0 or 1, a valid
    // bool (x86 is little-endian: byte q of the word goes to pair t + q)
    unsafe {
        match lanes {
            8 => (dst.as_mut_ptr() as *mut u64).write_unaligned(word),
            4 => (dst.as_mut_ptr() as *mut u32).write_unaligned(word as u32),
            _ => unreachable!("groups of 4 or 8 pairs"),
        }
    }
}

/// True when this CPU runs [`geometry`].
pub(crate) fn available() -> bool {
    is_x86_feature_detected!("avx2")
}

/// The geometry of pairs `0..4 * (ci.len() / 4)` of a tile (at most `out`'s
/// length); returns how many it did and whether an unbonded pair touches. The
/// rest are left to the scalar pass.
///
/// # Panics
/// If a pair's disc index is not below the particle arrays' length.
///
/// # Safety
/// The CPU must have AVX2 ([`available`]).
#[target_feature(enable = "avx2")]
pub(crate) unsafe fn geometry(
    p: &Discs,
    ci: &[u32],
    cj: &[u32],
    bonded: &[bool],
    rotation: bool,
    normal_velocity: bool,
    out: &mut Out,
) -> Done {
    let np = p.x.len();
    let m = whole_groups(p, ci, cj, bonded, out, 4);
    let (px, py) = (p.x.as_ptr().cast::<f64>(), p.y.as_ptr().cast::<f64>());
    let (pvx, pvy) = (p.vx.as_ptr().cast::<f64>(), p.vy.as_ptr().cast::<f64>());
    let (pom, prad) = (p.omega.as_ptr().cast::<f64>(), p.radius.as_ptr());
    // the largest valid index, for the unsigned range test of four indices
    let last = _mm_set1_epi32(np.saturating_sub(1) as i32);
    let half = _mm256_set1_pd(0.5);
    let sign = _mm256_set1_pd(-0.0);
    let zero = _mm256_setzero_si256();
    let mut touched = 0;
    let mut t = 0;
    while t < m {
        let vi = _mm_loadu_si128(ci.as_ptr().add(t) as *const __m128i);
        let vj = _mm_loadu_si128(cj.as_ptr().add(t) as *const __m128i);
        // every index at most np - 1 (unsigned): min(idx, last) == idx
        let top = _mm_max_epu32(vi, vj);
        let ok = _mm_cmpeq_epi32(_mm_min_epu32(top, last), top);
        if np == 0 || _mm_movemask_epi8(ok) != 0xFFFF {
            out_of_range(ci, cj, t, 4, np);
        }
        let xi = _mm256_i32gather_pd::<8>(px, vi);
        let xj = _mm256_i32gather_pd::<8>(px, vj);
        let yi = _mm256_i32gather_pd::<8>(py, vi);
        let yj = _mm256_i32gather_pd::<8>(py, vj);
        let ai = _mm256_i32gather_pd::<8>(prad, vi);
        let aj = _mm256_i32gather_pd::<8>(prad, vj);
        let dx = _mm256_sub_pd(xi, xj);
        let dy = _mm256_sub_pd(yi, yj);
        let d2 = _mm256_add_pd(_mm256_mul_pd(dx, dx), _mm256_mul_pd(dy, dy));
        let sum = _mm256_add_pd(ai, aj);
        let sum2 = _mm256_mul_pd(sum, sum);
        // the four bond flags (bytes 0 or 1), widened to 64-bit lanes: all ones
        // where unbonded
        let flags = _mm_cvtsi32_si128((bonded.as_ptr().add(t) as *const i32).read_unaligned());
        let unbonded = _mm256_castsi256_pd(_mm256_cmpeq_epi64(_mm256_cvtepu8_epi64(flags), zero));
        let open = _mm256_and_pd(unbonded, _mm256_cmp_pd::<_CMP_GE_OQ>(d2, sum2));
        let touch = _mm256_and_pd(unbonded, _mm256_cmp_pd::<_CMP_LT_OQ>(d2, sum2));
        touched |= _mm256_movemask_pd(touch);
        store_open(out.open, t, _mm256_movemask_pd(open) as u8, 4);
        // the law is the scalar loop's
        store_open(out.ready, t, 0, 4);
        let d = _mm256_sqrt_pd(d2);
        let nx = _mm256_div_pd(dx, d);
        let ny = _mm256_div_pd(dy, d);
        // (tx, ty) = (-ny, nx)
        let tx = _mm256_xor_pd(ny, sign);
        let delta = _mm256_sub_pd(sum, d);
        let vxi = _mm256_i32gather_pd::<8>(pvx, vi);
        let vxj = _mm256_i32gather_pd::<8>(pvx, vj);
        let vyi = _mm256_i32gather_pd::<8>(pvy, vi);
        let vyj = _mm256_i32gather_pd::<8>(pvy, vj);
        let dvx = _mm256_sub_pd(vxi, vxj);
        let dvy = _mm256_sub_pd(vyi, vyj);
        let mut vt = _mm256_add_pd(_mm256_mul_pd(dvx, tx), _mm256_mul_pd(dvy, nx));
        // the lever arms only with rotation: nothing else reads them
        let (mut li, mut lj) = (_mm256_setzero_pd(), _mm256_setzero_pd());
        if rotation {
            let hd = _mm256_mul_pd(half, delta);
            li = _mm256_sub_pd(ai, hd);
            lj = _mm256_sub_pd(aj, hd);
            let oi = _mm256_i32gather_pd::<8>(pom, vi);
            let oj = _mm256_i32gather_pd::<8>(pom, vj);
            let spin = _mm256_add_pd(_mm256_mul_pd(li, oi), _mm256_mul_pd(lj, oj));
            vt = _mm256_sub_pd(vt, spin);
        }
        // f64::min(ai, aj) is aj unless ai < aj; so is minpd(ai, aj) (radii are
        // never NaN)
        let a_min = _mm256_min_pd(ai, aj);
        _mm256_storeu_pd(out.nx.as_mut_ptr().add(t), nx);
        _mm256_storeu_pd(out.ny.as_mut_ptr().add(t), ny);
        _mm256_storeu_pd(out.delta.as_mut_ptr().add(t), delta);
        _mm256_storeu_pd(out.vt.as_mut_ptr().add(t), vt);
        // the normal relative velocity only for the contact dashpot, its one reader
        if normal_velocity {
            let vn = _mm256_add_pd(_mm256_mul_pd(dvx, nx), _mm256_mul_pd(dvy, ny));
            _mm256_storeu_pd(out.vn.as_mut_ptr().add(t), vn);
        }
        if rotation {
            _mm256_storeu_pd(out.li.as_mut_ptr().add(t), li);
            _mm256_storeu_pd(out.lj.as_mut_ptr().add(t), lj);
        }
        _mm256_storeu_pd(out.a_min.as_mut_ptr().add(t), a_min);
        t += 4;
    }
    Done {
        pairs: m,
        touched: touched != 0,
        max_overlap_ratio: 0.0,
    }
}

/// True when this CPU runs [`geometry8`].
pub(crate) fn available8() -> bool {
    is_x86_feature_detected!("avx512f")
}

/// The eight values `base[j[0]], ..., base[j[7]]` in one register, by scalar
/// loads and inserts.
///
/// # Safety
/// Every `j[q]` must index the array at `base`; the CPU must have AVX-512F.
#[target_feature(enable = "avx512f,avx2")]
#[inline]
unsafe fn load8(base: *const f64, j: &[usize; 8]) -> __m512d {
    let two = |q: usize| _mm_loadh_pd(_mm_load_sd(base.add(j[q])), base.add(j[q + 1]));
    let lo = _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(two(0)), two(2));
    let hi = _mm256_insertf128_pd::<1>(_mm256_castpd128_pd256(two(4)), two(6));
    _mm512_insertf64x4::<1>(_mm512_castpd256_pd512(lo), hi)
}

/// [`geometry`] eight pairs at a time, with AVX-512: pairs `0..8 * (ci.len() / 8)`.
///
/// # Panics
/// If a pair's disc index is not below the particle arrays' length.
///
/// # Safety
/// The CPU must have AVX-512F ([`available8`]).
#[allow(clippy::too_many_arguments)]
#[target_feature(enable = "avx512f,avx2")]
pub(crate) unsafe fn geometry8(
    p: &Discs,
    ci: &[u32],
    cj: &[u32],
    bonded: &[bool],
    rotation: bool,
    normal_velocity: bool,
    mut law: Option<LawLanes>,
    out: &mut Out,
) -> Done {
    let np = p.x.len();
    let m = whole_groups(p, ci, cj, bonded, out, 8);
    // the law, the time step and the springs, or zeros that no lane reads
    let (c, dt, spring) = match &mut law {
        Some(l) => {
            assert!(l.xi.len() >= m);
            (*l.law, l.dt, l.xi.as_mut_ptr())
        }
        None => {
            let zero = Law {
                kn_compression: 0.0,
                kn_tension: 0.0,
                kt: 0.0,
                dcrit: 0.0,
                mu: 0.0,
            };
            (zero, 0.0, std::ptr::null_mut())
        }
    };
    // the law's constants, as the scalar law forms them (-d_crit, -k_t)
    let (dt, dcrit, neg_dcrit) = (
        _mm512_set1_pd(dt),
        _mm512_set1_pd(c.dcrit),
        _mm512_set1_pd(-c.dcrit),
    );
    let (knc, knt, neg_kt) = (
        _mm512_set1_pd(c.kn_compression),
        _mm512_set1_pd(c.kn_tension),
        _mm512_set1_pd(-c.kt),
    );
    let (kt, mu) = (_mm512_set1_pd(c.kt), _mm512_set1_pd(c.mu));
    let below_limit = _mm512_set1_pd(MAX_OVERLAP_RATIO * BELOW_ONE);
    let magnitude = _mm512_set1_epi64(i64::MAX);
    let fzero = _mm512_setzero_pd();
    let mut max_ratio = fzero;
    let (px, py) = (p.x.as_ptr().cast::<f64>(), p.y.as_ptr().cast::<f64>());
    let (pvx, pvy) = (p.vx.as_ptr().cast::<f64>(), p.vy.as_ptr().cast::<f64>());
    let (pom, prad) = (p.omega.as_ptr().cast::<f64>(), p.radius.as_ptr());
    let last = _mm256_set1_epi32(np.saturating_sub(1) as i32);
    let seven = _mm256_set1_epi32(7);
    let half = _mm512_set1_pd(0.5);
    let sign = _mm512_set1_epi64(i64::MIN);
    let zero = _mm512_setzero_si512();
    let mut touched = 0u8;
    let mut t = 0;
    while t < m {
        let vi = _mm256_loadu_si256(ci.as_ptr().add(t) as *const __m256i);
        let vj = _mm256_loadu_si256(cj.as_ptr().add(t) as *const __m256i);
        let top = _mm256_max_epu32(vi, vj);
        let ok = _mm256_cmpeq_epi32(_mm256_min_epu32(top, last), top);
        if np == 0 || _mm256_movemask_epi8(ok) != -1 {
            out_of_range(ci, cj, t, 8, np);
        }
        // The table is sorted by i, so the group's i discs usually lie within
        // eight of its first: then one load and a lane permute fetch each of
        // their arrays instead of a gather (the same values; on AMD's Zen 4 a
        // gather of eight costs several times a load).
        let i0 = ci[t];
        let off = _mm256_sub_epi32(vi, _mm256_set1_epi32(i0 as i32));
        let near = i0 as usize + 8 <= np.min(p.i_end)
            && _mm256_movemask_epi8(_mm256_cmpeq_epi32(_mm256_min_epu32(off, seven), off)) == -1;
        let lane = _mm512_cvtepu32_epi64(off);
        // The j discs by eight loads each, put together in a register: on Zen 4
        // that takes half the time of a gather of the same eight values.
        let mut j = [0usize; 8];
        for (q, jq) in j.iter_mut().enumerate() {
            *jq = *cj.get_unchecked(t + q) as usize;
        }
        let fetch_j = |base: *const f64| load8(base, &j);
        let fetch_i = |base: *const f64| {
            if near {
                _mm512_permutexvar_pd(lane, _mm512_loadu_pd(base.add(i0 as usize)))
            } else {
                _mm512_i32gather_pd::<8>(vi, base)
            }
        };
        let xi = fetch_i(px);
        let xj = fetch_j(px);
        let yi = fetch_i(py);
        let yj = fetch_j(py);
        let ai = fetch_i(prad);
        let aj = fetch_j(prad);
        let dx = _mm512_sub_pd(xi, xj);
        let dy = _mm512_sub_pd(yi, yj);
        let d2 = _mm512_add_pd(_mm512_mul_pd(dx, dx), _mm512_mul_pd(dy, dy));
        let sum = _mm512_add_pd(ai, aj);
        let sum2 = _mm512_mul_pd(sum, sum);
        let flags = _mm_loadl_epi64(bonded.as_ptr().add(t) as *const __m128i);
        let unbonded = _mm512_cmpeq_epi64_mask(_mm512_cvtepu8_epi64(flags), zero);
        let open = unbonded & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(d2, sum2);
        touched |= unbonded & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(d2, sum2);
        let d = _mm512_sqrt_pd(d2);
        let nx = _mm512_div_pd(dx, d);
        let ny = _mm512_div_pd(dy, d);
        let tx = _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(ny), sign));
        let delta = _mm512_sub_pd(sum, d);
        let vxi = fetch_i(pvx);
        let vxj = fetch_j(pvx);
        let vyi = fetch_i(pvy);
        let vyj = fetch_j(pvy);
        let dvx = _mm512_sub_pd(vxi, vxj);
        let dvy = _mm512_sub_pd(vyi, vyj);
        let mut vt = _mm512_add_pd(_mm512_mul_pd(dvx, tx), _mm512_mul_pd(dvy, nx));
        // the lever arms only with rotation: nothing else reads them
        let (mut li, mut lj) = (_mm512_setzero_pd(), _mm512_setzero_pd());
        if rotation {
            let hd = _mm512_mul_pd(half, delta);
            li = _mm512_sub_pd(ai, hd);
            lj = _mm512_sub_pd(aj, hd);
            let oi = fetch_i(pom);
            let oj = fetch_j(pom);
            let spin = _mm512_add_pd(_mm512_mul_pd(li, oi), _mm512_mul_pd(lj, oj));
            vt = _mm512_sub_pd(vt, spin);
        }
        let a_min = _mm512_min_pd(ai, aj);
        // the lever arms for the torques of every pair
        if rotation {
            _mm512_storeu_pd(out.li.as_mut_ptr().add(t), li);
            _mm512_storeu_pd(out.lj.as_mut_ptr().add(t), lj);
        }
        // The law of the group's intact bonds, open pairs and unbonded pairs in
        // contact, as the scalar law does it (`contact::pair_force`): the spring
        // slips by dt v_t; a bond holds unless delta < -d_crit or |xi| >= d_crit;
        // its force is k delta normal (k by the sign of delta) and -k_t xi
        // tangential. An open pair has no force and its spring is reset. An
        // unbonded pair that overlaps (delta > 0) pushes with k_n delta and
        // rubs with -k_t xi up to mu k_n delta; beyond that it slides, with the
        // limit's magnitude and -k_t xi's sign, and its spring is set to what
        // the limit holds. The rest (breaking bonds, and unbonded pairs whose
        // squared distance is below the contact's but whose overlap rounds to
        // zero or less) are left to the scalar law.
        let mut ready = 0u8;
        if law.is_some() {
            let bond = !unbonded;
            let xi0 = _mm512_loadu_pd(spring.add(t));
            let slipped = _mm512_add_pd(xi0, _mm512_mul_pd(dt, vt));
            let abs =
                _mm512_castsi512_pd(_mm512_and_si512(_mm512_castpd_si512(slipped), magnitude));
            let tensile = _mm512_cmp_pd_mask::<_CMP_LT_OQ>(delta, neg_dcrit);
            let shear = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(abs, dcrit);
            let intact = bond & !tensile & !shear;
            let pressed = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(delta, fzero);
            // unbonded, not open (d^2 < (a_i + a_j)^2) and overlapping: Coulomb
            let rubbing = unbonded & !open & pressed;
            // k is k_n in compression, so the repulsion's k_n delta too
            let k = _mm512_mask_blend_pd(pressed, knt, knc);
            let f_n = _mm512_mul_pd(k, delta);
            let f0 = _mm512_mul_pd(neg_kt, slipped);
            // the Coulomb limit mu f_n and -k_t xi's lanes beyond it
            let limit = _mm512_mul_pd(mu, f_n);
            let f0_abs = _mm512_castsi512_pd(_mm512_and_si512(_mm512_castpd_si512(f0), magnitude));
            let slides = rubbing & !_mm512_cmp_pd_mask::<_CMP_LE_OQ>(f0_abs, limit);
            let (mut f_t, mut xi1) = (f0, slipped);
            if slides != 0 {
                // limit.copysign(f0): the limit's magnitude, f0's sign
                let capped = _mm512_castsi512_pd(_mm512_or_si512(
                    _mm512_and_si512(_mm512_castpd_si512(limit), magnitude),
                    _mm512_and_si512(_mm512_castpd_si512(f0), sign),
                ));
                let neg_capped =
                    _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(capped), sign));
                f_t = _mm512_mask_blend_pd(slides, f0, capped);
                xi1 = _mm512_mask_div_pd(slipped, slides, neg_capped, kt);
            }
            let f_x = _mm512_add_pd(_mm512_mul_pd(f_n, nx), _mm512_mul_pd(f_t, tx));
            let f_y = _mm512_add_pd(_mm512_mul_pd(f_n, ny), _mm512_mul_pd(f_t, nx));
            let loaded = intact | rubbing;
            ready = loaded | open;
            // open pairs: +0 force and spring (adding +0 changes no sum)
            _mm512_mask_storeu_pd(spring.add(t), ready, _mm512_maskz_mov_pd(loaded, xi1));
            // the forces as (x, y) pairs
            crate::motion_x86::store_xy_pairs(
                out.force.as_mut_ptr().add(t).cast::<f64>(),
                _mm512_maskz_mov_pd(loaded, f_x),
                _mm512_maskz_mov_pd(loaded, f_y),
            );
            if rotation {
                _mm512_storeu_pd(out.ft.as_mut_ptr().add(t), _mm512_maskz_mov_pd(loaded, f_t));
            }
            // The largest overlap over the smaller radius, of the pairs in
            // compression that may pass the overlap fault's limit: on the steps
            // whose law the kernel does the fault is the ratio's one reader (a
            // run's last step, whose figures are read, is measured, and the
            // scalar law forms the ratio whole there). fl(delta / a) > L needs
            // delta > L a > fl(fl(L (1 - 2^-50)) a) (the scalar law's rule), so no
            // pair that passes the limit is skipped, and the rest do not divide.
            let may_pass = loaded
                & pressed
                & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(delta, _mm512_mul_pd(below_limit, a_min));
            if may_pass != 0 {
                let ratio = _mm512_div_pd(delta, a_min);
                max_ratio = _mm512_mask_max_pd(max_ratio, may_pass, ratio, max_ratio);
            }
        }
        store_open(out.ready, t, ready, 8);
        // The geometry for the scalar law, which reads it for the pairs not ready
        // only: in a group of eight ready pairs (most groups of a loaded sample)
        // these stores would be read by no one.
        if ready != u8::MAX {
            store_open(out.open, t, open, 8);
            _mm512_storeu_pd(out.nx.as_mut_ptr().add(t), nx);
            _mm512_storeu_pd(out.ny.as_mut_ptr().add(t), ny);
            _mm512_storeu_pd(out.delta.as_mut_ptr().add(t), delta);
            _mm512_storeu_pd(out.vt.as_mut_ptr().add(t), vt);
            // the normal relative velocity only for the contact dashpot, its one reader
            if normal_velocity {
                let vn = _mm512_add_pd(_mm512_mul_pd(dvx, nx), _mm512_mul_pd(dvy, ny));
                _mm512_storeu_pd(out.vn.as_mut_ptr().add(t), vn);
            }
            _mm512_storeu_pd(out.a_min.as_mut_ptr().add(t), a_min);
        }
        t += 8;
    }
    Done {
        pairs: m,
        touched: touched != 0,
        max_overlap_ratio: _mm512_reduce_max_pd(max_ratio),
    }
}
