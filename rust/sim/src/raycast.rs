//! A fast ray caster for the terrain heightfield: a 2-D DDA over 16 x 16-cell blocks
//! that skips every block whose maximum height lies below the ray, then a DDA over
//! the cells of the remaining blocks with an exact test against the cell's two
//! triangles (split along the (0,0)-(1,1) diagonal). Parry's heightfield cast visits
//! every cell under the ray, which costs ~1000 triangle tests for a grazing 100 m
//! LiDAR ray on a 0.1 m grid; the block skip removes almost all of them.
//!
//! A LiDAR column's beams share an origin and, for a level sensor, one vertical
//! plane, so [`TerrainRayCaster::cast_fan`] walks them from the lowest beam up, each
//! starting where the one below it stopped being free: a column costs about one walk
//! across the map instead of 128 (a Lipschitz bound on the surface keeps this exact
//! for a rolled or pitched sensor, where the beams fan out sideways).

use std::sync::Arc;

use rapier3d::math::Vector;

use crate::terrain::Terrain;

const BLOCK: usize = 16;

/// Block-max acceleration structure over a shared terrain. `Sync`.
#[derive(Debug, Clone)]
pub struct TerrainRayCaster {
    terrain: Arc<Terrain>,
    blocks_xy: (usize, usize),
    block_max: Vec<f32>,
    min_height_m: f32,
    max_height_m: f32,
    /// Largest gradient norm of any triangle: the surface's Lipschitz constant, which
    /// bounds how much the height can change between two neighbouring beams.
    max_slope: f32,
}

/// One ray's walk: the first hit, and how far (in t) the ray is known to run above
/// the terrain while over the map (the hit's t, or where it leaves the map or its
/// range); [`TerrainRayCaster::cast_fan`] starts the next beam from there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayWalk {
    pub hit: Option<(f32, Vector)>,
    pub free_until_t: f32,
}

/// Visits the cells of a `(n_x, n_y)` grid of square cells of side `cell` that the
/// ray `p + t d` (grid-relative) crosses for t in [t0, t1], in order; `visit` returns
/// true to stop.
#[allow(clippy::too_many_arguments)]
fn dda(
    p: [f32; 2],
    d: [f32; 2],
    cell: f32,
    n: (usize, usize),
    t0: f32,
    t1: f32,
    mut visit: impl FnMut(usize, usize, f32, f32) -> bool,
) {
    let start = [p[0] + d[0] * t0, p[1] + d[1] * t0];
    // Truncation is floor for the non-negative values kept by `max` (and avoids a
    // libm `floorf` call on baseline x86-64, which has no SSE4.1 `roundss`).
    let mut ix = ((start[0] / cell).max(0.0) as usize).min(n.0 - 1);
    let mut iy = ((start[1] / cell).max(0.0) as usize).min(n.1 - 1);
    let axis = |i: usize, d: f32, p: f32| -> (f32, f32) {
        if d > 0.0 {
            (((i + 1) as f32 * cell - p) / d, cell / d)
        } else if d < 0.0 {
            ((i as f32 * cell - p) / d, -cell / d)
        } else {
            (f32::INFINITY, f32::INFINITY)
        }
    };
    let (mut tmx, tdx) = axis(ix, d[0], p[0]);
    let (mut tmy, tdy) = axis(iy, d[1], p[1]);
    let mut t_in = t0;
    loop {
        let t_out = tmx.min(tmy).min(t1);
        if visit(ix, iy, t_in, t_out) || t_out >= t1 {
            return;
        }
        if tmx < tmy {
            if d[0] > 0.0 {
                ix += 1;
                if ix >= n.0 {
                    return;
                }
            } else {
                if ix == 0 {
                    return;
                }
                ix -= 1;
            }
            tmx += tdx;
        } else {
            if d[1] > 0.0 {
                iy += 1;
                if iy >= n.1 {
                    return;
                }
            } else {
                if iy == 0 {
                    return;
                }
                iy -= 1;
            }
            tmy += tdy;
        }
        t_in = t_out;
    }
}

/// The ray's hit with the plane of one of a cell's two triangles (through `a`, normal
/// `n`), if it lies within `[lo, hi]` and on that triangle's side of the cell diagonal
/// (`upper`: `fy >= fx`, the (0,0)-(1,1)-(0,1) triangle). Deciding the side from the
/// hit's cell coordinates, with a tolerance, is watertight along the shared diagonal;
/// barycentric tests on each triangle (Möller-Trumbore) lose rays that hit the
/// diagonal, because their f32 error far from the origin exceeds any tight epsilon.
#[inline]
#[allow(clippy::too_many_arguments)]
fn ray_half_cell(
    o: Vector,
    d: Vector,
    a: Vector,
    n: Vector,
    res: f32,
    lo: f32,
    hi: f32,
    upper: bool,
) -> Option<f32> {
    const EPS: f32 = 1e-3;
    let denom = n.dot(d);
    if denom.abs() < 1e-12 {
        return None;
    }
    let t = n.dot(a - o) / denom;
    if !(t >= lo && t <= hi) {
        return None;
    }
    let fx = (o.x + d.x * t - a.x) / res;
    let fy = (o.y + d.y * t - a.y) / res;
    let inside = (-EPS..=1.0 + EPS).contains(&fx) && (-EPS..=1.0 + EPS).contains(&fy);
    let side = if upper {
        fy >= fx - EPS
    } else {
        fx >= fy - EPS
    };
    (inside && side).then_some(t)
}

impl TerrainRayCaster {
    pub fn new(terrain: Arc<Terrain>) -> Self {
        let (nx, ny) = terrain.grid_shape_xy();
        let (cx, cy) = (nx - 1, ny - 1);
        let (bx, by) = (cx.div_ceil(BLOCK), cy.div_ceil(BLOCK));
        let h = terrain.heights_m();
        let mut block_max = vec![f32::MIN; bx * by];
        for iy in 0..ny {
            for ix in 0..nx {
                let v = h[iy * nx + ix];
                // A node belongs to every block whose cells touch it.
                for jy in [iy.saturating_sub(1) / BLOCK, iy.min(cy - 1) / BLOCK] {
                    for jx in [ix.saturating_sub(1) / BLOCK, ix.min(cx - 1) / BLOCK] {
                        let m = &mut block_max[jy * bx + jx];
                        *m = m.max(v);
                    }
                }
            }
        }
        let min_height_m = h.iter().cloned().fold(f32::INFINITY, f32::min);
        let max_height_m = h.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
        let res = terrain.resolution_m();
        let mut max_slope = 0.0f32;
        for iy in 0..cy {
            for ix in 0..cx {
                let (h00, h10) = (h[iy * nx + ix], h[iy * nx + ix + 1]);
                let (h01, h11) = (h[(iy + 1) * nx + ix], h[(iy + 1) * nx + ix + 1]);
                // The two triangles of the (0,0)-(1,1) split: (a, b, c) and (a, c, e).
                let lower = (h10 - h00).hypot(h11 - h10);
                let upper = (h11 - h01).hypot(h01 - h00);
                max_slope = max_slope.max(lower.max(upper) / res);
            }
        }
        Self {
            terrain,
            blocks_xy: (bx, by),
            block_max,
            min_height_m,
            max_height_m,
            max_slope,
        }
    }

    /// The surface's largest slope (rise over run) over all triangles.
    pub fn max_slope(&self) -> f32 {
        self.max_slope
    }

    pub fn terrain(&self) -> &Arc<Terrain> {
        &self.terrain
    }

    /// First hit of `origin + t * dir` (t in units of |dir|) for t in [0, max_t]: the
    /// time of impact and the upward unit normal of the hit triangle.
    pub fn cast_ray(&self, origin: Vector, dir: Vector, max_t: f32) -> Option<(f32, Vector)> {
        self.cast_ray_from(origin, dir, 0.0, max_t).hit
    }

    /// Casts a fan of rays that share one origin, such as the channels of one LiDAR
    /// column, given from the highest elevation to the lowest; `out[k]` is
    /// `cast_ray(origin, dirs[k], max_t)`. Beams are walked from the lowest up, and
    /// each starts where the beam below it stopped being known to be free (see
    /// [`Self::warm_start_t`]), so one column costs about one walk across the map plus
    /// a few cells per beam instead of a walk per beam. Returns how many beams started
    /// past 0 (for tests and profiling).
    pub fn cast_fan(
        &self,
        origin: Vector,
        dirs: &[Vector],
        max_t: f32,
        out: &mut [Option<(f32, Vector)>],
    ) -> usize {
        assert_eq!(dirs.len(), out.len(), "one output per direction");
        let mut warm = 0;
        // The bound of `warm_start_t` holds only where the lower beam ran over the map.
        let inside = self.terrain.contains(origin.x, origin.y);
        let mut below: Option<(Vector, f32)> = None;
        for (&dir, slot) in dirs.iter().zip(out.iter_mut()).rev() {
            let t_start = match below {
                Some((a, free_t)) if inside => self.warm_start_t(a, free_t, dir),
                _ => 0.0,
            };
            warm += usize::from(t_start > 0.0);
            let walk = self.walk_clearance(origin, dir, t_start, max_t);
            *slot = walk.hit;
            below = Some((dir, walk.free_until_t));
        }
        warm
    }

    /// Where beam `b` may start, given that beam `a` from the same origin runs above
    /// the terrain over the map for t in [0, `a_free_t`). Parametrise both by the
    /// distance `s` along `a`'s horizontal direction `c`: `a` is at height
    /// `z0 + tau_a s` above `p + s c`, `b` at `z0 + tau_b s` above `p + s (c + lambda m)`
    /// (`m` the horizontal normal). The surface is `max_slope`-Lipschitz, so
    /// `h(b) <= h(a) + max_slope |lambda| s < z_a + max_slope |lambda| s <= z_b`
    /// whenever `tau_b - tau_a >= max_slope |lambda|`: `b` is free for the same `s`.
    /// A level sensor has `lambda = 0` (every column in one vertical plane); a tilted
    /// one fans its beams out sideways, and past a tilt of about
    /// `asin(1 / max_slope)` the bound fails and `b` starts from 0 (exact, slower).
    #[inline]
    fn warm_start_t(&self, a: Vector, a_free_t: f32, b: Vector) -> f32 {
        let a_h = (a.x * a.x + a.y * a.y).sqrt();
        if a_h < 1e-3 {
            return 0.0;
        }
        let (cx, cy) = (a.x / a_h, a.y / a_h);
        let b_c = b.x * cx + b.y * cy;
        if b_c < 1e-3 {
            return 0.0;
        }
        let lambda = (b.y * cx - b.x * cy) / b_c;
        let (tau_a, tau_b) = (a.z / a_h, b.z / b_c);
        if tau_b - tau_a < self.max_slope * lambda.abs() * 1.001 + 1e-6 {
            return 0.0;
        }
        // Back off a little so that f32 rounding of the two walks cannot skip a hit.
        let s = a_free_t * a_h;
        ((s - 1e-3 - 1e-5 * s) / b_c).max(0.0)
    }

    /// The ray's t-interval `(t0, t1)` over the map's box and the height range from
    /// `t_start` on, and how far it is known free over the map (`free_until_t`: where
    /// it leaves the box or its range); `Err(free_until_t)` where nothing is left.
    #[inline]
    fn clip(
        &self,
        origin: Vector,
        dir: Vector,
        t_start: f32,
        max_t: f32,
    ) -> std::result::Result<(f32, f32, f32), f32> {
        let t = &*self.terrain;
        let res = t.resolution_m();
        let [ox, oy] = t.origin_xy_m();
        let (nx, ny) = t.grid_shape_xy();
        let size = [(nx - 1) as f32 * res, (ny - 1) as f32 * res];
        let (mut t0, mut t1) = (t_start, max_t);
        let mut free_until_t = max_t;
        for (k, (pk, dk, lo, hi)) in [
            (origin.x - ox, dir.x, 0.0, size[0]),
            (origin.y - oy, dir.y, 0.0, size[1]),
            (
                origin.z,
                dir.z,
                self.min_height_m - 0.01,
                self.max_height_m + 0.01,
            ),
        ]
        .into_iter()
        .enumerate()
        {
            if dk == 0.0 {
                if pk < lo || pk > hi {
                    // Off the map: nothing known; above or below the heights: free.
                    return Err(if k == 2 { free_until_t } else { 0.0 });
                }
            } else {
                let (a, b) = ((lo - pk) / dk, (hi - pk) / dk);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
            if k == 1 {
                free_until_t = t1;
            }
        }
        if t0 > t1 {
            return Err(free_until_t);
        }
        Ok((t0, t1, free_until_t))
    }

    /// The walk of [`Self::cast_fan`]: the same block skip and cell DDA as
    /// [`Self::cast_ray`], but instead of intersecting each cell's two triangle
    /// planes it follows the ray's clearance `g(t) = z(t) - h(t)` above the surface,
    /// which is linear on each piece of the ray over one triangle (a cell splits at
    /// its diagonal into at most two pieces). `g` is evaluated once per piece end and
    /// carried into the next piece, so no sign change can fall between two cells or
    /// onto a diagonal; the hit is the first piece whose end has `g <= 0`, at the
    /// linear root of `g` on it.
    pub fn walk_clearance(&self, origin: Vector, dir: Vector, t_start: f32, max_t: f32) -> RayWalk {
        let (t0, t1, free_until_t) = match self.clip(origin, dir, t_start, max_t) {
            Ok(v) => v,
            Err(free_until_t) => {
                return RayWalk {
                    hit: None,
                    free_until_t,
                }
            }
        };
        let t = &*self.terrain;
        let res = t.resolution_m();
        let inv_res = 1.0 / res;
        let [ox, oy] = t.origin_xy_m();
        let (nx, ny) = t.grid_shape_xy();
        // Grid coordinates in cells; t stays in units of |dir|.
        let p = [(origin.x - ox) * inv_res, (origin.y - oy) * inv_res];
        let d = [dir.x * inv_res, dir.y * inv_res];
        let h = t.heights_m();
        let z_lo = |a: f32, b: f32| (origin.z + dir.z * a).min(origin.z + dir.z * b);
        let mut best: Option<(f32, Vector)> = None;
        // Clearance at the end of the last piece walked; NaN after a skip.
        let mut g_prev = f32::NAN;
        dda(
            p,
            d,
            BLOCK as f32,
            self.blocks_xy,
            t0,
            t1,
            |bx, by, tb0, tb1| {
                if z_lo(tb0, tb1) > self.block_max[by * self.blocks_xy.0 + bx] + 1e-4 {
                    g_prev = f32::NAN;
                    return false;
                }
                dda(p, d, 1.0, (nx - 1, ny - 1), tb0, tb1, |ix, iy, tc0, tc1| {
                    let k = iy * nx + ix;
                    let (h00, h10, h01, h11) = (h[k], h[k + 1], h[k + nx], h[k + nx + 1]);
                    if z_lo(tc0, tc1) > h00.max(h10).max(h01).max(h11) + 1e-4 {
                        g_prev = f32::NAN;
                        return false;
                    }
                    let (cx, cy) = (p[0] - ix as f32, p[1] - iy as f32);
                    // Triangle (a, b, c) where fx >= fy, (a, c, e) where fy >= fx: the
                    // height is h00 + sx fx + sy fy with these per-cell slopes.
                    let lower = (h10 - h00, h11 - h10);
                    let upper = (h11 - h01, h01 - h00);
                    let g = |t: f32, (sx, sy): (f32, f32)| {
                        origin.z + dir.z * t - (h00 + sx * (cx + d[0] * t) + sy * (cy + d[1] * t))
                    };
                    // fx - fy along the ray is e0 + de (t - tc0).
                    let de = d[0] - d[1];
                    let e0 = cx + d[0] * tc0 - (cy + d[1] * tc0);
                    let td = if de != 0.0 { tc0 - e0 / de } else { f32::NAN };
                    let mid = |a: f32, b: f32| e0 + de * (0.5 * (a + b) - tc0) >= 0.0;
                    let mut pieces = [(tc0, tc1, mid(tc0, tc1)); 2];
                    let mut count = 1;
                    if td > tc0 && td < tc1 {
                        pieces = [(tc0, td, mid(tc0, td)), (td, tc1, mid(td, tc1))];
                        count = 2;
                    }
                    for &(ta, tb, is_lower) in &pieces[..count] {
                        let slopes = if is_lower { lower } else { upper };
                        let ga = if g_prev.is_nan() {
                            g(ta, slopes)
                        } else {
                            g_prev
                        };
                        let gb = g(tb, slopes);
                        if ga <= 0.0 || gb <= 0.0 {
                            let toi = if ga <= 0.0 {
                                ta
                            } else {
                                ta + (tb - ta) * (ga / (ga - gb))
                            };
                            let (sx, sy) = slopes;
                            let n = Vector::new(-sx * inv_res, -sy * inv_res, 1.0);
                            best = Some((toi, n.normalize()));
                            return true;
                        }
                        g_prev = gb;
                    }
                    false
                });
                best.is_some()
            },
        );
        match best {
            Some((toi, _)) => RayWalk {
                hit: best,
                free_until_t: toi,
            },
            None => RayWalk {
                hit: None,
                free_until_t,
            },
        }
    }

    /// [`Self::cast_ray`] for t in [`t_start`, `max_t`], for a caller that knows the
    /// ray is free before `t_start`.
    pub fn cast_ray_from(&self, origin: Vector, dir: Vector, t_start: f32, max_t: f32) -> RayWalk {
        let (t0, t1, free_until_t) = match self.clip(origin, dir, t_start, max_t) {
            Ok(v) => v,
            Err(free_until_t) => {
                return RayWalk {
                    hit: None,
                    free_until_t,
                }
            }
        };
        let missed = |free_until_t: f32| RayWalk {
            hit: None,
            free_until_t,
        };
        let t = &*self.terrain;
        let res = t.resolution_m();
        let [ox, oy] = t.origin_xy_m();
        let (nx, ny) = t.grid_shape_xy();
        let p = [origin.x - ox, origin.y - oy];
        let d = [dir.x, dir.y];
        let h = t.heights_m();
        let node = |ix: usize, iy: usize| h[iy * nx + ix];
        let z_lo = |a: f32, b: f32| (origin.z + dir.z * a).min(origin.z + dir.z * b);
        let mut best: Option<(f32, Vector)> = None;
        dda(
            p,
            d,
            res * BLOCK as f32,
            self.blocks_xy,
            t0,
            t1,
            |bx, by, tb0, tb1| {
                if z_lo(tb0, tb1) > self.block_max[by * self.blocks_xy.0 + bx] + 1e-4 {
                    return false;
                }
                dda(p, d, res, (nx - 1, ny - 1), tb0, tb1, |ix, iy, tc0, tc1| {
                    let (h00, h10, h01, h11) = (
                        node(ix, iy),
                        node(ix + 1, iy),
                        node(ix, iy + 1),
                        node(ix + 1, iy + 1),
                    );
                    if z_lo(tc0, tc1) > h00.max(h10).max(h01).max(h11) + 1e-4 {
                        return false;
                    }
                    let x0 = ox + ix as f32 * res;
                    let y0 = oy + iy as f32 * res;
                    let a = Vector::new(x0, y0, h00);
                    let b = Vector::new(x0 + res, y0, h10);
                    let c = Vector::new(x0 + res, y0 + res, h11);
                    let e = Vector::new(x0, y0 + res, h01);
                    let eps = 1e-4 * (1.0 + tc1);
                    let (lo, hi) = ((tc0 - eps).max(0.0), tc1 + eps);
                    let n_abc = (b - a).cross(c - a);
                    let n_ace = (c - a).cross(e - a);
                    let t_abc = ray_half_cell(origin, dir, a, n_abc, res, lo, hi, false);
                    let t_ace = ray_half_cell(origin, dir, a, n_ace, res, lo, hi, true);
                    let hit = match (t_abc, t_ace) {
                        (Some(t1), Some(t2)) if t2 < t1 => Some((t2, n_ace)),
                        (Some(t1), _) => Some((t1, n_abc)),
                        (None, Some(t2)) => Some((t2, n_ace)),
                        (None, None) => None,
                    };
                    match hit {
                        Some((toi, n)) => {
                            best = Some((toi, n.normalize()));
                            true
                        }
                        None => false,
                    }
                });
                best.is_some()
            },
        );
        match best {
            Some((toi, _)) => RayWalk {
                hit: best,
                free_until_t: toi,
            },
            None => missed(free_until_t),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::collider::TerrainShape;
    use crate::terrain::{Bump, BumpShape, TerrainSpec};

    #[test]
    fn agrees_with_parry_on_a_bumpy_terrain() {
        let spec = TerrainSpec {
            undulation_amplitude_m: 0.4,
            undulation_wavelength_m: 6.0,
            bumps: vec![Bump {
                shape: BumpShape::Rock {
                    height_m: 0.5,
                    radius_m: 0.6,
                },
                center_xy_m: [4.0, 1.0],
                yaw_rad: 0.0,
            }],
            ..TerrainSpec::flat([70.0, 50.0], 0.1)
        };
        let terrain = Arc::new(Terrain::generate(&spec, 3).unwrap());
        let parry = TerrainShape::from_terrain(&terrain);
        let fast = TerrainRayCaster::new(terrain.clone());
        let mut grazing = 0;
        let origin = Vector::new(0.3, -0.7, 1.8);
        let (mut both, mut n) = (0, 0);
        for k in 0..4000 {
            let az = k as f32 * 0.0123;
            let el = -0.4 + 0.45 * ((k * 7919) % 1000) as f32 / 1000.0;
            let d = Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let a = parry.cast_ray(origin, d, 60.0);
            let b = fast.cast_ray(origin, d, 60.0);
            n += 1;
            match (a, b) {
                (Some((ta, na)), Some((tb, nb))) => {
                    // Same surface up to parry's choice of cell diagonal.
                    // Both must lie on the surface; they may differ only where a ray
                    // grazes a crest, where parry's other cell diagonal decides.
                    let pb = origin + d * tb;
                    assert!(
                        (pb.z - terrain.height_at(pb.x, pb.y)).abs() < 0.02,
                        "ray {k}: {pb:?}"
                    );
                    if (ta - tb).abs() >= 0.02 + 0.002 * ta {
                        grazing += 1;
                        continue;
                    }
                    // Normals may belong to the two different triangles of one cell.
                    assert!(
                        nb.z > 0.0 && na.dot(nb) > 0.0 && (nb.length() - 1.0).abs() < 1e-4,
                        "ray {k}: normals {na:?} {nb:?}"
                    );
                    both += 1;
                }
                (None, None) => {}
                (a, b) => {
                    // Grazing rays at the range limit may differ; nothing else.
                    let t = a.or(b).unwrap().0;
                    assert!(t > 59.0, "ray {k}: parry {a:?} fast {b:?}");
                }
            }
        }
        assert!(both > n / 2, "{both} of {n} hit");
        assert!(
            grazing * 100 < both,
            "{grazing} grazing disagreements of {both}"
        );
    }

    #[test]
    fn vertical_and_outside_rays() {
        let terrain =
            Arc::new(Terrain::generate(&TerrainSpec::flat([10.0, 10.0], 0.1), 0).unwrap());
        let c = TerrainRayCaster::new(terrain);
        let (t, n) = c
            .cast_ray(
                Vector::new(1.23, -2.34, 3.0),
                Vector::new(0.0, 0.0, -1.0),
                10.0,
            )
            .unwrap();
        assert!((t - 3.0).abs() < 1e-5 && (n.z - 1.0).abs() < 1e-6);
        assert!(c
            .cast_ray(
                Vector::new(50.0, 0.0, 3.0),
                Vector::new(0.0, 0.0, -1.0),
                10.0
            )
            .is_none());
        assert!(c
            .cast_ray(Vector::new(0.0, 0.0, 3.0), Vector::new(0.0, 0.0, 1.0), 10.0)
            .is_none());
        assert!(c
            .cast_ray(Vector::new(0.0, 0.0, 3.0), Vector::new(0.0, 0.0, -1.0), 2.0)
            .is_none());
    }
}

#[cfg(test)]
mod diagonal_tests {
    use super::*;
    use crate::terrain::TerrainSpec;

    /// Rays that hit a cell's diagonal far from the sensor were lost by per-triangle
    /// barycentric tests; on a flat plane every downward ray must return its range.
    #[test]
    fn no_ray_is_lost_on_a_cell_diagonal() {
        let spec = TerrainSpec {
            origin_xy_m: Some([-10.0, -20.0]),
            ..TerrainSpec::flat([200.0, 40.0], 0.2)
        };
        let c = TerrainRayCaster::new(Arc::new(Terrain::generate(&spec, 0).unwrap()));
        let o = Vector::new(3.0, -2.0, 1.9);
        let mut checked = 0;
        for k in 0..20_000 {
            let az = k as f32 * 0.000_314_159 * 20.0;
            let el = -0.05 - 0.3 * ((k * 7919) % 1000) as f32 / 1000.0;
            let d = Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let expected = 1.9 / (-el).sin();
            let hit = o + d * expected;
            if expected > 99.0 || hit.y.abs() > 19.9 || hit.x < -9.9 {
                continue;
            }
            let (t, n) = c
                .cast_ray(o, d, 100.0)
                .unwrap_or_else(|| panic!("ray {k} lost"));
            assert!(
                (t - expected).abs() < 1e-3 * expected,
                "ray {k}: {t} vs {expected}"
            );
            assert!((n.z - 1.0).abs() < 1e-5);
            checked += 1;
        }
        assert!(checked > 10_000);
        // The ray found by the Python flat-plane test: it hits cell (24, 54) on its
        // diagonal.
        let d = Vector::new(-0.740_763_4, -0.648_479_4, -0.175_339_64);
        assert!(c.cast_ray(o, d, 100.0).is_some());
    }
}

#[cfg(test)]
mod fan_tests {
    use super::*;
    use crate::rng::Stream;
    use crate::scenario;
    use crate::terrain::{BankSpec, Bump, BumpShape, RoughPatchSpec, TerrainSpec};
    use rapier3d::math::{Pose, Rotation};

    /// One OS1-128 column's world directions, channels top to bottom.
    fn column(col: usize, rot: Rotation) -> Vec<Vector> {
        let az = std::f32::consts::TAU * col as f32 / 1024.0;
        let fov = 45f32.to_radians();
        (0..128)
            .map(|ch| {
                let el = fov / 2.0 - fov * ch as f32 / 127.0;
                rot * Vector::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin())
            })
            .collect()
    }

    fn random_terrain(seed: u64) -> Terrain {
        let mut r = Stream::new(seed, 99);
        let shapes = [
            BumpShape::Rock {
                height_m: 0.6,
                radius_m: 0.5,
            },
            BumpShape::GaussianMound {
                height_m: 1.0,
                sigma_m: 1.5,
            },
            BumpShape::Pothole {
                depth_m: 0.3,
                radius_m: 1.0,
            },
        ];
        let bumps = (0..12)
            .map(|k| Bump {
                shape: shapes[k % shapes.len()],
                center_xy_m: [r.uniform(-25.0, 25.0), r.uniform(-15.0, 15.0)],
                yaw_rad: r.uniform(0.0, 3.0),
            })
            .collect();
        let spec = TerrainSpec {
            origin_xy_m: Some([-30.0, -20.0]),
            undulation_amplitude_m: r.uniform(0.0, 0.8),
            undulation_wavelength_m: r.uniform(4.0, 20.0),
            slope_xy: [r.uniform(-0.1, 0.1), r.uniform(-0.1, 0.1)],
            bumps,
            rough_patches: Some(RoughPatchSpec {
                count: 10,
                amplitude_range_m: [0.02, 0.1],
                wavelength_range_m: [0.3, 2.0],
                radius_range_m: [2.0, 6.0],
            }),
            bank: seed.is_multiple_of(2).then_some(BankSpec {
                width_m: 3.0,
                height_m: 3.0,
            }),
            ..TerrainSpec::flat([60.0, 40.0], if seed.is_multiple_of(3) { 0.2 } else { 0.1 })
        };
        Terrain::generate(&spec, seed).unwrap()
    }

    /// Height of the triangulated surface (the (0,0)-(1,1) split), written out
    /// independently of both casters.
    fn surface_height(t: &Terrain, x: f32, y: f32) -> f32 {
        let [ox, oy] = t.origin_xy_m();
        let (nx, _) = t.grid_shape_xy();
        let (gx, gy) = ((x - ox) / t.resolution_m(), (y - oy) / t.resolution_m());
        let (ix, iy) = (gx.floor() as usize, gy.floor() as usize);
        let (fx, fy) = (gx - ix as f32, gy - iy as f32);
        let h = |i: usize, j: usize| t.heights_m()[(iy + j) * nx + ix + i];
        if fx >= fy {
            h(0, 0) + (h(1, 0) - h(0, 0)) * fx + (h(1, 1) - h(1, 0)) * fy
        } else {
            h(0, 0) + (h(1, 1) - h(0, 1)) * fx + (h(0, 1) - h(0, 0)) * fy
        }
    }

    /// Casts every `step`-th column of a sweep from `pose` with the fan and with the
    /// independent triangle-plane caster; returns (rays, hits, warm-started rays).
    /// Every fan hit must lie on the surface (1e-3 m) and agree with the plane
    /// caster's range within 1e-3 m. The one allowed disagreement is a grazing ray:
    /// the plane caster accepts hits up to ~1e-4 m above the surface (its
    /// tolerances), the fan follows the exact clearance; then the earlier of the two
    /// must be within 1e-3 m of the surface, and such rays must stay under 0.1 %.
    /// Normals may be the neighbouring triangle's where a hit lies on a cell edge,
    /// so only 99 % must match.
    fn compare(c: &TerrainRayCaster, pose: Pose, step: usize, max_t: f32) -> (usize, usize, usize) {
        let (mut rays, mut hits, mut warm, mut same_normal, mut grazing) = (0, 0, 0, 0, 0);
        let o = pose.translation;
        let clearance = |d: Vector, t: f32| {
            let q = o + d * t;
            q.z - surface_height(c.terrain(), q.x, q.y)
        };
        let mut out = vec![None; 128];
        for col in (0..1024).step_by(step) {
            let dirs = column(col, pose.rotation);
            warm += c.cast_fan(o, &dirs, max_t, &mut out);
            for (ch, (&d, fan)) in dirs.iter().zip(&out).enumerate() {
                let single = c.cast_ray(o, d, max_t);
                let at =
                    format!("{pose:?} column {col} channel {ch}: fan {fan:?} vs ray {single:?}");
                if let Some((ta, na)) = fan {
                    assert!(
                        clearance(d, *ta).abs() < 1e-3,
                        "{at}: fan hit off the surface"
                    );
                    assert!(na.z > 0.0 && (na.length() - 1.0).abs() < 1e-4, "{at}");
                }
                match (fan, single) {
                    (None, None) => {}
                    (Some((ta, na)), Some((tb, nb))) if (ta - tb).abs() <= 1e-3 => {
                        hits += 1;
                        same_normal += usize::from((*na - nb).length() < 1e-4);
                    }
                    (a, b) => {
                        let early = a
                            .map_or(f32::INFINITY, |h| h.0)
                            .min(b.map_or(f32::INFINITY, |h| h.0));
                        assert!(clearance(d, early).abs() < 1e-3, "{at}: not a grazing ray");
                        grazing += 1;
                    }
                }
                rays += 1;
            }
        }
        assert!(
            same_normal * 100 >= hits * 99,
            "{same_normal} of {hits} normals match"
        );
        assert!(grazing * 1000 < rays, "{grazing} grazing rays of {rays}");
        (rays, hits, warm)
    }

    fn pose_over(t: &Terrain, r: &mut Stream, max_tilt_rad: f32) -> Pose {
        let (x, y) = (r.uniform(-25.0, 25.0), r.uniform(-15.0, 15.0));
        let z = t.height_at(x, y) + r.uniform(0.5, 3.0);
        let rot = Rotation::from_rotation_z(r.uniform(-3.1, 3.1))
            * Rotation::from_rotation_y(r.uniform(-max_tilt_rad, max_tilt_rad))
            * Rotation::from_rotation_x(r.uniform(-max_tilt_rad, max_tilt_rad));
        Pose::from_parts(Vector::new(x, y, z), rot)
    }

    /// The column-coherent fan returns exactly what independent rays return, on random
    /// terrains (banks, rocks, potholes, rough patches, 0.1 and 0.2 m grids) and random
    /// level and tilted poses, including tilts past the warm-start bound (cold path).
    #[test]
    fn fan_equals_independent_rays_on_random_terrains_and_poses() {
        let (mut rays, mut hits, mut warm) = (0, 0, 0);
        for seed in 0..6 {
            let c = TerrainRayCaster::new(Arc::new(random_terrain(seed)));
            let mut r = Stream::new(seed, 7);
            for k in 0..6 {
                let tilt = [0.0, 0.03, 0.1, 0.3, 0.6, 1.2][k];
                let pose = pose_over(c.terrain(), &mut r, tilt);
                let (n, h, w) = compare(&c, pose, 23, [100.0, 20.0][k % 2]);
                rays += n;
                hits += h;
                warm += w;
            }
        }
        assert!(hits > rays / 3, "{hits} hits of {rays}");
        assert!(warm > rays / 2, "{warm} warm of {rays}");
    }

    /// On the Q2 course a level sensor warm-starts every beam but the lowest of each
    /// column, and small roll and pitch keep almost all of them warm.
    #[test]
    fn fan_stays_warm_when_level_and_gently_tilted_on_q2() {
        let s = scenario::q2();
        let c = TerrainRayCaster::new(Arc::new(Terrain::generate(&s.terrain, 1).unwrap()));
        let level = Pose::from_parts(Vector::new(50.0, 0.0, 1.9), Rotation::from_rotation_z(0.3));
        let (rays, _, warm) = compare(&c, level, 7, 100.0);
        assert_eq!(warm, rays - rays / 128, "max slope {}", c.max_slope());
        let tilted = Pose::from_parts(
            Vector::new(80.0, 2.0, 1.9),
            Rotation::from_rotation_z(-0.2)
                * Rotation::from_rotation_y(0.05)
                * Rotation::from_rotation_x(-0.04),
        );
        let (rays, _, warm) = compare(&c, tilted, 7, 100.0);
        assert!(
            warm * 10 > rays * 9,
            "{warm} of {rays}, max slope {}",
            c.max_slope()
        );
    }
}
