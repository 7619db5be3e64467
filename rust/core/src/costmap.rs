//! Named float32 cost layers on one regular BEV grid in the world frame.
//!
//! Cell convention (the same in Python): a layer is a `(rows, cols)` array; row `i`
//! runs along world +y and column `j` along world +x. `origin_m` is the world
//! position of the outer corner of cell `(0, 0)`, so cell `(i, j)` covers
//! `[x0 + j*res, x0 + (j+1)*res) x [y0 + i*res, y0 + (i+1)*res)` and its value sits
//! at the cell centre. Sampling is bilinear between cell centres, clamped to the
//! edge cells inside the map; points outside the map read `outside_value`.

use crate::error::{ensure_finite, ensure_positive, Error, Result};

/// The layer names the controller understands.
pub const LAYER_NAMES: [&str; 3] = ["stable", "stable_std", "track"];
pub const STABLE: usize = 0;
pub const STABLE_STD: usize = 1;
pub const TRACK: usize = 2;
pub const NUM_LAYERS: usize = LAYER_NAMES.len();
/// Floats per cell in memory: the layers padded to one 16-byte load.
const CELL_STRIDE: usize = 4;

/// Looks up a layer index by name.
pub fn layer_index(name: &str) -> Result<usize> {
    LAYER_NAMES.iter().position(|n| *n == name).ok_or_else(|| {
        Error::config(
            "layers",
            format!("unknown layer {name:?}; known layers: {LAYER_NAMES:?}"),
        )
    })
}

#[derive(Debug, Clone, PartialEq)]
pub struct Costmap {
    rows: usize,
    cols: usize,
    resolution_m: f32,
    origin_m: [f32; 2],
    outside_value: f32,
    present: [bool; NUM_LAYERS],
    /// What a point outside the map reads: `outside_value` for present layers.
    outside: [f32; CELL_STRIDE],
    /// Cell-major, layers interleaved and padded: `cells[(i * cols + j) * 4 + layer]`,
    /// so one bilinear lookup reads every layer with four 16-byte loads.
    cells: Vec<[f32; CELL_STRIDE]>,
}

impl Default for Costmap {
    /// An empty map: every point is outside and reads 0.
    fn default() -> Self {
        Self {
            rows: 0,
            cols: 0,
            resolution_m: 1.0,
            origin_m: [0.0, 0.0],
            outside_value: 0.0,
            present: [false; NUM_LAYERS],
            outside: [0.0; CELL_STRIDE],
            cells: Vec::new(),
        }
    }
}

/// Bilinear sample of every layer at one point.
pub type LayerSample = [f32; NUM_LAYERS];

impl Costmap {
    /// Builds a map from `(name, row-major (rows, cols) data)` layers.
    pub fn new(
        layers: &[(&str, &[f32])],
        rows: usize,
        cols: usize,
        resolution_m: f32,
        origin_m: [f32; 2],
        outside_value: f32,
    ) -> Result<Self> {
        let mut map = Self::default();
        map.assign(layers, rows, cols, resolution_m, origin_m, outside_value)?;
        Ok(map)
    }

    /// Replaces the content in place, reusing the allocation when it is large enough.
    /// On error the map is left unchanged.
    pub fn assign(
        &mut self,
        layers: &[(&str, &[f32])],
        rows: usize,
        cols: usize,
        resolution_m: f32,
        origin_m: [f32; 2],
        outside_value: f32,
    ) -> Result<()> {
        ensure_positive("resolution_m", resolution_m)?;
        ensure_finite("origin_m", &origin_m)?;
        ensure_finite("outside_value", &[outside_value])?;
        if rows == 0 || cols == 0 {
            return Err(Error::shape(
                "layers",
                "non-empty (rows, cols) arrays",
                format!("({rows}, {cols})"),
            ));
        }
        if layers.is_empty() {
            return Err(Error::config(
                "layers",
                format!("at least one layer of {LAYER_NAMES:?} is required"),
            ));
        }
        let mut present = [false; NUM_LAYERS];
        for (name, data) in layers {
            let index = layer_index(name)?;
            if present[index] {
                return Err(Error::config(
                    "layers",
                    format!("layer {name:?} given twice"),
                ));
            }
            present[index] = true;
            if data.len() != rows * cols {
                return Err(Error::shape(
                    &format!("layers[{name:?}]"),
                    format!("{rows} x {cols} = {} values", rows * cols),
                    format!("{} values", data.len()),
                ));
            }
            ensure_finite(&format!("layers[{name:?}]"), data)?;
        }
        self.cells.clear();
        self.cells.resize(rows * cols, [0.0; CELL_STRIDE]);
        for (name, data) in layers {
            let index = layer_index(name)?;
            for (cell, value) in self.cells.iter_mut().zip(data.iter()) {
                cell[index] = *value;
            }
        }
        self.rows = rows;
        self.cols = cols;
        self.resolution_m = resolution_m;
        self.origin_m = origin_m;
        self.outside_value = outside_value;
        self.present = present;
        self.outside = [0.0; CELL_STRIDE];
        for (value, present) in self.outside.iter_mut().zip(present) {
            if present {
                *value = outside_value;
            }
        }
        Ok(())
    }

    pub fn rows(&self) -> usize {
        self.rows
    }
    pub fn cols(&self) -> usize {
        self.cols
    }
    pub fn resolution_m(&self) -> f32 {
        self.resolution_m
    }
    pub fn origin_m(&self) -> [f32; 2] {
        self.origin_m
    }
    pub fn outside_value(&self) -> f32 {
        self.outside_value
    }
    pub fn has_layer(&self, index: usize) -> bool {
        self.present[index]
    }
    pub fn is_empty(&self) -> bool {
        self.cells.is_empty()
    }

    /// One layer back as a row-major `(rows, cols)` copy (absent layers read 0).
    pub fn layer(&self, index: usize) -> Vec<f32> {
        self.cells.iter().map(|cell| cell[index]).collect()
    }

    /// Bilinear sample of every layer at world `(x_m, y_m)`; absent layers read 0.
    pub fn sample(&self, x_m: f32, y_m: f32) -> LayerSample {
        let (mut stable, mut std, mut track, mut lethal) = ([0.0], [0.0], [0.0], [false]);
        self.accumulate(
            &[x_m],
            &[y_m],
            &mut stable,
            &mut std,
            &mut track,
            f32::INFINITY,
            &mut lethal,
        );
        let mut out = [0.0; NUM_LAYERS];
        out[STABLE] = stable[0];
        out[STABLE_STD] = std[0];
        out[TRACK] = track[0];
        out
    }

    /// Adds the bilinear samples at `(xs[k], ys[k])` into `stable[k]`,
    /// `stable_std[k]` and `track[k]`; sets `lethal[k]` where `track` reached
    /// `track_lethal` (pass infinity for never).
    #[allow(clippy::too_many_arguments)]
    pub fn accumulate(
        &self,
        xs: &[f32],
        ys: &[f32],
        stable: &mut [f32],
        stable_std: &mut [f32],
        track: &mut [f32],
        track_lethal: f32,
        lethal: &mut [bool],
    ) {
        let n = xs.len();
        assert!(
            ys.len() == n
                && stable.len() == n
                && stable_std.len() == n
                && track.len() == n
                && lethal.len() == n
        );
        if self.cells.is_empty() {
            return;
        }
        accumulate_kernel(
            self,
            xs,
            ys,
            stable,
            stable_std,
            track,
            track_lethal,
            lethal,
        );
    }
}

#[allow(clippy::too_many_arguments)]
#[multiversion::multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512vl+avx2+fma",
    "x86_64+avx2+fma"
))]
fn accumulate_kernel(
    map: &Costmap,
    xs: &[f32],
    ys: &[f32],
    stable: &mut [f32],
    stable_std: &mut [f32],
    track: &mut [f32],
    track_lethal: f32,
    lethal: &mut [bool],
) {
    let inv_res = 1.0 / map.resolution_m;
    let (cols, rows) = (map.cols as f32, map.rows as f32);
    // The lower-left centre is at most (rows - 2, cols - 2) so that the upper-right
    // one stays in the map; single-row / single-column maps use offsets of 0.
    let (j_max, i_max) = (map.cols.saturating_sub(2), map.rows.saturating_sub(2));
    let dj = usize::from(map.cols > 1);
    let di = if map.rows > 1 { map.cols } else { 0 };
    let cells = map.cells.as_slice();
    let outside = map.outside;
    for k in 0..xs.len() {
        // Continuous cell coordinates with cell centres at integers.
        let u = (xs[k] - map.origin_m[0]) * inv_res - 0.5;
        let v = (ys[k] - map.origin_m[1]) * inv_res - 0.5;
        // False for NaN coordinates too.
        let inside = u >= -0.5 && u < cols - 0.5 && v >= -0.5 && v < rows - 0.5;
        // `as usize` saturates (NaN -> 0), so the indices are always in range.
        let uc = u.clamp(0.0, cols - 1.0);
        let vc = v.clamp(0.0, rows - 1.0);
        let j0 = (uc as usize).min(j_max);
        let i0 = (vc as usize).min(i_max);
        let fu = (uc - j0 as f32).clamp(0.0, 1.0);
        let fv = (vc - i0 as f32).clamp(0.0, 1.0);
        let base = i0 * map.cols + j0;
        let (c00, c01, c10, c11) = (
            cells[base],
            cells[base + dj],
            cells[base + di],
            cells[base + di + dj],
        );
        let mut s = [0.0; CELL_STRIDE];
        for l in 0..CELL_STRIDE {
            let bottom = c00[l] + (c01[l] - c00[l]) * fu;
            let top = c10[l] + (c11[l] - c10[l]) * fu;
            s[l] = bottom + (top - bottom) * fv;
        }
        let s = if inside { s } else { outside };
        stable[k] += s[STABLE];
        stable_std[k] += s[STABLE_STD];
        track[k] += s[TRACK];
        lethal[k] |= s[TRACK] >= track_lethal;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp_map() -> Costmap {
        // stable = x index, track = 10 * y index, on a 4 x 5 grid at 0.5 m.
        let (rows, cols) = (4, 5);
        let stable: Vec<f32> = (0..rows * cols).map(|c| (c % cols) as f32).collect();
        let track: Vec<f32> = (0..rows * cols).map(|c| 10.0 * (c / cols) as f32).collect();
        Costmap::new(
            &[("stable", &stable), ("track", &track)],
            rows,
            cols,
            0.5,
            [-1.0, 2.0],
            99.0,
        )
        .unwrap()
    }

    #[test]
    fn cell_centres_read_their_values() {
        let map = ramp_map();
        for i in 0..4 {
            for j in 0..5 {
                let x = -1.0 + (j as f32 + 0.5) * 0.5;
                let y = 2.0 + (i as f32 + 0.5) * 0.5;
                let s = map.sample(x, y);
                assert!((s[STABLE] - j as f32).abs() < 1e-5);
                assert!((s[TRACK] - 10.0 * i as f32).abs() < 1e-4);
                assert_eq!(s[STABLE_STD], 0.0);
            }
        }
    }

    #[test]
    fn bilinear_is_linear_on_a_ramp_and_clamped_at_edges() {
        let map = ramp_map();
        let s = map.sample(-1.0 + 1.1 * 0.5 + 0.25, 2.0 + 2.3 * 0.5 + 0.25);
        assert!((s[STABLE] - 1.1).abs() < 1e-5);
        assert!((s[TRACK] - 23.0).abs() < 1e-4);
        // Inside the map but beyond the last centre: the edge value.
        let edge = map.sample(-1.0 + 0.05, 2.0 + 0.05);
        assert!((edge[STABLE] - 0.0).abs() < 1e-6);
    }

    #[test]
    fn outside_reads_outside_value_for_present_layers() {
        let map = ramp_map();
        for (x, y) in [
            (-1.01, 2.5),
            (1.51, 2.5),
            (0.0, 1.99),
            (0.0, 4.01),
            (f32::NAN, 3.0),
        ] {
            let s = map.sample(x, y);
            assert_eq!(s[STABLE], 99.0);
            assert_eq!(s[TRACK], 99.0);
            assert_eq!(s[STABLE_STD], 0.0);
        }
    }

    #[test]
    fn bad_input_is_rejected() {
        let data = vec![0.0; 6];
        assert!(Costmap::new(&[("stable", &data)], 2, 3, 0.0, [0.0, 0.0], 0.0).is_err());
        assert!(Costmap::new(&[("stable", &data)], 2, 3, -1.0, [0.0, 0.0], 0.0).is_err());
        assert!(Costmap::new(&[("bogus", &data)], 2, 3, 1.0, [0.0, 0.0], 0.0).is_err());
        assert!(Costmap::new(&[("stable", &data)], 3, 3, 1.0, [0.0, 0.0], 0.0).is_err());
        let nan = vec![f32::NAN; 6];
        assert!(Costmap::new(&[("stable", &nan)], 2, 3, 1.0, [0.0, 0.0], 0.0).is_err());
        assert!(Costmap::new(&[], 2, 3, 1.0, [0.0, 0.0], 0.0).is_err());
    }

    #[test]
    fn single_cell_map_is_constant_inside() {
        let one = [4.0f32];
        let map = Costmap::new(&[("track", &one)], 1, 1, 2.0, [0.0, 0.0], -1.0).unwrap();
        assert_eq!(map.sample(0.1, 1.9)[TRACK], 4.0);
        assert_eq!(map.sample(2.1, 1.0)[TRACK], -1.0);
    }
}
