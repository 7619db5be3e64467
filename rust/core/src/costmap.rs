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
    outside: [f32; NUM_LAYERS],
    /// Layer-major planes, each row-major `(rows, cols)`:
    /// `planes[layer * rows * cols + i * cols + j]`; absent layers hold zeros. Flat
    /// planes let the batch sampler gather one layer of many points at once.
    planes: Vec<f32>,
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
            outside: [0.0; NUM_LAYERS],
            planes: Vec::new(),
        }
    }
}

/// Bilinear sample of every layer at one point.
pub type LayerSample = [f32; NUM_LAYERS];

/// The most cells a map may have: the batch sampler indexes cells with `u32`.
pub const MAX_CELLS: usize = 1 << 31;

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
        let cells = match rows.checked_mul(cols) {
            Some(cells) if cells <= MAX_CELLS => cells,
            _ => {
                return Err(Error::shape(
                    "layers",
                    format!("at most {MAX_CELLS} cells"),
                    format!("({rows}, {cols})"),
                ))
            }
        };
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
                return Err(Error::config("layers", format!("layer {name:?} given twice")));
            }
            present[index] = true;
            if data.len() != cells {
                return Err(Error::shape(
                    &format!("layers[{name:?}]"),
                    format!("{rows} x {cols} = {cells} values"),
                    format!("{} values", data.len()),
                ));
            }
            ensure_finite(&format!("layers[{name:?}]"), data)?;
        }
        self.planes.clear();
        self.planes.resize(NUM_LAYERS * cells, 0.0);
        for (name, data) in layers {
            let index = layer_index(name)?;
            self.planes[index * cells..][..cells].copy_from_slice(data);
        }
        self.rows = rows;
        self.cols = cols;
        self.resolution_m = resolution_m;
        self.origin_m = origin_m;
        self.outside_value = outside_value;
        self.present = present;
        self.outside = present.map(|p| if p { outside_value } else { 0.0 });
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
        self.planes.is_empty()
    }

    /// One layer back as a row-major `(rows, cols)` copy (absent layers read 0).
    pub fn layer(&self, index: usize) -> Vec<f32> {
        let cells = self.rows * self.cols;
        self.planes[index * cells..][..cells].to_vec()
    }

    /// Bilinear sample of every layer at world `(x_m, y_m)`; absent layers read 0.
    pub fn sample(&self, x_m: f32, y_m: f32) -> LayerSample {
        let (mut stable, mut std, mut track, mut lethal) = ([0.0], [0.0], [0.0], [false]);
        self.accumulate(&[x_m], &[y_m], &mut stable, &mut std, &mut track, f32::INFINITY, &mut lethal);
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
        assert!(ys.len() == n && stable.len() == n && stable_std.len() == n && track.len() == n && lethal.len() == n);
        if let Some(sampler) = self.sampler() {
            let mut out = LayerAccumulators {
                stable,
                stable_std,
                track,
                lethal,
            };
            accumulate_kernel(&sampler, xs, ys, &mut out, track_lethal);
        }
    }

    /// The batch sampler, or None for an empty map.
    pub(crate) fn sampler(&self) -> Option<Sampler<'_>> {
        if self.planes.is_empty() {
            return None;
        }
        let cells = self.rows * self.cols;
        let plane = |l: usize| &self.planes[l * cells..][..cells];
        Some(Sampler {
            planes: [plane(0), plane(1), plane(2)],
            last: (cells - 1) as u32,
            origin_m: self.origin_m,
            inv_res: 1.0 / self.resolution_m,
            cols_f: self.cols as f32,
            rows_f: self.rows as f32,
            // The lower-left centre is at most (rows - 2, cols - 2) so that the
            // upper-right one stays in the map; single-row / single-column maps use
            // offsets of 0.
            j_max: self.cols.saturating_sub(2) as u32,
            i_max: self.rows.saturating_sub(2) as u32,
            dj: u32::from(self.cols > 1),
            di: if self.rows > 1 { self.cols as u32 } else { 0 },
            cols: self.cols as u32,
            outside: self.outside,
        })
    }
}

/// Where the accumulating batch sampler adds its samples, `n` values each.
pub(crate) struct LayerAccumulators<'a> {
    pub stable: &'a mut [f32],
    pub stable_std: &'a mut [f32],
    pub track: &'a mut [f32],
    pub lethal: &'a mut [bool],
}

/// A borrowed view of a non-empty map for batch bilinear sampling (the hot loop of
/// the cost pass). Its methods are `inline(always)` so that they vectorise inside
/// the caller's multiversioned kernel: one pass computes the cell coordinates and
/// weights of many points and gathers each needed layer's four corners.
#[derive(Clone, Copy)]
pub(crate) struct Sampler<'a> {
    /// Each exactly `last + 1` cells.
    planes: [&'a [f32]; NUM_LAYERS],
    last: u32,
    origin_m: [f32; 2],
    inv_res: f32,
    cols_f: f32,
    rows_f: f32,
    j_max: u32,
    i_max: u32,
    dj: u32,
    di: u32,
    cols: u32,
    outside: [f32; NUM_LAYERS],
}

/// The four corner cells and weights of one bilinear sample.
#[derive(Clone, Copy)]
struct Corners {
    inside: bool,
    c00: usize,
    c01: usize,
    c10: usize,
    c11: usize,
    fu: f32,
    fv: f32,
}

impl Sampler<'_> {
    #[inline(always)]
    fn corners(&self, x: f32, y: f32) -> Corners {
        // Continuous cell coordinates with cell centres at integers.
        let u = (x - self.origin_m[0]) * self.inv_res - 0.5;
        let v = (y - self.origin_m[1]) * self.inv_res - 0.5;
        // False for NaN coordinates too.
        let inside = u >= -0.5 && u < self.cols_f - 0.5 && v >= -0.5 && v < self.rows_f - 0.5;
        // `as u32` saturates (NaN -> 0), so the corners are always in the map; the
        // `min(last)` is a no-op that lets the compiler drop the bounds checks.
        let uc = u.clamp(0.0, self.cols_f - 1.0);
        let vc = v.clamp(0.0, self.rows_f - 1.0);
        let j0 = (uc as u32).min(self.j_max);
        let i0 = (vc as u32).min(self.i_max);
        let fu = (uc - j0 as f32).clamp(0.0, 1.0);
        let fv = (vc - i0 as f32).clamp(0.0, 1.0);
        let base = i0 * self.cols + j0;
        let last = self.last;
        Corners {
            inside,
            c00: base.min(last) as usize,
            c01: (base + self.dj).min(last) as usize,
            c10: (base + self.di).min(last) as usize,
            c11: (base + self.di + self.dj).min(last) as usize,
            fu,
            fv,
        }
    }

    /// Layer `l` at `c`: `plane` must be `planes[l]` sliced to `..=last`.
    #[inline(always)]
    fn lerp(&self, plane: &[f32], l: usize, c: &Corners) -> f32 {
        let (c00, c01, c10, c11) = (plane[c.c00], plane[c.c01], plane[c.c10], plane[c.c11]);
        let bottom = c00 + (c01 - c00) * c.fu;
        let top = c10 + (c11 - c10) * c.fu;
        let s = bottom + (top - bottom) * c.fv;
        if c.inside {
            s
        } else {
            self.outside[l]
        }
    }

    /// Adds the samples at `(xs[k], ys[k])` of the layers selected by `S`
    /// (stable), `D` (stable_std) and `T` (track) into `out`; a `T` sample
    /// `>= track_lethal` sets `out.lethal[k]`. Unselected outputs are untouched.
    #[inline(always)]
    pub(crate) fn accumulate<const S: bool, const D: bool, const T: bool>(
        &self,
        xs: &[f32],
        ys: &[f32],
        out: &mut LayerAccumulators<'_>,
        track_lethal: f32,
    ) {
        let n = xs.len();
        let ys = &ys[..n];
        let stable = &mut out.stable[..n];
        let stable_std = &mut out.stable_std[..n];
        let track = &mut out.track[..n];
        let lethal = &mut out.lethal[..n];
        let last = self.last as usize;
        let ps = &self.planes[STABLE][..=last];
        let pd = &self.planes[STABLE_STD][..=last];
        let pt = &self.planes[TRACK][..=last];
        for k in 0..n {
            let c = self.corners(xs[k], ys[k]);
            if S {
                stable[k] += self.lerp(ps, STABLE, &c);
            }
            if D {
                stable_std[k] += self.lerp(pd, STABLE_STD, &c);
            }
            if T {
                let t = self.lerp(pt, TRACK, &c);
                track[k] += t;
                lethal[k] |= t >= track_lethal;
            }
        }
    }
}

#[multiversion::multiversion(targets("x86_64+avx512f+avx512bw+avx512vl+avx2+fma", "x86_64+avx2+fma"))]
fn accumulate_kernel<'a>(sampler: &Sampler<'a>, xs: &[f32], ys: &[f32], out: &mut LayerAccumulators<'a>, track_lethal: f32) {
    sampler.accumulate::<true, true, true>(xs, ys, out, track_lethal);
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
