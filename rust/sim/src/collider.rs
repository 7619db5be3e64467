//! The terrain as a parry heightfield placed in the z-up world.
//!
//! Parry's heightfield is Y-up and centred: its array row `i` runs along local z, its
//! column `j` along local x, heights along local y, stored column-major. The cyclic
//! rotation local (x, y, z) -> world (y, z, x) (120 degrees about (1, 1, 1)) maps the
//! heights onto world z, rows onto world x and columns onto world y, so our row-major
//! `(ny, nx)` grid is exactly parry's column-major `(nrows = nx, ncols = ny)` buffer:
//! no copy reordering, no mirror.

use rapier3d::math::{Pose, Rotation, Vector};
use rapier3d::parry::query::{Ray, RayCast};
use rapier3d::parry::shape::HeightField;
use rapier3d::parry::utils::Array2;

use crate::terrain::Terrain;

/// Rotation taking parry's heightfield frame to the world.
pub fn world_from_heightfield_rotation() -> Rotation {
    Rotation::from_xyzw(0.5, 0.5, 0.5, 0.5)
}

/// The terrain's heightfield shape and its world pose. `Sync`: share it across rayon
/// workers and cast rays against it directly.
#[derive(Debug, Clone)]
pub struct TerrainShape {
    pub heightfield: HeightField,
    pub world_from_heightfield: Pose,
}

impl TerrainShape {
    pub fn from_terrain(terrain: &Terrain) -> Self {
        let (nx, ny) = terrain.grid_shape_xy();
        let res = terrain.resolution_m();
        let size_x = (nx - 1) as f32 * res;
        let size_y = (ny - 1) as f32 * res;
        let heights = Array2::new(nx, ny, terrain.heights_m().to_vec());
        let heightfield = HeightField::new(heights, Vector::new(size_y, 1.0, size_x));
        let [ox, oy] = terrain.origin_xy_m();
        let center = Vector::new(ox + size_x / 2.0, oy + size_y / 2.0, 0.0);
        Self {
            heightfield,
            world_from_heightfield: Pose::from_parts(center, world_from_heightfield_rotation()),
        }
    }

    /// First hit of the ray `origin + t * dir` (t in units of |dir|) within
    /// `max_toi`: the time of impact and the world-frame surface normal.
    #[inline]
    pub fn cast_ray(&self, origin: Vector, dir: Vector, max_toi: f32) -> Option<(f32, Vector)> {
        let ray = Ray::new(origin, dir);
        self.heightfield
            .cast_ray_and_get_normal(&self.world_from_heightfield, &ray, max_toi, true)
            .map(|hit| (hit.time_of_impact, hit.normal))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::{ClassProperties, TerrainSpec};

    #[test]
    fn rotation_is_the_axis_cycle() {
        let r = world_from_heightfield_rotation();
        let close = |a: Vector, b: Vector| (a - b).length() < 1e-6;
        assert!(close(r * Vector::X, Vector::Y));
        assert!(close(r * Vector::Y, Vector::Z));
        assert!(close(r * Vector::Z, Vector::X));
    }

    /// Vertical rays hit the collider exactly at the grid heights, on an asymmetric
    /// grid: catches any swap or mirror of the axes.
    #[test]
    fn collider_heights_match_the_grid_nodes() {
        let (nx, ny) = (7, 4);
        let heights: Vec<f32> = (0..nx * ny)
            .map(|k| {
                let (ix, iy) = (k % nx, k / nx);
                0.1 * ix as f32 + 0.37 * iy as f32 + 0.05 * (ix * iy) as f32
            })
            .collect();
        let t = Terrain::from_grid(
            heights,
            vec![0; nx * ny],
            vec![ClassProperties::ideal()],
            (nx, ny),
            0.5,
            [10.0, -3.0],
            0,
        )
        .unwrap();
        let shape = TerrainShape::from_terrain(&t);
        for iy in 0..ny {
            for ix in 0..nx {
                // Nudge inside the map so the edge nodes are hit too.
                let x = 10.0 + 0.5 * ix as f32 + if ix == nx - 1 { -1e-3 } else { 1e-3 };
                let y = -3.0 + 0.5 * iy as f32 + if iy == ny - 1 { -1e-3 } else { 1e-3 };
                let (toi, n) = shape
                    .cast_ray(Vector::new(x, y, 10.0), Vector::new(0.0, 0.0, -1.0), 100.0)
                    .expect("vertical ray must hit");
                let z = 10.0 - toi;
                assert!(
                    (z - t.height_at(x, y)).abs() < 2e-3,
                    "node ({ix},{iy}): {z}"
                );
                assert!(n.z > 0.0, "normal must point up, got {n:?}");
            }
        }
        // Outside the map: no hit.
        assert!(shape
            .cast_ray(
                Vector::new(0.0, 0.0, 10.0),
                Vector::new(0.0, 0.0, -1.0),
                100.0
            )
            .is_none());
    }

    #[test]
    fn flat_spec_collider_is_flat() {
        let t = Terrain::generate(&TerrainSpec::flat([20.0, 10.0], 0.5), 0).unwrap();
        let s = TerrainShape::from_terrain(&t);
        let (toi, _) = s
            .cast_ray(
                Vector::new(3.3, -2.2, 2.0),
                Vector::new(0.0, 0.0, -1.0),
                10.0,
            )
            .unwrap();
        assert!((toi - 2.0).abs() < 1e-5);
    }
}
