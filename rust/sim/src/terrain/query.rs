//! Queries of a generated terrain: its grid and arrays, bilinear heights and
//! normals, class lookups and the sub-grid micro-roughness.

use super::{streams, ClassProperties, Terrain};
use crate::rng;

impl Terrain {
    /// Grid nodes along x and y.
    pub fn grid_shape_xy(&self) -> (usize, usize) {
        (self.nx, self.ny)
    }

    pub fn resolution_m(&self) -> f32 {
        self.resolution_m
    }

    pub fn origin_xy_m(&self) -> [f32; 2] {
        self.origin_xy_m
    }

    /// The map's max corner (x, y).
    pub fn max_xy_m(&self) -> [f32; 2] {
        [
            self.origin_xy_m[0] + (self.nx - 1) as f32 * self.resolution_m,
            self.origin_xy_m[1] + (self.ny - 1) as f32 * self.resolution_m,
        ]
    }

    /// Row-major `(ny, nx)` heights, metres: the export of the height grid.
    pub fn heights_m(&self) -> &[f32] {
        &self.heights_m
    }

    /// Row-major `(ny, nx)` class ids, indices into [`Terrain::classes`].
    pub fn class_ids(&self) -> &[u8] {
        &self.class_ids
    }

    pub fn classes(&self) -> &[ClassProperties] {
        &self.classes
    }

    pub fn seed(&self) -> u64 {
        self.seed
    }

    pub fn contains(&self, x_m: f32, y_m: f32) -> bool {
        let [x1, y1] = self.max_xy_m();
        x_m >= self.origin_xy_m[0] && x_m <= x1 && y_m >= self.origin_xy_m[1] && y_m <= y1
    }

    /// Continuous grid coordinates, clamped onto the map.
    fn grid_coords(&self, x_m: f32, y_m: f32) -> (usize, usize, f32, f32) {
        let gx = ((x_m - self.origin_xy_m[0]) / self.resolution_m).clamp(0.0, (self.nx - 1) as f32);
        let gy = ((y_m - self.origin_xy_m[1]) / self.resolution_m).clamp(0.0, (self.ny - 1) as f32);
        let ix = (gx as usize).min(self.nx - 2);
        let iy = (gy as usize).min(self.ny - 2);
        (ix, iy, gx - ix as f32, gy - iy as f32)
    }

    #[inline]
    fn h(&self, ix: usize, iy: usize) -> f32 {
        self.heights_m[iy * self.nx + ix]
    }

    /// Bilinear height, metres; outside the map the edge value is held.
    pub fn height_at(&self, x_m: f32, y_m: f32) -> f32 {
        let (ix, iy, fx, fy) = self.grid_coords(x_m, y_m);
        let h00 = self.h(ix, iy);
        let h10 = self.h(ix + 1, iy);
        let h01 = self.h(ix, iy + 1);
        let h11 = self.h(ix + 1, iy + 1);
        let a = h00 + (h10 - h00) * fx;
        let b = h01 + (h11 - h01) * fx;
        a + (b - a) * fy
    }

    /// Unit upward normal of the bilinear surface.
    pub fn normal_at(&self, x_m: f32, y_m: f32) -> [f32; 3] {
        let (ix, iy, fx, fy) = self.grid_coords(x_m, y_m);
        let h00 = self.h(ix, iy);
        let h10 = self.h(ix + 1, iy);
        let h01 = self.h(ix, iy + 1);
        let h11 = self.h(ix + 1, iy + 1);
        let dhdx = ((h10 - h00) * (1.0 - fy) + (h11 - h01) * fy) / self.resolution_m;
        let dhdy = ((h01 - h00) * (1.0 - fx) + (h11 - h10) * fx) / self.resolution_m;
        let inv = 1.0 / (1.0 + dhdx * dhdx + dhdy * dhdy).sqrt();
        [-dhdx * inv, -dhdy * inv, inv]
    }

    /// Class id of the nearest grid node.
    pub fn class_at(&self, x_m: f32, y_m: f32) -> u8 {
        let (ix, iy, fx, fy) = self.grid_coords(x_m, y_m);
        let ix = if fx >= 0.5 { ix + 1 } else { ix };
        let iy = if fy >= 0.5 { iy + 1 } else { iy };
        self.class_ids[iy * self.nx + ix]
    }

    pub fn class_properties_at(&self, x_m: f32, y_m: f32) -> &ClassProperties {
        &self.classes[self.class_at(x_m, y_m) as usize]
    }

    /// Sub-grid road roughness at a point, metres: smooth value noise on a lattice of
    /// the class's wavelength, amplitude `micro_roughness_m`. Not part of the collider;
    /// the vehicle feels it through its suspension.
    pub fn micro_height_at(&self, x_m: f32, y_m: f32) -> f32 {
        let id = self.class_at(x_m, y_m);
        let class = &self.classes[id as usize];
        if class.micro_roughness_m == 0.0 {
            return 0.0;
        }
        class.micro_roughness_m
            * value_noise(
                self.seed,
                streams::MICRO + ((id as u64) << 8),
                x_m / class.micro_wavelength_m,
                y_m / class.micro_wavelength_m,
            )
    }
}

/// Smooth 2-D value noise in [-1, 1] on the unit lattice.
fn value_noise(seed: u64, stream: u64, x: f32, y: f32) -> f32 {
    let fx = x.floor();
    let fy = y.floor();
    let (tx, ty) = (x - fx, y - fy);
    let (ix, iy) = (fx as i64, fy as i64);
    let corner = |dx: i64, dy: i64| {
        let key = ((ix + dx) as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ ((iy + dy) as u64);
        2.0 * rng::unit_f32(rng::bits(seed, stream, key)) - 1.0
    };
    let sx = tx * tx * (3.0 - 2.0 * tx);
    let sy = ty * ty * (3.0 - 2.0 * ty);
    let a = corner(0, 0) + (corner(1, 0) - corner(0, 0)) * sx;
    let b = corner(0, 1) + (corner(1, 1) - corner(0, 1)) * sx;
    a + (b - a) * sy
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::terrain::TerrainSpec;

    #[test]
    fn bilinear_height_and_normal_on_a_plane() {
        let spec = TerrainSpec {
            slope_xy: [0.1, -0.2],
            ..TerrainSpec::flat([10.0, 10.0], 0.25)
        };
        let t = Terrain::generate(&spec, 0).unwrap();
        for &(x, y) in &[(0.0, 0.0), (1.13, -2.71), (3.3, 4.4)] {
            assert!((t.height_at(x, y) - (0.1 * x - 0.2 * y)).abs() < 1e-5);
            let n = t.normal_at(x, y);
            let norm = (1.0f32 + 0.01 + 0.04).sqrt();
            assert!((n[0] + 0.1 / norm).abs() < 1e-5);
            assert!((n[1] - 0.2 / norm).abs() < 1e-5);
            assert!((n[2] - 1.0 / norm).abs() < 1e-5);
        }
    }

    #[test]
    fn micro_roughness_is_bounded_and_class_dependent() {
        let mut classes = vec![ClassProperties::ideal(); 2];
        classes[1].micro_roughness_m = 0.02;
        classes[1].micro_wavelength_m = 0.2;
        let (nx, ny) = (11, 11);
        let ids: Vec<u8> = (0..nx * ny).map(|i| u8::from(i % nx >= 5)).collect();
        let t = Terrain::from_grid(
            vec![0.0; nx * ny],
            ids,
            classes,
            (nx, ny),
            1.0,
            [0.0, 0.0],
            3,
        )
        .unwrap();
        assert_eq!(t.micro_height_at(1.0, 5.0), 0.0);
        let samples: Vec<f32> = (0..200)
            .map(|i| t.micro_height_at(8.0 + i as f32 * 0.01, 5.0))
            .collect();
        assert!(samples.iter().all(|h| h.abs() <= 0.02));
        let spread = samples.iter().cloned().fold(f32::MIN, f32::max)
            - samples.iter().cloned().fold(f32::MAX, f32::min);
        assert!(spread > 0.005, "spread {spread}");
    }
}
