//! The particle pass eight discs at a time, with AVX-512, for the common case of
//! a loading step: local damping, no rotation, no wall friction, and in the group
//! of eight no disc that touches a wall or has a pair force parked in a cross
//! slot by an earlier block.
//!
//! Each lane does exactly the scalar pass's operations in the scalar pass's order
//! (see `particle_chunk` in `engine.rs`), with no fused multiply-add, and the
//! kinetic energy goes into the same eight running sums as there (disc k's term
//! into sum k % 8, lane by lane), so the results are the same bits: only the
//! instructions differ. A group in which any disc touches a wall
//! (or has a non-finite distance to one) or has cross slots is left to the
//! scalar pass.

use std::arch::x86_64::*;

/// Discs per group.
pub(crate) const LANES: usize = 8;

// lane q of a group holds the discs k % 8 == q of the scalar pass's running
// sums of the kinetic energy
const _: () = assert!(LANES == crate::engine::KINETIC_LANES);

/// The x and the y of eight (x, y) pairs at `src`, in two registers.
///
/// # Safety
/// `src` must point to 16 readable floats; the CPU must have AVX-512F.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn load_xy_pairs(src: *const f64) -> (__m512d, __m512d) {
    let (lo, hi) = (_mm512_loadu_pd(src), _mm512_loadu_pd(src.add(8)));
    let even = _mm512_setr_epi64(0, 2, 4, 6, 8, 10, 12, 14);
    let odd = _mm512_setr_epi64(1, 3, 5, 7, 9, 11, 13, 15);
    (
        _mm512_permutex2var_pd(lo, even, hi),
        _mm512_permutex2var_pd(lo, odd, hi),
    )
}

/// Stores eight x and eight y as eight (x, y) pairs at `dst` (the layout of
/// `Particles::force`): pairs 0..4 from one register, 4..8 from the other.
///
/// # Safety
/// `dst` must point to 16 writable floats; the CPU must have AVX-512F.
#[target_feature(enable = "avx512f")]
#[inline]
pub(crate) unsafe fn store_xy_pairs(dst: *mut f64, x: __m512d, y: __m512d) {
    let lo = _mm512_setr_epi64(0, 8, 1, 9, 2, 10, 3, 11);
    let hi = _mm512_setr_epi64(4, 12, 5, 13, 6, 14, 7, 15);
    _mm512_storeu_pd(dst, _mm512_permutex2var_pd(x, lo, y));
    _mm512_storeu_pd(dst.add(8), _mm512_permutex2var_pd(x, hi, y));
}

/// True when this CPU runs [`local_damped`].
pub(crate) fn available() -> bool {
    is_x86_feature_detected!("avx512f")
}

/// The arrays of one chunk of discs, all of one length.
pub(crate) struct Chunk<'a> {
    pub x: &'a mut [f64],
    pub y: &'a mut [f64],
    pub vx: &'a mut [f64],
    pub vy: &'a mut [f64],
    /// The force sums (x, y) the contact pass left; the pass adds gravity.
    pub force: &'a mut [[f64; 2]],
    pub radius: &'a [f64],
    pub mass: &'a [f64],
    pub inv_mass: &'a [f64],
    pub x_ref: &'a [f64],
    pub y_ref: &'a [f64],
    /// Where each disc's cross slots start (one more entry than discs), or
    /// empty when the sample has none.
    pub cross_start: &'a [u32],
}

/// The run's constants of the pass.
pub(crate) struct Constants {
    pub dt: f64,
    /// Gravitational acceleration, m/s^2 (acting along -y).
    pub g: f64,
    /// Local damping coefficient.
    pub gamma: f64,
    /// Form the displacements since the references (else only the speeds).
    pub displacements: bool,
}

/// The sums the pass carries from disc to disc.
pub(crate) struct Sums {
    /// The kinetic energy in eight running sums, disc k's term (k from the
    /// chunk's start) in sum k % 8: lane q of a group's register is sum q.
    pub kinetic: [f64; LANES],
    pub max_disp_sq: f64,
    pub second_disp_sq: f64,
    pub max_speed_sq: f64,
}

/// Moves the chunk's discs from `from` on, eight at a time, up to the first
/// group in which a disc touches one of `walls` (each `(n_x, n_y, offset)`, the
/// active walls) or has cross slots, or up to the last whole group; returns where
/// it stopped. The discs from there on are the scalar pass's.
///
/// # Safety
/// The CPU must have AVX-512F ([`available`]).
#[target_feature(enable = "avx512f")]
pub(crate) unsafe fn local_damped(
    c: &mut Chunk,
    from: usize,
    walls: &[(f64, f64, f64)],
    k: &Constants,
    s: &mut Sums,
) -> usize {
    let n = c.x.len();
    assert!(
        c.y.len() == n
            && c.vx.len() == n
            && c.vy.len() == n
            && c.force.len() == n
            && c.radius.len() == n
            && c.mass.len() == n
            && c.inv_mass.len() == n
            && c.x_ref.len() == n
            && c.y_ref.len() == n
            && (c.cross_start.is_empty() || c.cross_start.len() == n + 1)
    );
    // lane q holds the discs k % 8 == q of the kinetic energy's running sums
    assert!(
        from.is_multiple_of(LANES),
        "groups start at multiples of eight"
    );
    let cross = !c.cross_start.is_empty();
    let dt = _mm512_set1_pd(k.dt);
    let g = _mm512_set1_pd(k.g);
    let neg_gamma = _mm512_set1_pd(-k.gamma);
    let half = _mm512_set1_pd(0.5);
    let zero = _mm512_setzero_pd();
    let one = _mm512_set1_pd(1.0);
    let minus_one = _mm512_set1_pd(-1.0);
    let abs_mask = _mm512_set1_epi64(i64::MAX);
    // the two largest squared displacements, lane by lane
    let mut max_v = zero;
    let mut second_v = zero;
    let mut speed_v = zero;
    let mut kinetic = _mm512_loadu_pd(s.kinetic.as_ptr());
    let mut at = from;
    while at + LANES <= n {
        if cross && c.cross_start[at] != c.cross_start[at + LANES] {
            break;
        }
        let x = _mm512_loadu_pd(c.x.as_ptr().add(at));
        let y = _mm512_loadu_pd(c.y.as_ptr().add(at));
        let a = _mm512_loadu_pd(c.radius.as_ptr().add(at));
        // a disc touches a wall unless a - distance <= 0 (a NaN touches, so
        // that the scalar pass sees it)
        let mut touch: __mmask8 = 0;
        for &(wnx, wny, offset) in walls {
            let dist = _mm512_sub_pd(
                _mm512_add_pd(
                    _mm512_mul_pd(_mm512_set1_pd(wnx), x),
                    _mm512_mul_pd(_mm512_set1_pd(wny), y),
                ),
                _mm512_set1_pd(offset),
            );
            touch |= _mm512_cmp_pd_mask::<_CMP_NLE_UQ>(_mm512_sub_pd(a, dist), zero);
        }
        if touch != 0 {
            break;
        }
        let m = _mm512_loadu_pd(c.mass.as_ptr().add(at));
        let force = c.force.as_mut_ptr().add(at).cast::<f64>();
        let (f_x, f_y) = load_xy_pairs(force);
        let f_y = _mm512_sub_pd(f_y, _mm512_mul_pd(m, g));
        // the sums left at +0 for the next step: this pass never runs on a
        // measured step, whose totals alone are read (`engine::contact_block`)
        _mm512_storeu_pd(force, zero);
        _mm512_storeu_pd(force.add(LANES), zero);
        let mut vx = _mm512_loadu_pd(c.vx.as_ptr().add(at));
        let mut vy = _mm512_loadu_pd(c.vy.as_ptr().add(at));
        // -gamma |F| sign(v), sign(v) in {1, -1, 0} (0 for a NaN, as `sign`)
        let sign = |v: __m512d| {
            let s = _mm512_mask_blend_pd(_mm512_cmp_pd_mask::<_CMP_GT_OQ>(v, zero), zero, one);
            _mm512_mask_blend_pd(_mm512_cmp_pd_mask::<_CMP_LT_OQ>(v, zero), s, minus_one)
        };
        let abs =
            |v: __m512d| _mm512_castsi512_pd(_mm512_and_si512(_mm512_castpd_si512(v), abs_mask));
        let d_x = _mm512_mul_pd(_mm512_mul_pd(neg_gamma, abs(f_x)), sign(vx));
        let d_y = _mm512_mul_pd(_mm512_mul_pd(neg_gamma, abs(f_y)), sign(vy));
        let im = _mm512_loadu_pd(c.inv_mass.as_ptr().add(at));
        vx = _mm512_add_pd(
            vx,
            _mm512_mul_pd(_mm512_mul_pd(dt, _mm512_add_pd(f_x, d_x)), im),
        );
        vy = _mm512_add_pd(
            vy,
            _mm512_mul_pd(_mm512_mul_pd(dt, _mm512_add_pd(f_y, d_y)), im),
        );
        _mm512_storeu_pd(c.vx.as_mut_ptr().add(at), vx);
        _mm512_storeu_pd(c.vy.as_mut_ptr().add(at), vy);
        let x = _mm512_add_pd(x, _mm512_mul_pd(dt, vx));
        let y = _mm512_add_pd(y, _mm512_mul_pd(dt, vy));
        _mm512_storeu_pd(c.x.as_mut_ptr().add(at), x);
        _mm512_storeu_pd(c.y.as_mut_ptr().add(at), y);
        // the kinetic energy, disc k's term into running sum k % 8 as in the
        // scalar pass (groups start at multiples of eight)
        let speed2 = _mm512_add_pd(_mm512_mul_pd(vx, vx), _mm512_mul_pd(vy, vy));
        kinetic = _mm512_add_pd(kinetic, _mm512_mul_pd(_mm512_mul_pd(half, m), speed2));
        // the largest speed, lane by lane, with the scalar pass's select
        speed_v = _mm512_mask_blend_pd(
            _mm512_cmp_pd_mask::<_CMP_GT_OQ>(speed2, speed_v),
            speed_v,
            speed2,
        );
        if k.displacements {
            let ddx = _mm512_sub_pd(x, _mm512_loadu_pd(c.x_ref.as_ptr().add(at)));
            let ddy = _mm512_sub_pd(y, _mm512_loadu_pd(c.y_ref.as_ptr().add(at)));
            let d = _mm512_add_pd(_mm512_mul_pd(ddx, ddx), _mm512_mul_pd(ddy, ddy));
            // the scalar pass's selects, lane by lane (a NaN is skipped)
            let new_max = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(d, max_v);
            let low = _mm512_mask_blend_pd(new_max, d, max_v);
            max_v = _mm512_mask_blend_pd(new_max, max_v, d);
            second_v = _mm512_mask_blend_pd(
                _mm512_cmp_pd_mask::<_CMP_GT_OQ>(low, second_v),
                second_v,
                low,
            );
        }
        at += LANES;
    }
    _mm512_storeu_pd(s.kinetic.as_mut_ptr(), kinetic);
    // the lanes' largest speed into the chunk's
    let mut speeds = [0.0f64; LANES];
    _mm512_storeu_pd(speeds.as_mut_ptr(), speed_v);
    for v in speeds {
        s.max_speed_sq = if v > s.max_speed_sq {
            v
        } else {
            s.max_speed_sq
        };
    }
    // the lanes' two largest into the chunk's: the two largest of a set do not
    // depend on the order they are met in
    let mut lanes = [[0.0f64; LANES]; 2];
    _mm512_storeu_pd(lanes[0].as_mut_ptr(), max_v);
    _mm512_storeu_pd(lanes[1].as_mut_ptr(), second_v);
    for d in lanes.into_iter().flatten() {
        let low = if d > s.max_disp_sq { s.max_disp_sq } else { d };
        s.max_disp_sq = if d > s.max_disp_sq { d } else { s.max_disp_sq };
        s.second_disp_sq = if low > s.second_disp_sq {
            low
        } else {
            s.second_disp_sq
        };
    }
    at
}
