//! Average stress (Potyondy & Cundall, as the paper writes it), platen stress, strain
//! from particle displacements.

use crate::engine::Engine;

/// A symmetric 2D stress tensor, Pa, compression positive.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct Stress {
    pub xx: f64,
    pub yy: f64,
    pub xy: f64,
}

/// The paper's average stress over the particles:
/// `sigma_ij = -1 / (2 sum_p V_p) sum_p sum_{q in J(p)} (x_i^c f_j + x_j^c f_i)`,
/// with `x^c` the contact point relative to the centre of p and J(p) every pair and
/// wall that touches p. For a pair the two branch vectors add up to `-(r_i - r_j)`,
/// so the pair term is `(r_i - r_j) sym F_i` whatever the contact point; for a wall
/// contact the branch vector is `-(a - delta/2) n_w`.
pub fn average_stress(e: &Engine) -> Stress {
    let (p, c) = (&e.particles, &e.contacts);
    let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
    for k in 0..c.len() {
        let (fx, fy) = (c.fx[k], c.fy[k]);
        if fx == 0.0 && fy == 0.0 {
            continue;
        }
        let (i, j) = (c.i[k] as usize, c.j[k] as usize);
        let (dx, dy) = (p.x[i] - p.x[j], p.y[i] - p.y[j]);
        sxx += dx * fx;
        syy += dy * fy;
        sxy += 0.5 * (dx * fy + dy * fx);
    }
    let cfg = &e.config;
    // branch vector b = -(a - delta/2) n_w; the term is -b sym f
    for_each_wall_contact(e, |_, l, (nx, ny), (fx, fy)| {
        sxx += l * nx * fx;
        syy += l * ny * fy;
        sxy += 0.5 * l * (nx * fy + ny * fx);
    });
    let v = p.volume(cfg.thickness);
    Stress {
        xx: sxx / v,
        yy: syy / v,
        xy: sxy / v,
    }
}

/// Calls `f(particle, l, n_w, force on the particle)` for every disc touching an
/// active wall, with `l = a - delta/2` the distance from the centre to the contact
/// point and `n_w` the wall's inward normal; forces as the engine computes them.
fn for_each_wall_contact(e: &Engine, mut f: impl FnMut(usize, f64, (f64, f64), (f64, f64))) {
    let (p, cfg) = (&e.particles, &e.config);
    for (w, wall) in e.walls.iter().enumerate().filter(|(_, w)| w.active) {
        let (tx, ty) = (-wall.ny, wall.nx);
        for i in 0..p.len() {
            let a = p.radius[i];
            let delta = a - wall.distance(p.x[i], p.y[i]);
            if delta <= 0.0 {
                continue;
            }
            let f_n = cfg.k_wall * delta;
            let f_t = if cfg.mu_wall > 0.0 {
                -cfg.law.kt * e.wall_spring(i, w)
            } else {
                0.0
            };
            let force = (f_n * wall.nx + f_t * tx, f_n * wall.ny + f_t * ty);
            f(i, a - 0.5 * delta, (wall.nx, wall.ny), force);
        }
    }
}

/// Stress of every particle, Pa: `sigma_p = -(1 / V_p) sum_c sym(b_c f_c)` over its
/// pairs and wall contacts (b from the centre to the contact point, f the force on
/// p), the per-particle form of [`average_stress`]: their volume-weighted mean is
/// the average stress.
pub fn particle_stresses(e: &Engine) -> Vec<Stress> {
    let (p, c) = (&e.particles, &e.contacts);
    let n = p.len();
    let mut s = vec![Stress::default(); n];
    for k in 0..c.len() {
        let (fx, fy) = (c.fx[k], c.fy[k]);
        if fx == 0.0 && fy == 0.0 {
            continue;
        }
        let (i, j) = (c.i[k] as usize, c.j[k] as usize);
        let (dx, dy) = (p.x[i] - p.x[j], p.y[i] - p.y[j]);
        let d = (dx * dx + dy * dy).sqrt();
        let delta = p.radius[i] + p.radius[j] - d;
        let (nx, ny) = (dx / d, dy / d);
        // branch of i: -(a_i - delta/2) n, force +f; branch of j: +(a_j - delta/2) n, force -f
        for (q, l) in [
            (i, p.radius[i] - 0.5 * delta),
            (j, p.radius[j] - 0.5 * delta),
        ] {
            s[q].xx += l * nx * fx;
            s[q].yy += l * ny * fy;
            s[q].xy += 0.5 * l * (nx * fy + ny * fx);
        }
    }
    let cfg = &e.config;
    for_each_wall_contact(e, |i, l, (nx, ny), (fx, fy)| {
        s[i].xx += l * nx * fx;
        s[i].yy += l * ny * fy;
        s[i].xy += 0.5 * l * (nx * fy + ny * fx);
    });
    for (i, st) in s.iter_mut().enumerate() {
        let v = std::f64::consts::PI * p.radius[i] * p.radius[i] * cfg.thickness;
        st.xx /= v;
        st.yy /= v;
        st.xy /= v;
    }
    s
}

/// Homogeneous strain of a set of particles from their displacements: least-squares
/// slopes of `u_x` against `x_0` and of `u_y` against `y_0`. Returns `(eps_xx, eps_yy)`,
/// extension positive; None with fewer than 3 particles or no spread.
pub fn affine_strain(
    x0: &[f64],
    y0: &[f64],
    x: &[f64],
    y: &[f64],
    sel: &[u32],
) -> Option<(f64, f64)> {
    if sel.len() < 3 {
        return None;
    }
    let slope = |r: &[f64], cur: &[f64]| {
        let n = sel.len() as f64;
        let mr = sel.iter().map(|&i| r[i as usize]).sum::<f64>() / n;
        let mu = sel
            .iter()
            .map(|&i| cur[i as usize] - r[i as usize])
            .sum::<f64>()
            / n;
        let (mut sxy, mut sxx) = (0.0, 0.0);
        for &i in sel {
            let i = i as usize;
            let dr = r[i] - mr;
            sxy += dr * (cur[i] - r[i] - mu);
            sxx += dr * dr;
        }
        (sxx > 0.0).then(|| sxy / sxx)
    };
    Some((slope(x0, x)?, slope(y0, y)?))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn affine_strain_of_a_homogeneous_deformation() {
        let x0: Vec<f64> = (0..50).map(|k| (k % 7) as f64 * 3.0).collect();
        let y0: Vec<f64> = (0..50).map(|k| (k / 7) as f64 * 2.5).collect();
        let x: Vec<f64> = x0.iter().map(|v| v * (1.0 + 2e-3) + 0.3).collect();
        let y: Vec<f64> = y0.iter().map(|v| v * (1.0 - 5e-3) - 1.0).collect();
        let sel: Vec<u32> = (0..50).collect();
        let (exx, eyy) = affine_strain(&x0, &y0, &x, &y, &sel).unwrap();
        assert!((exx - 2e-3).abs() < 1e-12);
        assert!((eyy + 5e-3).abs() < 1e-12);
    }
}
