//! A fast ray caster for the terrain heightfield: a 2-D DDA over 16 x 16-cell blocks
//! that skips every block whose maximum height lies below the ray, then a DDA over
//! the cells of the remaining blocks with an exact test against the cell's two
//! triangles (split along the (0,0)-(1,1) diagonal). Parry's heightfield cast visits
//! every cell under the ray, which costs ~1000 triangle tests for a grazing 100 m
//! LiDAR ray on a 0.1 m grid; the block skip removes almost all of them.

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
    let mut ix = ((start[0] / cell).floor().max(0.0) as usize).min(n.0 - 1);
    let mut iy = ((start[1] / cell).floor().max(0.0) as usize).min(n.1 - 1);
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
        Self {
            terrain,
            blocks_xy: (bx, by),
            block_max,
            min_height_m,
            max_height_m,
        }
    }

    pub fn terrain(&self) -> &Arc<Terrain> {
        &self.terrain
    }

    /// First hit of `origin + t * dir` (t in units of |dir|) for t in [0, max_t]: the
    /// time of impact and the upward unit normal of the hit triangle.
    pub fn cast_ray(&self, origin: Vector, dir: Vector, max_t: f32) -> Option<(f32, Vector)> {
        let t = &*self.terrain;
        let res = t.resolution_m();
        let [ox, oy] = t.origin_xy_m();
        let (nx, ny) = t.grid_shape_xy();
        let size = [(nx - 1) as f32 * res, (ny - 1) as f32 * res];
        let p = [origin.x - ox, origin.y - oy];
        let d = [dir.x, dir.y];
        // Clip to the map's box in x, y and to the height range in z.
        let (mut t0, mut t1) = (0.0f32, max_t);
        for (pk, dk, lo, hi) in [
            (p[0], d[0], 0.0, size[0]),
            (p[1], d[1], 0.0, size[1]),
            (
                origin.z,
                dir.z,
                self.min_height_m - 0.01,
                self.max_height_m + 0.01,
            ),
        ] {
            if dk == 0.0 {
                if pk < lo || pk > hi {
                    return None;
                }
            } else {
                let (a, b) = ((lo - pk) / dk, (hi - pk) / dk);
                t0 = t0.max(a.min(b));
                t1 = t1.min(a.max(b));
            }
        }
        if t0 > t1 {
            return None;
        }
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
        best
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
            origin_xy_m: [-10.0, -20.0],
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
