//! Named float32 cost layers on one regular BEV grid in the world frame.
//!
//! Cell convention (the same in Python): a layer is a `(rows, cols)` array; row `i`
//! runs along world +y and column `j` along world +x. `origin_m` is the world
//! position of the outer corner of cell `(0, 0)`, so cell `(i, j)` covers
//! `[x0 + j*res, x0 + (j+1)*res) x [y0 + i*res, y0 + (i+1)*res)` and its value sits
//! at the cell centre. Sampling is bilinear between cell centres, clamped to the
//! edge cells inside the map; points outside the map read `outside_value`.

use crate::error::{ensure_finite, ensure_positive, Error, Result};
use crate::fastmath::{clamp, fma, load_pair, min_fast};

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
    /// `planes[layer * rows * cols + i * cols + j]`; absent layers hold zeros, and
    /// one trailing 0 pads the last plane. Flat planes let the batch sampler gather
    /// one layer of many points at once, each horizontal pair of corners with one
    /// 64-bit gather (the padding keeps the pair after the last cell readable).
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
/// The most rows or columns a map may have: the batch sampler computes cell
/// indices exactly in f32 arithmetic below 2^23.
pub const MAX_SIDE: usize = 1 << 22;
const TWO_POW_23: f32 = 8_388_608.0;
/// The largest layer value in magnitude: bilinear sampling takes differences of
/// corner values, which overflow to infinity (and NaN after a zero weight) near
/// `f32::MAX`; a quarter of it leaves room for the differences and their rounding.
pub const MAX_ABS_VALUE: f32 = f32::MAX / 4.0;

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
            Some(cells) if cells <= MAX_CELLS && rows <= MAX_SIDE && cols <= MAX_SIDE => cells,
            _ => {
                return Err(Error::shape(
                    "layers",
                    format!("at most {MAX_SIDE} rows and columns, {MAX_CELLS} cells"),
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
                return Err(Error::config(
                    "layers",
                    format!("layer {name:?} given twice"),
                ));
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
            if let Some(i) = data.iter().position(|v| v.abs() > MAX_ABS_VALUE) {
                return Err(Error::value(
                    &format!("layers[{name:?}]"),
                    format!(
                        "must be at most {MAX_ABS_VALUE:e} in magnitude, found {:e} at flat \
                         index {i}",
                        data[i]
                    ),
                ));
            }
        }
        self.planes.clear();
        self.planes.resize(NUM_LAYERS * cells + 1, 0.0);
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

    /// `sum_l coefficients[l] * layer_l` per cell into `plane` (resized to the
    /// cells plus one padding zero, as `sampler_over` needs); returns the same
    /// combination of the outside values. Layers with a zero coefficient are
    /// skipped. An empty map gives an empty plane.
    pub(crate) fn combine_into(
        &self,
        coefficients: [f32; NUM_LAYERS],
        plane: &mut Vec<f32>,
    ) -> f32 {
        plane.clear();
        if self.is_empty() {
            return 0.0;
        }
        let cells = self.rows * self.cols;
        plane.resize(cells + 1, 0.0);
        let mut outside = 0.0;
        for (l, &c) in coefficients.iter().enumerate() {
            if c != 0.0 {
                let layer = &self.planes[l * cells..][..cells];
                // Plain multiply-adds: this runs outside the multiversioned kernels,
                // where `fma` would be a libm call per cell.
                for (out, &value) in plane[..cells].iter_mut().zip(layer) {
                    *out += c * value;
                }
                outside += c * self.outside[l];
            }
        }
        outside
    }

    /// The batch sampler, or None for an empty map.
    pub(crate) fn sampler(&self) -> Option<Sampler<'_>> {
        if self.is_empty() {
            return None;
        }
        let cells = self.rows * self.cols;
        // Each plane with the one value after it (see `planes`).
        let plane = |l: usize| &self.planes[l * cells..][..cells + 1];
        Some(self.grid_sampler([plane(0), plane(1), plane(2)], self.outside))
    }

    /// A batch sampler on this map's grid that reads `plane` (from
    /// `combine_into`) as every layer, and `outside` outside the map; None for an
    /// empty map.
    pub(crate) fn sampler_over<'a>(
        &'a self,
        plane: &'a [f32],
        outside: f32,
    ) -> Option<Sampler<'a>> {
        if self.is_empty() {
            return None;
        }
        assert_eq!(
            plane.len(),
            self.rows * self.cols + 1,
            "plane: a combine_into plane of this map"
        );
        Some(self.grid_sampler([plane; NUM_LAYERS], [outside; NUM_LAYERS]))
    }

    /// The sampler of a non-empty map reading `planes` (`cells + 1` values each).
    fn grid_sampler<'a>(
        &'a self,
        planes: [&'a [f32]; NUM_LAYERS],
        outside: [f32; NUM_LAYERS],
    ) -> Sampler<'a> {
        let cells = self.rows * self.cols;
        Sampler {
            planes,
            // cells <= MAX_CELLS = 2^31.
            last: (cells - 1) as u32,
            origin_m: self.origin_m,
            inv_res: 1.0 / self.resolution_m,
            cols_f: self.cols as f32,
            rows_f: self.rows as f32,
            // The lower-left centre is at most (rows - 2, cols - 2) so that the
            // upper-right one stays in the map; a single-row map uses a row offset
            // of 0, a single-column map reads its `+ 1` corners with weight 0.
            j_max_f: self.cols.saturating_sub(2) as f32,
            i_max_f: self.rows.saturating_sub(2) as f32,
            di: if self.rows > 1 { self.cols as u32 } else { 0 },
            cols: self.cols as u32,
            outside,
        }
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
    /// Each exactly `last + 2` values: the cells and the value after them.
    planes: [&'a [f32]; NUM_LAYERS],
    last: u32,
    origin_m: [f32; 2],
    inv_res: f32,
    cols_f: f32,
    rows_f: f32,
    j_max_f: f32,
    i_max_f: f32,
    di: u32,
    cols: u32,
    outside: [f32; NUM_LAYERS],
}

/// The corner cells and weights of one bilinear sample: the lower corners are
/// `c00` and `c00 + 1`, the upper ones `c10` and `c10 + 1`. On a single-column map
/// the `+ 1` cell is another one (or the padding), read with weight `fu = 0`.
#[derive(Clone, Copy)]
struct Corners {
    inside: bool,
    c00: usize,
    c10: usize,
    fu: f32,
    fv: f32,
}

/// `(plane[i], plane[i + 1])` in one 64-bit load (see `fastmath::load_pair`).
#[inline(always)]
fn pair(plane: &[f32], i: usize) -> (f32, f32) {
    // SAFETY: callers pass `i <= last` on planes of `last + 2` values (asserted in
    // `accumulate_into`), so both values are in bounds.
    unsafe { load_pair(plane, i) }
}

impl Sampler<'_> {
    #[inline(always)]
    fn corners(&self, x: f32, y: f32) -> Corners {
        // Continuous cell coordinates with cell centres at integers.
        let u = fma(x - self.origin_m[0], self.inv_res, -0.5);
        let v = fma(y - self.origin_m[1], self.inv_res, -0.5);
        // False for NaN coordinates too.
        let inside = u >= -0.5 && u < self.cols_f - 0.5 && v >= -0.5 && v < self.rows_f - 0.5;
        // The lower-left centre `(i0, j0) = min(floor(clamped), max)`, in floats:
        // a saturating float-to-int cast does not vectorise. The integers come out
        // of the mantissa of `value + 2^23` (exact below 2^23, see `MAX_SIDE`).
        // A NaN coordinate gives the corner `(i_max, j_max)` (in the map, read
        // but unused: it is outside); `min(last)` is a no-op that lets the
        // compiler drop the bounds checks.
        let uc = clamp(u, 0.0, self.cols_f - 1.0);
        let vc = clamp(v, 0.0, self.rows_f - 1.0);
        let j0 = min_fast(uc.floor(), self.j_max_f);
        let i0 = min_fast(vc.floor(), self.i_max_f);
        let fu = clamp(uc - j0, 0.0, 1.0);
        let fv = clamp(vc - i0, 0.0, 1.0);
        let to_int = |value: f32| (value + TWO_POW_23).to_bits() & 0x007F_FFFF;
        let base = to_int(i0) * self.cols + to_int(j0);
        // The mask (a no-op: indices are below `MAX_CELLS`) tells the compiler the
        // index fits in 31 bits, so the gathers use 32-bit indices.
        let index = |i: u32| ((i & 0x7FFF_FFFF).min(self.last)) as usize;
        Corners {
            inside,
            c00: index(base),
            c10: index(base + self.di),
            fu,
            fv,
        }
    }

    /// Layer `l` at `c`: `plane` must be `planes[l]` (`last + 2` values).
    #[inline(always)]
    fn lerp(&self, plane: &[f32], l: usize, c: &Corners) -> f32 {
        let ((c00, c01), (c10, c11)) = (pair(plane, c.c00), pair(plane, c.c10));
        let bottom = fma(c01 - c00, c.fu, c00);
        let top = fma(c11 - c10, c.fu, c10);
        let s = fma(top - bottom, c.fv, bottom);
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
        // Separate slice arguments: only those carry the no-alias facts the
        // vectoriser needs to keep gathers apart from the stores.
        self.accumulate_into::<S, D, T>(
            xs,
            ys,
            out.stable,
            out.stable_std,
            out.track,
            out.lethal,
            track_lethal,
        );
    }

    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn accumulate_into<const S: bool, const D: bool, const T: bool>(
        &self,
        xs: &[f32],
        ys: &[f32],
        stable: &mut [f32],
        stable_std: &mut [f32],
        track: &mut [f32],
        lethal: &mut [bool],
        track_lethal: f32,
    ) {
        let n = xs.len();
        let ys = &ys[..n];
        let (stable, stable_std) = (&mut stable[..n], &mut stable_std[..n]);
        let (track, lethal) = (&mut track[..n], &mut lethal[..n]);
        let last = self.last as usize;
        // `pair` relies on these lengths (corner indices are at most `last`).
        let ps = &self.planes[STABLE][..last + 2];
        let pd = &self.planes[STABLE_STD][..last + 2];
        let pt = &self.planes[TRACK][..last + 2];
        // Two loops per block of samples: the corner arithmetic, then the gathers.
        // Fused in one loop, the 64-bit corner-pair gathers set the vector width
        // to 8 lanes for all of it; apart, the arithmetic runs on 16.
        for start in (0..n).step_by(CORNER_BLOCK) {
            let m = CORNER_BLOCK.min(n - start);
            let (bx, by) = (&xs[start..][..m], &ys[start..][..m]);
            let mut c00 = [0u32; CORNER_BLOCK];
            let mut c10 = [0u32; CORNER_BLOCK];
            let mut fu = [0.0f32; CORNER_BLOCK];
            let mut fv = [0.0f32; CORNER_BLOCK];
            let mut inside = [false; CORNER_BLOCK];
            for j in 0..m {
                let c = self.corners(bx[j], by[j]);
                // Corner indices are at most `last` < 2^31 (`corners`).
                (c00[j], c10[j]) = (c.c00 as u32, c.c10 as u32);
                (fu[j], fv[j], inside[j]) = (c.fu, c.fv, c.inside);
            }
            let (stable, stable_std) = (&mut stable[start..][..m], &mut stable_std[start..][..m]);
            let (track, lethal) = (&mut track[start..][..m], &mut lethal[start..][..m]);
            for j in 0..m {
                let c = Corners {
                    inside: inside[j],
                    c00: (c00[j].min(self.last)) as usize,
                    c10: (c10[j].min(self.last)) as usize,
                    fu: fu[j],
                    fv: fv[j],
                };
                if S {
                    stable[j] += self.lerp(ps, STABLE, &c);
                }
                if D {
                    stable_std[j] += self.lerp(pd, STABLE_STD, &c);
                }
                if T {
                    let t = self.lerp(pt, TRACK, &c);
                    track[j] += t;
                    lethal[j] |= t >= track_lethal;
                }
            }
        }
    }
}

/// Samples per block of `Sampler::accumulate_into`'s two loops.
const CORNER_BLOCK: usize = 64;

crate::simd::multiversion! {
fn accumulate_kernel<'a>(
    sampler: &Sampler<'a>,
    xs: &[f32],
    ys: &[f32],
    out: &mut LayerAccumulators<'a>,
    track_lethal: f32,
) {
    sampler.accumulate::<true, true, true>(xs, ys, out, track_lethal);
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

    /// xorshift values in [0, 1).
    fn uniform(state: &mut u64) -> f32 {
        *state ^= *state << 13;
        *state ^= *state >> 7;
        *state ^= *state << 17;
        (*state >> 40) as f32 / (1u64 << 24) as f32
    }

    /// Straightforward per-point bilinear sampling of the documented convention,
    /// in f64 with explicit corner weights.
    #[allow(clippy::too_many_arguments)]
    fn naive_sample(
        data: &[Vec<f32>],
        rows: usize,
        cols: usize,
        res: f32,
        origin: [f32; 2],
        outside: f32,
        x: f32,
        y: f32,
    ) -> [f64; 3] {
        let (x, y) = (x as f64, y as f64);
        let (x0, y0) = (origin[0] as f64, origin[1] as f64);
        let inside = x >= x0
            && x < x0 + cols as f64 * res as f64
            && y >= y0
            && y < y0 + rows as f64 * res as f64;
        if !inside {
            return [outside as f64; 3];
        }
        let u = ((x - x0) / res as f64 - 0.5).clamp(0.0, cols as f64 - 1.0);
        let v = ((y - y0) / res as f64 - 0.5).clamp(0.0, rows as f64 - 1.0);
        let (j0, i0) = (u.floor() as usize, v.floor() as usize);
        let (j1, i1) = ((j0 + 1).min(cols - 1), (i0 + 1).min(rows - 1));
        let (fu, fv) = (u - j0 as f64, v - i0 as f64);
        std::array::from_fn(|l| {
            let at = |i: usize, j: usize| data[l][i * cols + j] as f64;
            at(i0, j0) * (1.0 - fu) * (1.0 - fv)
                + at(i0, j1) * fu * (1.0 - fv)
                + at(i1, j0) * (1.0 - fu) * fv
                + at(i1, j1) * fu * fv
        })
    }

    /// The batch sampler against the naive reference on random maps (including
    /// single-row / single-column ones) and points inside, on the edges, outside
    /// and NaN; and every layer subset against the all-layer pass, bit for bit.
    #[test]
    fn batch_sampler_matches_naive_bilinear() {
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        for (rows, cols, res) in [
            (7usize, 11usize, 0.3f32),
            (1, 9, 0.5),
            (6, 1, 1.0),
            (1, 1, 2.0),
            (40, 33, 0.1),
        ] {
            let origin = [
                uniform(&mut state) * 4.0 - 2.0,
                uniform(&mut state) * 4.0 - 2.0,
            ];
            let data: Vec<Vec<f32>> = (0..3)
                .map(|_| {
                    (0..rows * cols)
                        .map(|_| uniform(&mut state) * 10.0 - 3.0)
                        .collect()
                })
                .collect();
            let layers = [
                ("stable", data[0].as_slice()),
                ("stable_std", &data[1]),
                ("track", &data[2]),
            ];
            let map = Costmap::new(&layers, rows, cols, res, origin, 42.0).unwrap();
            let (w, h) = (cols as f32 * res, rows as f32 * res);
            let mut xs: Vec<f32> = (0..300)
                .map(|_| origin[0] - 0.2 * w + 1.4 * w * uniform(&mut state))
                .collect();
            let mut ys: Vec<f32> = (0..300)
                .map(|_| origin[1] - 0.2 * h + 1.4 * h * uniform(&mut state))
                .collect();
            // Cell centres, the map's corners and edges, NaN.
            xs.extend([
                origin[0],
                origin[0] + w,
                origin[0] + 0.5 * res,
                f32::NAN,
                origin[0] + w - 1e-3,
                0.0,
            ]);
            ys.extend([
                origin[1],
                origin[1] + 0.5 * res,
                origin[1] + h - 1e-3,
                origin[1],
                f32::NAN,
                f32::NAN,
            ]);
            let n = xs.len();
            let (mut s, mut d, mut t, mut lethal) =
                (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![false; n]);
            map.accumulate(&xs, &ys, &mut s, &mut d, &mut t, 2.0, &mut lethal);
            for k in 0..n {
                // Within f32 rounding of the map's edge either answer is right.
                let u = (xs[k] as f64 - origin[0] as f64) / res as f64;
                let v = (ys[k] as f64 - origin[1] as f64) / res as f64;
                let near_edge =
                    |c: f64, size: usize| c.abs() < 1e-4 || (c - size as f64).abs() < 1e-4;
                if near_edge(u, cols) || near_edge(v, rows) {
                    continue;
                }
                let want = naive_sample(&data, rows, cols, res, origin, 42.0, xs[k], ys[k]);
                for (got, want) in [s[k], d[k], t[k]].iter().zip(want) {
                    assert!(
                        (*got as f64 - want).abs() < 1e-4 * (1.0 + want.abs()),
                        "({}, {}): {got} vs {want}",
                        xs[k],
                        ys[k]
                    );
                }
                assert_eq!(lethal[k], t[k] >= 2.0);
            }
            let sampler = map.sampler().unwrap();
            for mask in 0..8 {
                let (mut s2, mut d2, mut t2, mut l2) =
                    (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![false; n]);
                let mut out = LayerAccumulators {
                    stable: &mut s2,
                    stable_std: &mut d2,
                    track: &mut t2,
                    lethal: &mut l2,
                };
                match mask {
                    0 => sampler.accumulate::<false, false, false>(&xs, &ys, &mut out, 2.0),
                    1 => sampler.accumulate::<true, false, false>(&xs, &ys, &mut out, 2.0),
                    2 => sampler.accumulate::<false, true, false>(&xs, &ys, &mut out, 2.0),
                    3 => sampler.accumulate::<true, true, false>(&xs, &ys, &mut out, 2.0),
                    4 => sampler.accumulate::<false, false, true>(&xs, &ys, &mut out, 2.0),
                    5 => sampler.accumulate::<true, false, true>(&xs, &ys, &mut out, 2.0),
                    6 => sampler.accumulate::<false, true, true>(&xs, &ys, &mut out, 2.0),
                    _ => sampler.accumulate::<true, true, true>(&xs, &ys, &mut out, 2.0),
                }
                for k in 0..n {
                    let pick = |on: bool, v: f32| if on { v.to_bits() } else { 0.0f32.to_bits() };
                    assert_eq!(s2[k].to_bits(), pick(mask & 1 != 0, s[k]));
                    assert_eq!(d2[k].to_bits(), pick(mask & 2 != 0, d[k]));
                    assert_eq!(t2[k].to_bits(), pick(mask & 4 != 0, t[k]));
                    assert_eq!(l2[k], mask & 4 != 0 && lethal[k]);
                }
            }
        }
    }

    /// Regression (found by `props::sampler_matches_f64_reference_on_every_path`):
    /// values near `f32::MAX` were accepted and sampled to -inf between corners of
    /// opposite sign; they are now refused, and the largest accepted ones sample finite.
    #[test]
    fn values_near_f32_max_are_rejected_and_the_largest_accepted_sample_finite() {
        let huge = [f32::MAX, -f32::MAX, 0.0, 1.0];
        let err = Costmap::new(&[("stable", &huge)], 2, 2, 1.0, [0.0, 0.0], 0.0).unwrap_err();
        assert!(matches!(err, Error::Value { ref name, .. } if name == "layers[\"stable\"]"));
        let big = [MAX_ABS_VALUE, -MAX_ABS_VALUE, -MAX_ABS_VALUE, MAX_ABS_VALUE];
        let map = Costmap::new(&[("stable", &big)], 2, 2, 1.0, [0.0, 0.0], 0.0).unwrap();
        for (x, y) in [(0.75, 0.5), (1.0, 1.0), (1.3, 0.6), (0.5, 1.5)] {
            let s = map.sample(x, y)[STABLE];
            assert!(s.is_finite() && s.abs() <= MAX_ABS_VALUE * 1.0001, "{s}");
        }
    }

    #[test]
    fn oversized_maps_are_rejected() {
        let data = vec![0.0; 4];
        assert!(Costmap::new(&[("stable", &data)], 2, 2, 1.0, [0.0, 0.0], 0.0).is_ok());
        let err =
            Costmap::default().assign(&[("stable", &data)], MAX_SIDE + 1, 1, 1.0, [0.0, 0.0], 0.0);
        assert!(err.is_err());
        let err =
            Costmap::default().assign(&[("stable", &data)], usize::MAX, 2, 1.0, [0.0, 0.0], 0.0);
        assert!(err.is_err());
    }
}

/// Property tests: the batch sampler against an f64 reference of the documented
/// convention on random maps and points (every CPU path, bit for bit), and
/// construction from arbitrary input either succeeding or failing with an `Error`.
#[cfg(test)]
mod props {
    use super::*;
    use crate::simd::{supported_paths, with_path};
    use proptest::prelude::*;

    /// A layer value: mostly ordinary, sometimes zero, signed zero or huge.
    fn layer_value() -> impl Strategy<Value = f32> {
        prop_oneof![
            6 => -1.0e3f32..1.0e3,
            1 => Just(0.0f32),
            1 => Just(-0.0f32),
            1 => -1.0e30f32..1.0e30,
            1 => prop_oneof![Just(MAX_ABS_VALUE), Just(-MAX_ABS_VALUE)],
        ]
    }

    /// A query coordinate in map units: `(kind, fraction)` becomes a point inside,
    /// on an edge, just outside, far away or non-finite (`query`).
    fn query_kind() -> impl Strategy<Value = (u8, f32)> {
        (0u8..12, -0.3f32..1.3)
    }

    /// The coordinate of `(kind, fraction)` along an axis from `origin` of `cells`
    /// cells of `res`.
    fn query(kind: u8, fraction: f32, origin: f32, cells: usize, res: f32) -> f32 {
        let size = cells as f32 * res;
        let centre = |k: usize| origin + (k as f32 + 0.5) * res;
        match kind {
            0..=4 => origin + fraction * size,
            5 => origin,
            6 => origin + size,
            7 => (origin + size).next_down(),
            8 => centre(((fraction.abs() * cells as f32) as usize).min(cells - 1)),
            9 => f32::NAN,
            10 => {
                if fraction < 0.5 {
                    f32::INFINITY
                } else {
                    f32::NEG_INFINITY
                }
            }
            _ => {
                if fraction < 0.5 {
                    1.0e30
                } else {
                    -f32::MAX
                }
            }
        }
    }

    /// The documented convention in f64: cell `(i, j)` covers
    /// `[x0 + j res, x0 + (j + 1) res) x [y0 + i res, y0 + (i + 1) res)`, values sit
    /// at the centres, bilinear between centres clamped to the edge cells inside,
    /// `outside_value` outside (NaN is outside). Returns whether the point is inside,
    /// the clamped bilinear value (what an inside point reads; also defined for a
    /// point outside, for the edge case) and the continuous cell coordinates
    /// `(u, v)` (centres at integers).
    fn reference(
        layer: &[f32],
        rows: usize,
        cols: usize,
        res: f32,
        origin: [f32; 2],
        x: f32,
        y: f32,
    ) -> (bool, f64, f64, f64) {
        let (res, x0, y0) = (f64::from(res), f64::from(origin[0]), f64::from(origin[1]));
        let u = (f64::from(x) - x0) / res - 0.5;
        let v = (f64::from(y) - y0) / res - 0.5;
        let inside = u >= -0.5 && u < cols as f64 - 0.5 && v >= -0.5 && v < rows as f64 - 0.5;
        // NaN clamps to NaN and floors to cell 0: a value nobody reads.
        let uc = u.clamp(0.0, cols as f64 - 1.0);
        let vc = v.clamp(0.0, rows as f64 - 1.0);
        let (j0, i0) = (uc.floor() as usize, vc.floor() as usize);
        let (j1, i1) = ((j0 + 1).min(cols - 1), (i0 + 1).min(rows - 1));
        let (fu, fv) = (uc - j0 as f64, vc - i0 as f64);
        let at = |i: usize, j: usize| f64::from(layer[i * cols + j]);
        let value = at(i0, j0) * (1.0 - fu) * (1.0 - fv)
            + at(i0, j1) * fu * (1.0 - fv)
            + at(i1, j0) * (1.0 - fu) * fv
            + at(i1, j1) * fu * fv;
        (inside, value, u, v)
    }

    /// The sampler's output on every supported CPU path, which must agree bit for
    /// bit (`simd`: every path computes the same operations in the same order).
    fn sample_all_paths(map: &Costmap, xs: &[f32], ys: &[f32]) -> [Vec<f32>; NUM_LAYERS] {
        let n = xs.len();
        let run = || {
            let (mut s, mut d, mut t, mut lethal) =
                (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![false; n]);
            map.accumulate(xs, ys, &mut s, &mut d, &mut t, f32::INFINITY, &mut lethal);
            assert!(
                lethal.iter().all(|l| !l),
                "nothing reaches an infinite threshold"
            );
            [s, d, t]
        };
        let mut results = supported_paths()
            .into_iter()
            .map(|p| (p, with_path(p, run).expect("a supported path")));
        let (first_path, first) = results.next().expect("portable is always supported");
        for (path, other) in results {
            for l in 0..NUM_LAYERS {
                for k in 0..n {
                    assert_eq!(
                        first[l][k].to_bits(),
                        other[l][k].to_bits(),
                        "layer {l}, point ({}, {}): {first_path} {} vs {path} {}",
                        xs[k],
                        ys[k],
                        first[l][k],
                        other[l][k],
                    );
                }
            }
        }
        first
    }

    proptest! {
        // proptest's default: 256 cases, or `PROPTEST_CASES` for the long run.
        #![proptest_config(ProptestConfig::default())]

        /// Inside points match the f64 reference within an f32 error bound, outside
        /// (and NaN) points read `outside_value` (0 for absent layers), every CPU
        /// path gives the same bits and nothing is NaN.
        #[test]
        fn sampler_matches_f64_reference_on_every_path(
            rows in 1usize..10,
            cols in 1usize..10,
            res in prop_oneof![0.05f32..5.0, 1.0e-3f32..1.0e-2, 10.0f32..1.0e3],
            origin in (-1.0e4f32..1.0e4, -1.0e4f32..1.0e4),
            outside in prop_oneof![-1.0e3f32..1.0e3, Just(f32::MAX), Just(-1.0e30f32)],
            present in (any::<bool>(), any::<bool>(), any::<bool>()),
            values in proptest::collection::vec(layer_value(), 3 * 81),
            points in proptest::collection::vec((query_kind(), query_kind()), 1..80),
        ) {
            let origin = [origin.0, origin.1];
            let cells = rows * cols;
            let data: Vec<&[f32]> = (0..NUM_LAYERS).map(|l| &values[l * 81..][..cells]).collect();
            let present = [present.0, present.1, present.2 || !(present.0 || present.1)];
            let layers: Vec<(&str, &[f32])> = (0..NUM_LAYERS)
                .filter(|&l| present[l])
                .map(|l| (LAYER_NAMES[l], data[l]))
                .collect();
            let map = Costmap::new(&layers, rows, cols, res, origin, outside).unwrap();
            let xs: Vec<f32> = points
                .iter()
                .map(|&((kind, f), _)| query(kind, f, origin[0], cols, res))
                .collect();
            let ys: Vec<f32> = points
                .iter()
                .map(|&(_, (kind, f))| query(kind, f, origin[1], rows, res))
                .collect();
            let got = sample_all_paths(&map, &xs, &ys);
            for l in 0..NUM_LAYERS {
                let max_abs = data[l].iter().fold(0.0f64, |m, v| m.max(f64::from(v.abs())));
                for k in 0..xs.len() {
                    let g = got[l][k];
                    prop_assert!(!g.is_nan(), "NaN at ({}, {}) layer {}", xs[k], ys[k], l);
                    if !present[l] {
                        prop_assert_eq!(g.to_bits(), 0.0f32.to_bits());
                        continue;
                    }
                    let (inside, want, u, v) =
                        reference(data[l], rows, cols, res, origin, xs[k], ys[k]);
                    // f32 cell coordinates are off by a few ulps of |u| + 1: on the
                    // map's edge either answer is right; inside, that error times the
                    // corner spread plus a few roundings of the corner values.
                    let eps = f64::from(f32::EPSILON);
                    let du = 4.0 * eps * (u.abs() + 1.0);
                    let dv = 4.0 * eps * (v.abs() + 1.0);
                    let near = |c: f64, size: usize, d: f64| {
                        (c + 0.5).abs() <= d || (c - (size as f64 - 0.5)).abs() <= d
                    };
                    let on_edge = near(u, cols, du) || near(v, rows, dv);
                    let tol = max_abs * (2.0 * (du + dv) + 8.0 * eps);
                    let reads_inside = (f64::from(g) - want).abs() <= tol;
                    if on_edge {
                        prop_assert!(
                            g == outside || reads_inside,
                            "edge ({}, {}) layer {}: {} vs {} or {}", xs[k], ys[k], l, g, want,
                            outside
                        );
                    } else if inside {
                        prop_assert!(
                            reads_inside,
                            "({}, {}) layer {}: {} vs {} (tol {})", xs[k], ys[k], l, g, want, tol
                        );
                    } else {
                        prop_assert_eq!(g, outside, "({}, {}) layer {}", xs[k], ys[k], l);
                    }
                    let s = map.sample(xs[k], ys[k]);
                    prop_assert_eq!(s[l].to_bits(), g.to_bits());
                }
            }
        }

        /// Maps at extreme (finite, accepted) scales: whatever the point, a sample
        /// is never NaN, and is `outside_value` or within the layer's value range.
        #[test]
        fn extreme_maps_sample_within_the_value_range(
            rows in prop_oneof![1usize..4, 200usize..300],
            cols in prop_oneof![1usize..4, 200usize..300],
            res in prop_oneof![
                Just(f32::MIN_POSITIVE), 1.0e-30f32..1.0e-20, 1.0e20f32..1.0e30, Just(f32::MAX)
            ],
            origin in prop_oneof![
                Just([0.0f32, 0.0]), Just([f32::MAX, -f32::MAX]), Just([-1.0e30, 1.0e30])
            ],
            fill in layer_value(),
            spread in layer_value(),
            points in proptest::collection::vec((query_kind(), query_kind()), 1..40),
        ) {
            let cells = rows * cols;
            let data: Vec<f32> = (0..cells).map(|c| if c % 3 == 0 { spread } else { fill }).collect();
            let map = Costmap::new(&[("stable", &data)], rows, cols, res, origin, -7.0).unwrap();
            let (lo, hi) = (fill.min(spread), fill.max(spread));
            let xs: Vec<f32> =
                points.iter().map(|&((kind, f), _)| query(kind, f, origin[0], cols, res)).collect();
            let ys: Vec<f32> =
                points.iter().map(|&(_, (kind, f))| query(kind, f, origin[1], rows, res)).collect();
            let got = sample_all_paths(&map, &xs, &ys);
            for (k, &g) in got[STABLE].iter().enumerate() {
                let slack = f64::from(f32::EPSILON) * f64::from(lo.abs().max(hi.abs()));
                prop_assert!(
                    g == -7.0
                        || (f64::from(g) >= f64::from(lo) - slack
                            && f64::from(g) <= f64::from(hi) + slack),
                    "({}, {}): {} not in [{}, {}]", xs[k], ys[k], g, lo, hi
                );
            }
        }

        /// Any construction input gives `Ok` exactly when it is valid by the
        /// documented rules, an `Error` otherwise (never a panic), and a failed
        /// `assign` leaves the map as it was.
        #[test]
        fn construction_is_ok_exactly_for_valid_input(
            rows in prop_oneof![0usize..4, Just(MAX_SIDE), Just(MAX_SIDE + 1), Just(usize::MAX)],
            cols in prop_oneof![0usize..4, Just(1usize << 9), Just(usize::MAX / 2 + 1)],
            res in prop_oneof![
                0.1f32..2.0, Just(0.0f32), Just(-1.0f32), Just(f32::NAN), Just(f32::INFINITY)
            ],
            origin_bad in prop_oneof![4 => Just(None), 1 => Just(Some(f32::NAN)),
                                      1 => Just(Some(f32::NEG_INFINITY))],
            outside in prop_oneof![4 => Just(1.0f32), 1 => Just(f32::NAN), 1 => Just(f32::INFINITY)],
            names in proptest::collection::vec(
                prop_oneof![Just("stable"), Just("stable_std"), Just("track"), Just("bogus"),
                            Just("")],
                0..4,
            ),
            len_delta in prop_oneof![4 => Just(0isize), 1 => -2isize..3],
            poison in prop_oneof![4 => Just(None), 1 => Just(Some(f32::NAN)),
                                  1 => Just(Some(f32::INFINITY)), 1 => Just(Some(-f32::MAX)),
                                  1 => Just(Some(MAX_ABS_VALUE))],
        ) {
            let origin = [origin_bad.unwrap_or(0.5), -3.0];
            let cells = rows.checked_mul(cols);
            // Data of the right length only for small maps (huge ones cannot be held).
            let len = match cells {
                Some(c) if c <= 16 => (c as isize + len_delta).max(0) as usize,
                _ => 3,
            };
            let mut data = vec![0.25f32; len];
            if let (Some(v), Some(first)) = (poison, data.first_mut()) {
                *first = v;
            }
            let layers: Vec<(&str, &[f32])> = names.iter().map(|&n| (n, data.as_slice())).collect();
            let known = names.iter().all(|n| LAYER_NAMES.contains(n));
            let distinct = (0..names.len()).all(|i| !names[..i].contains(&names[i]));
            let valid = res.is_finite() && res > 0.0
                && origin_bad.is_none()
                && outside.is_finite()
                && rows > 0 && cols > 0
                && rows <= MAX_SIDE && cols <= MAX_SIDE
                && cells.is_some_and(|c| c <= MAX_CELLS && c == len)
                && !names.is_empty() && known && distinct
                && (len == 0 || poison.is_none_or(|v| v.abs() <= MAX_ABS_VALUE));
            let mut map = Costmap::new(&[("track", &[9.0f32])], 1, 1, 1.0, [0.0, 0.0], 2.0).unwrap();
            let before = map.clone();
            let result = map.assign(&layers, rows, cols, res, origin, outside);
            prop_assert_eq!(result.is_ok(), valid, "{:?}", result);
            prop_assert_eq!(Costmap::new(&layers, rows, cols, res, origin, outside).is_ok(), valid);
            if valid {
                prop_assert_eq!((map.rows(), map.cols()), (rows, cols));
                for (name, values) in &layers {
                    prop_assert_eq!(&map.layer(layer_index(name).unwrap()), values);
                }
            } else {
                prop_assert_eq!(map, before);
            }
        }
    }
}
