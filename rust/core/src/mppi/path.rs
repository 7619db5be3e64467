//! A reference path (polyline) with arc length, and an incremental nearest-segment
//! tracker: rollouts move continuously, so each sample's nearest segment is found
//! by a local search from the previous step's, O(1) amortised per step.

use crate::error::{ensure_finite, Error, Result};
use crate::fastmath::{clamp, fma};

/// The most distinct waypoints a path may have: the batch tracker indexes segments
/// with `u32`.
pub const MAX_POINTS: usize = 1 << 30;
/// The largest waypoint coordinate in magnitude. float32 spacing there is 64 m, so
/// no real path lies beyond; and far beyond it (~1e19 m) squared segment lengths
/// overflow, which made projections of finite points NaN (a waypoint at 3.4e38 m).
pub const MAX_ABS_COORD_M: f32 = 1.0e9;

#[derive(Debug, Clone, PartialEq)]
pub struct ReferencePath {
    points: Vec<[f32; 2]>,
    /// Arc length at each point.
    arc_m: Vec<f32>,
    /// Per segment: start, direction `b - a`, `1 / |b - a|^2` (0 if degenerate) and
    /// length, precomputed so a projection needs no division or square root.
    segments: Vec<Segment>,
    /// The segments again as structure-of-arrays for the batch tracker's gathers.
    lanes: SegmentLanes,
}

/// The segments again, laid out for the batch tracker's gathers (same values bit
/// for bit).
#[derive(Debug, Clone, PartialEq, Default)]
struct SegmentLanes {
    /// Segment `i` runs from point `i` to point `i + 1` (so its direction is their
    /// difference, as in `Segment`). Padded with the last point to
    /// `num_segments + 4` entries for the tracker's window. Separate x and y: one
    /// 64-bit gather per point would halve the loop's vector width.
    point_x: Vec<f32>,
    point_y: Vec<f32>,
    inv_len_sq: Vec<f32>,
    len: Vec<f32>,
    /// Arc length at each segment's start.
    arc: Vec<f32>,
}

/// Per-sample cache of the batch tracker, `n` values each: around the sample's
/// current segment `h`, the points `h - 1 ..= h + 3` (`p[j]` is point `h - 1 + j`)
/// and the inverse squared lengths of segments `h - 1 ..= h + 2` (`inv[j]` of
/// segment `h - 1 + j`), indices clamped to the path. A step needs only these; as
/// it moves at most one segment, the window then shifts by one and gathers the
/// one point and length it adds, which nothing in the step waits for.
///
/// A sample whose walk goes on past what one step settles is left "open": its hint
/// becomes the segment the walk has provably reached (two ahead, or one back), its
/// window stays that of the previous hint, and `forward[k]` says which way it goes,
/// so that `refine_batch` can shift the window there with a few gathers.
#[derive(Debug, Default)]
pub(crate) struct TrackWindow {
    px: [Vec<f32>; 5],
    py: [Vec<f32>; 5],
    inv: [Vec<f32>; 4],
    forward: Vec<bool>,
}

impl TrackWindow {
    pub fn new(n: usize) -> Self {
        Self {
            px: std::array::from_fn(|_| vec![0.0; n]),
            py: std::array::from_fn(|_| vec![0.0; n]),
            inv: std::array::from_fn(|_| vec![0.0; n]),
            forward: vec![false; n],
        }
    }
}

/// Squared distance from `(x, y)` to the segment from `a` to `b`: the same
/// arithmetic as `ReferencePath::project_on`.
#[inline(always)]
fn distance_sq_to(a: (f32, f32), b: (f32, f32), inv_len_sq: f32, x: f32, y: f32) -> f32 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (rx, ry) = (x - a.0, y - a.1);
    let s = clamp(fma(rx, dx, ry * dy) * inv_len_sq, 0.0, 1.0);
    let (px, py) = (fma(s, dx, -rx), fma(s, dy, -ry));
    fma(px, px, py * py)
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Segment {
    start: [f32; 2],
    direction: [f32; 2],
    inv_len_sq: f32,
    len: f32,
}

/// Where a point projects on the path.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    pub segment: usize,
    pub distance_sq_m2: f32,
    pub arc_m: f32,
}

impl ReferencePath {
    /// `points`: `(N, 2)` world-frame waypoints, N >= 1, each coordinate finite and
    /// within [`MAX_ABS_COORD_M`]; repeated points are dropped.
    pub fn new(points: &[[f32; 2]]) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::shape("waypoints_xy", "(N, 2) with N >= 1", "(0, 2)"));
        }
        for (i, p) in points.iter().enumerate() {
            ensure_finite("waypoints_xy", p)?;
            if p.iter().any(|v| v.abs() > MAX_ABS_COORD_M) {
                return Err(Error::value(
                    "waypoints_xy",
                    format!(
                        "coordinates must be within +-{MAX_ABS_COORD_M:e} m, got {p:?} at point {i}"
                    ),
                ));
            }
        }
        let mut kept: Vec<[f32; 2]> = vec![points[0]];
        let mut arc_m = vec![0.0];
        for p in &points[1..] {
            let q = kept[kept.len() - 1];
            let len = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
            if len > 1e-6 {
                kept.push(*p);
                arc_m.push(arc_m[arc_m.len() - 1] + len);
            }
        }
        if kept.len() > MAX_POINTS {
            return Err(Error::shape(
                "waypoints_xy",
                format!("(N, 2) with at most {MAX_POINTS} distinct points"),
                format!("({}, 2)", kept.len()),
            ));
        }
        let segments: Vec<Segment> = (0..kept.len().saturating_sub(1).max(1))
            .map(|i| {
                let a = kept[i];
                let b = kept[(i + 1).min(kept.len() - 1)];
                let direction = [b[0] - a[0], b[1] - a[1]];
                let len_sq = direction[0] * direction[0] + direction[1] * direction[1];
                Segment {
                    start: a,
                    direction,
                    inv_len_sq: if len_sq > 0.0 { 1.0 / len_sq } else { 0.0 },
                    len: len_sq.sqrt(),
                }
            })
            .collect();
        let padded = |i: usize| kept[i.min(kept.len() - 1)];
        let lanes = SegmentLanes {
            point_x: (0..segments.len() + 4).map(|i| padded(i)[0]).collect(),
            point_y: (0..segments.len() + 4).map(|i| padded(i)[1]).collect(),
            inv_len_sq: segments.iter().map(|s| s.inv_len_sq).collect(),
            len: segments.iter().map(|s| s.len).collect(),
            arc: arc_m[..segments.len()].to_vec(),
        };
        Ok(Self {
            points: kept,
            arc_m,
            segments,
            lanes,
        })
    }

    pub fn points(&self) -> &[[f32; 2]] {
        &self.points
    }

    pub fn goal(&self) -> [f32; 2] {
        self.points[self.points.len() - 1]
    }

    pub fn length_m(&self) -> f32 {
        self.arc_m[self.arc_m.len() - 1]
    }

    fn num_segments(&self) -> usize {
        self.segments.len()
    }

    /// Projection onto segment `i` (a single-point path is one degenerate segment).
    #[inline(always)]
    fn project_on(&self, i: usize, x: f32, y: f32) -> Projection {
        let seg = &self.segments[i];
        let (rx, ry) = (x - seg.start[0], y - seg.start[1]);
        let s = (fma(rx, seg.direction[0], ry * seg.direction[1]) * seg.inv_len_sq).clamp(0.0, 1.0);
        let (px, py) = (fma(s, seg.direction[0], -rx), fma(s, seg.direction[1], -ry));
        Projection {
            segment: i,
            distance_sq_m2: fma(px, px, py * py),
            arc_m: fma(s, seg.len, self.arc_m[i]),
        }
    }

    /// Global nearest projection (used once per command for the current state).
    pub fn project(&self, x: f32, y: f32) -> Projection {
        (0..self.num_segments())
            .map(|i| self.project_on(i, x, y))
            .min_by(|a, b| a.distance_sq_m2.total_cmp(&b.distance_sq_m2))
            .expect("a path has at least one segment")
    }

    /// Local search from segment `hint`: walk forward while the next segment is no
    /// farther, then back while the previous one is closer. A NaN distance (a
    /// non-finite point) compares false, so such a point stays on its hint.
    #[inline]
    pub fn track(&self, hint: usize, x: f32, y: f32) -> Projection {
        let last = self.num_segments() - 1;
        let mut best = self.project_on(hint.min(last), x, y);
        while best.segment < last {
            let next = self.project_on(best.segment + 1, x, y);
            if next.distance_sq_m2 <= best.distance_sq_m2 {
                best = next;
            } else {
                break;
            }
        }
        while best.segment > 0 {
            let prev = self.project_on(best.segment - 1, x, y);
            if prev.distance_sq_m2 < best.distance_sq_m2 {
                best = prev;
            } else {
                break;
            }
        }
        best
    }

    /// Point `i` (clamped to the padding) and the inverse squared length of
    /// segment `i` (clamped to the path), for signed `i`.
    fn window_values(&self, i: isize) -> (f32, f32, f32) {
        let lanes = &self.lanes;
        let last = lanes.inv_len_sq.len() as isize - 1;
        let p = i.clamp(0, last + 4) as usize;
        let s = i.clamp(0, last) as usize;
        (lanes.point_x[p], lanes.point_y[p], lanes.inv_len_sq[s])
    }

    /// Sets every sample's window (see `TrackWindow`) to segment `segment`.
    pub(crate) fn fill_window(&self, segment: u32, window: &mut TrackWindow) {
        let h = segment.min(self.lanes.inv_len_sq.len() as u32 - 1) as isize;
        for j in 0..5 {
            let (x, y, inv) = self.window_values(h - 1 + j as isize);
            window.px[j].fill(x);
            window.py[j].fill(y);
            if j < 4 {
                window.inv[j].fill(inv);
            }
        }
    }

    /// Sets sample `k`'s window to segment `segment`.
    pub(crate) fn set_window(&self, k: usize, segment: usize, window: &mut TrackWindow) {
        let h = segment.min(self.lanes.inv_len_sq.len() - 1) as isize;
        for j in 0..5 {
            let (x, y, inv) = self.window_values(h - 1 + j as isize);
            window.px[j][k] = x;
            window.py[j][k] = y;
            if j < 4 {
                window.inv[j][k] = inv;
            }
        }
    }

    /// One tracking step for a batch of samples: the same result as
    /// `track(hints[k], xs[k], ys[k])` for every `k`, written back into `hints[k]`
    /// (segment) and `distance_sq_m2[k]`, except for samples whose walk goes on
    /// past what one step settles: those are left open (see `TrackWindow`) and
    /// flagged in `unresolved[k]`, for the caller to go on with `refine_batch`, or
    /// to finish with `track(hints[k])` and `set_window` (the walk from the reached
    /// segment ends where the walk from the old hint would). Returns the number
    /// flagged. `window` must hold each sample's window of segment `hints[k]`.
    ///
    /// Branch-free so that it vectorises in the caller's kernel: every sample
    /// projects on its hint, the next segment, and the one after the next (moving
    /// forward) or before the hint (otherwise); that settles all samples that move
    /// at most one segment forward or stay. Every backward move is left open.
    #[inline(always)]
    pub(crate) fn track_batch(
        &self,
        xs: &[f32],
        ys: &[f32],
        hints: &mut [u32],
        window: &mut TrackWindow,
        distance_sq_m2: &mut [f32],
        unresolved: &mut [bool],
    ) -> u32 {
        self.track_window::<false>(xs, ys, hints, window, distance_sq_m2, unresolved)
    }

    /// Carries on the walks `track_batch` (or an earlier `refine_batch`) left open:
    /// shifts each open sample's window to its reached segment (two gathered
    /// points and lengths forward, one back) and runs the same step from there;
    /// settled samples are left as they are. Returns the number still open. Each
    /// call moves an open walk on by at least one segment (two forward), so dense
    /// paths, where a step crosses several segments, stay vectorised.
    #[inline(always)]
    pub(crate) fn refine_batch(
        &self,
        xs: &[f32],
        ys: &[f32],
        hints: &mut [u32],
        window: &mut TrackWindow,
        distance_sq_m2: &mut [f32],
        unresolved: &mut [bool],
    ) -> u32 {
        self.track_window::<true>(xs, ys, hints, window, distance_sq_m2, unresolved)
    }

    #[inline(always)]
    fn track_window<const REFINE: bool>(
        &self,
        xs: &[f32],
        ys: &[f32],
        hints: &mut [u32],
        window: &mut TrackWindow,
        distance_sq_m2: &mut [f32],
        unresolved: &mut [bool],
    ) -> u32 {
        #[cfg(target_arch = "x86_64")]
        if crate::simd::path() == crate::simd::Path::Avx2 {
            // SAFETY: the path is only selected on CPUs with AVX2 and FMA.
            return unsafe {
                avx2::track_window::<REFINE>(
                    self,
                    xs,
                    ys,
                    hints,
                    window,
                    distance_sq_m2,
                    unresolved,
                )
            };
        }
        self.track_window_portable::<REFINE>(xs, ys, hints, window, distance_sq_m2, unresolved, 0)
    }

    /// [`Self::track_window`] on samples `from..` (as the auto-vectorised loop).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn track_window_portable<const REFINE: bool>(
        &self,
        xs: &[f32],
        ys: &[f32],
        hints: &mut [u32],
        window: &mut TrackWindow,
        distance_sq_m2: &mut [f32],
        unresolved: &mut [bool],
        from: usize,
    ) -> u32 {
        let n = xs.len();
        let [x0, x1, x2, x3, x4] = window.px.each_mut().map(|v| &mut v[from..n]);
        let [y0, y1, y2, y3, y4] = window.py.each_mut().map(|v| &mut v[from..n]);
        let [i0, i1, i2, i3] = window.inv.each_mut().map(|v| &mut v[from..n]);
        let (xs, ys, hints) = (&xs[from..], &ys[from..n], &mut hints[from..n]);
        let (distance_sq_m2, unresolved) = (&mut distance_sq_m2[from..n], &mut unresolved[from..n]);
        self.track_lanes::<REFINE>(
            xs,
            ys,
            hints,
            x0,
            x1,
            x2,
            x3,
            x4,
            y0,
            y1,
            y2,
            y3,
            y4,
            i0,
            i1,
            i2,
            i3,
            &mut window.forward[from..n],
            distance_sq_m2,
            unresolved,
        )
    }

    /// The loop. Every slice is a separate function argument: only those carry
    /// the no-alias facts the vectoriser needs (a tuple or struct of them does
    /// not). `REFINE`: only the open samples take part, from their reached
    /// segment (see `refine_batch`).
    #[allow(clippy::too_many_arguments)]
    #[inline(always)]
    fn track_lanes<const REFINE: bool>(
        &self,
        xs: &[f32],
        ys: &[f32],
        hints: &mut [u32],
        x0: &mut [f32],
        x1: &mut [f32],
        x2: &mut [f32],
        x3: &mut [f32],
        x4: &mut [f32],
        y0: &mut [f32],
        y1: &mut [f32],
        y2: &mut [f32],
        y3: &mut [f32],
        y4: &mut [f32],
        i0: &mut [f32],
        i1: &mut [f32],
        i2: &mut [f32],
        i3: &mut [f32],
        forward_open: &mut [bool],
        distance_sq_m2: &mut [f32],
        unresolved: &mut [bool],
    ) -> u32 {
        let n = xs.len();
        let (ys, hints, distance_sq_m2, unresolved) = (
            &ys[..n],
            &mut hints[..n],
            &mut distance_sq_m2[..n],
            &mut unresolved[..n],
        );
        let forward_open = &mut forward_open[..n];
        let (x0, x1, x2, x3, x4) = (
            &mut x0[..n],
            &mut x1[..n],
            &mut x2[..n],
            &mut x3[..n],
            &mut x4[..n],
        );
        let (y0, y1, y2, y3, y4) = (
            &mut y0[..n],
            &mut y1[..n],
            &mut y2[..n],
            &mut y3[..n],
            &mut y4[..n],
        );
        let (i0, i1, i2, i3) = (&mut i0[..n], &mut i1[..n], &mut i2[..n], &mut i3[..n]);
        let lanes = &self.lanes;
        let m = lanes.inv_len_sq.len();
        // A path has at least one segment, and segment counts fit in 30 bits;
        // stated here (outside the loop) so that the compiler drops the bounds
        // checks after the `min`s below. The (no-op) masks tell it the indices fit
        // in 31 bits, so that the gathers use 32-bit indices.
        assert!(m > 0 && m <= MAX_POINTS);
        let last = (m - 1) as u32;
        let (px, py) = (
            &lanes.point_x[..=last as usize + 4],
            &lanes.point_y[..=last as usize + 4],
        );
        let inv = &lanes.inv_len_sq[..=last as usize];
        let point = |i: u32| {
            let i = (i & 0x7FFF_FFFF).min(last + 4) as usize;
            (px[i], py[i])
        };
        let inv_at = |i: u32| inv[(i & 0x7FFF_FFFF).min(last) as usize];
        let mut count = 0u32;
        for k in 0..n {
            let (x, y) = (xs[k], ys[k]);
            let h = hints[k].min(last);
            let old_p = [
                (x0[k], y0[k]),
                (x1[k], y1[k]),
                (x2[k], y2[k]),
                (x3[k], y3[k]),
                (x4[k], y4[k]),
            ];
            let old_q = [i0[k], i1[k], i2[k], i3[k]];
            // Refining: the window is that of the previous hint, two segments
            // back (forward walk) or one ahead (backward walk); shift it to `h`.
            let active = !REFINE || unresolved[k];
            let (p, q) = if REFINE {
                if forward_open[k] {
                    (
                        [old_p[2], old_p[3], old_p[4], point(h + 2), point(h + 3)],
                        [old_q[2], old_q[3], inv_at(h + 1), inv_at(h + 2)],
                    )
                } else {
                    // At h = 0 this is the window of segment 0 (its points clamp).
                    let before = h.saturating_sub(1);
                    (
                        [point(before), old_p[0], old_p[1], old_p[2], old_p[3]],
                        [inv_at(before), old_q[0], old_q[1], old_q[2]],
                    )
                }
            } else {
                (old_p, old_q)
            };
            let d0 = distance_sq_to(p[1], p[2], q[1], x, y);
            // Segment h + 1 (unused when h == last).
            let next = (h + 1).min(last);
            let d1 = distance_sq_to(p[2], p[3], q[2], x, y);
            let forward = h < last && d1 <= d0;
            let third = if forward {
                (h + 2).min(last)
            } else {
                h.saturating_sub(1)
            };
            // Forward: segment h + 2; otherwise segment h - 1. Only used where that
            // segment exists.
            let d3 = if forward {
                distance_sq_to(p[3], p[4], q[3], x, y)
            } else {
                distance_sq_to(p[0], p[1], q[0], x, y)
            };
            let backward = !forward && h > 0 && d3 < d0;
            // Forward stops at `next` unless the one after is no farther. A
            // backward move is left open: it settles only on segment 0 (rare), and
            // shifting windows back as well would cost every step a second select
            // per window row.
            let open = (forward && next < last && d3 <= d1) || backward;
            let (segment, d) = if open {
                // An open walk has reached `third` (h + 2 or h - 1).
                (third, d3)
            } else if forward {
                (next, d1)
            } else {
                (h, d0)
            };
            // Shift the window by a settled move ahead: it gains point h + 4 and
            // segment h + 3. An open walk keeps the window of `h` (for
            // `refine_batch`).
            let ahead = forward && !open;
            // Only a moving window reads: masked gathers skip the others' loads.
            let (gx, gy) = if ahead { point(h + 4) } else { (0.0, 0.0) };
            let gi = if ahead { inv_at(h + 3) } else { 0.0 };
            let shifted_p = if ahead {
                [p[1], p[2], p[3], p[4], (gx, gy)]
            } else {
                p
            };
            let shifted_q = if ahead { [q[1], q[2], q[3], gi] } else { q };
            // Settled samples of a refining pass keep everything.
            let new_p = if active { shifted_p } else { old_p };
            let new_q = if active { shifted_q } else { old_q };
            (x0[k], x1[k], x2[k], x3[k], x4[k]) =
                (new_p[0].0, new_p[1].0, new_p[2].0, new_p[3].0, new_p[4].0);
            (y0[k], y1[k], y2[k], y3[k], y4[k]) =
                (new_p[0].1, new_p[1].1, new_p[2].1, new_p[3].1, new_p[4].1);
            (i0[k], i1[k], i2[k], i3[k]) = (new_q[0], new_q[1], new_q[2], new_q[3]);
            let still_open = active && open;
            hints[k] = if active { segment } else { hints[k] };
            distance_sq_m2[k] = if active { d } else { distance_sq_m2[k] };
            forward_open[k] = if active { forward } else { forward_open[k] };
            unresolved[k] = still_open;
            count += u32::from(still_open);
        }
        count
    }

    /// Arc length of each sample's projection on segment `segments[k]`, as
    /// `track` reports it.
    #[inline(always)]
    pub(crate) fn arc_batch(&self, xs: &[f32], ys: &[f32], segments: &[u32], arc_m: &mut [f32]) {
        let n = xs.len();
        let (ys, segments, arc_m) = (&ys[..n], &segments[..n], &mut arc_m[..n]);
        let lanes = &self.lanes;
        let m = lanes.inv_len_sq.len();
        assert!(m > 0 && m <= MAX_POINTS);
        let last = (m - 1) as u32;
        let end = last as usize;
        let (px, py) = (&lanes.point_x[..=end + 4], &lanes.point_y[..=end + 4]);
        let (inv, len, arc) = (
            &lanes.inv_len_sq[..=end],
            &lanes.len[..=end],
            &lanes.arc[..=end],
        );
        for k in 0..n {
            let i = (segments[k] & 0x7FFF_FFFF).min(last);
            let j = (i + 1).min(last + 4) as usize;
            let i = i as usize;
            let (dx, dy) = (px[j] - px[i], py[j] - py[i]);
            let (rx, ry) = (xs[k] - px[i], ys[k] - py[i]);
            let s = clamp(fma(rx, dx, ry * dy) * inv[i], 0.0, 1.0);
            arc_m[k] = fma(s, len[i], arc[i]);
        }
    }
}

/// Explicit AVX2 version of the batch tracker's loop. LLVM emits gathers for AVX2
/// only on CPUs it tunes as having fast ones (not x86-64-v3 in general, nor Zen 3
/// even with `-C target-cpu=native`), so the auto-vectorised loop compiles to
/// scalar code with data-dependent branches there: most of the kinematic
/// controller's cost pass on an AVX2 CPU. This is the same loop eight samples at a
/// time, with the same operations (FMAs included) and selects, so it gives the
/// portable loop's bits; the last `n % 8` samples run through the portable loop.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::{
        __m128i, __m256, __m256i, _mm256_add_epi32, _mm256_and_ps, _mm256_and_si256,
        _mm256_andnot_ps, _mm256_blendv_ps, _mm256_castps_si256, _mm256_castsi256_ps,
        _mm256_castsi256_si128, _mm256_cmp_ps, _mm256_cmpeq_epi32, _mm256_cvtepu8_epi32,
        _mm256_extracti128_si256, _mm256_fmadd_ps, _mm256_fmsub_ps, _mm256_i32gather_ps,
        _mm256_loadu_ps, _mm256_loadu_si256, _mm256_mask_i32gather_ps, _mm256_max_epu32,
        _mm256_max_ps, _mm256_min_epu32, _mm256_min_ps, _mm256_movemask_ps, _mm256_mul_ps,
        _mm256_or_ps, _mm256_set1_epi32, _mm256_set1_ps, _mm256_setzero_ps, _mm256_storeu_ps,
        _mm256_storeu_si256, _mm256_sub_epi32, _mm256_sub_ps, _mm256_xor_ps, _mm_loadl_epi64,
        _mm_packs_epi32, _mm_packus_epi16, _mm_storel_epi64, _CMP_LE_OQ, _CMP_LT_OQ,
    };

    use super::{ReferencePath, TrackWindow, MAX_POINTS};

    const V: usize = 8;

    /// `if m { a } else { b }` per lane (`m` all ones or zero).
    #[inline(always)]
    unsafe fn select(m: __m256, a: __m256, b: __m256) -> __m256 {
        _mm256_blendv_ps(b, a, m)
    }

    #[inline(always)]
    unsafe fn select_i(m: __m256, a: __m256i, b: __m256i) -> __m256i {
        _mm256_castps_si256(select(m, _mm256_castsi256_ps(a), _mm256_castsi256_ps(b)))
    }

    /// `super::distance_sq_to`, lane-wise, the same operations.
    #[inline(always)]
    unsafe fn distance_sq(
        a: (__m256, __m256),
        b: (__m256, __m256),
        inv_len_sq: __m256,
        x: __m256,
        y: __m256,
    ) -> __m256 {
        let (dx, dy) = (_mm256_sub_ps(b.0, a.0), _mm256_sub_ps(b.1, a.1));
        let (rx, ry) = (_mm256_sub_ps(x, a.0), _mm256_sub_ps(y, a.1));
        let s = _mm256_mul_ps(_mm256_fmadd_ps(rx, dx, _mm256_mul_ps(ry, dy)), inv_len_sq);
        // `fastmath::clamp(s, 0, 1)`: `max_ps(lo, s)` is `lo > s ? lo : s` and
        // `min_ps(hi, s)` is `hi < s ? hi : s`, NaN and signed zeros alike.
        let s = _mm256_min_ps(_mm256_set1_ps(1.0), _mm256_max_ps(_mm256_setzero_ps(), s));
        let (px, py) = (_mm256_fmsub_ps(s, dx, rx), _mm256_fmsub_ps(s, dy, ry));
        _mm256_fmadd_ps(px, px, _mm256_mul_ps(py, py))
    }

    /// Eight bools as a lane mask.
    #[inline(always)]
    unsafe fn load_bools(p: *const bool) -> __m256 {
        let bytes = _mm_loadl_epi64(p.cast::<__m128i>());
        let wide = _mm256_cvtepu8_epi32(bytes);
        let zero = _mm256_castps_si256(_mm256_setzero_ps());
        _mm256_xor_ps(
            _mm256_castsi256_ps(_mm256_cmpeq_epi32(wide, zero)),
            _mm256_castsi256_ps(_mm256_set1_epi32(-1)),
        )
    }

    /// A lane mask as eight bools (0 or 1).
    #[inline(always)]
    unsafe fn store_bools(p: *mut bool, m: __m256) {
        let ones = _mm256_and_si256(_mm256_castps_si256(m), _mm256_set1_epi32(1));
        let (lo, hi) = (
            _mm256_castsi256_si128(ones),
            _mm256_extracti128_si256::<1>(ones),
        );
        let words = _mm_packs_epi32(lo, hi);
        _mm_storel_epi64(p.cast::<__m128i>(), _mm_packus_epi16(words, words));
    }

    /// `super::ReferencePath::track_window` for AVX2 CPUs.
    ///
    /// # Safety
    /// The CPU supports AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn track_window<const REFINE: bool>(
        path: &ReferencePath,
        xs: &[f32],
        ys: &[f32],
        hints: &mut [u32],
        window: &mut TrackWindow,
        distance_sq_m2: &mut [f32],
        unresolved: &mut [bool],
    ) -> u32 {
        let n = xs.len();
        // The same bounds the portable loop slices to; every pointer below reads
        // or writes lanes `k..k + 8` with `k + 8 <= n`.
        assert!(ys.len() >= n && hints.len() >= n && distance_sq_m2.len() >= n);
        assert!(unresolved.len() >= n && window.forward.len() >= n);
        assert!(window
            .px
            .iter()
            .chain(&window.py)
            .chain(&window.inv)
            .all(|v| v.len() >= n));
        let lanes = &path.lanes;
        let m = lanes.inv_len_sq.len();
        assert!(m > 0 && m <= MAX_POINTS);
        let last = (m - 1) as u32;
        // Gather indices are clamped to these, as in the portable `point`/`inv_at`.
        assert!(lanes.point_x.len() > last as usize + 4 && lanes.point_y.len() > last as usize + 4);
        let (px, py, inv) = (
            lanes.point_x.as_ptr(),
            lanes.point_y.as_ptr(),
            lanes.inv_len_sq.as_ptr(),
        );
        let last_v = _mm256_set1_epi32(last as i32);
        let last4_v = _mm256_set1_epi32((last + 4) as i32);
        let low31 = _mm256_set1_epi32(0x7FFF_FFFF);
        let one = _mm256_set1_epi32(1);
        let zero_i = _mm256_castps_si256(_mm256_setzero_ps());
        let all = _mm256_castsi256_ps(_mm256_set1_epi32(-1));
        let zero = _mm256_setzero_ps();
        let add = |a: __m256i, b: i32| _mm256_add_epi32(a, _mm256_set1_epi32(b));
        let point_index = |i: __m256i| _mm256_min_epu32(_mm256_and_si256(i, low31), last4_v);
        let inv_index = |i: __m256i| _mm256_min_epu32(_mm256_and_si256(i, low31), last_v);
        let point = |i: __m256i| {
            let i = point_index(i);
            (
                _mm256_i32gather_ps::<4>(px, i),
                _mm256_i32gather_ps::<4>(py, i),
            )
        };
        let inv_at = |i: __m256i| _mm256_i32gather_ps::<4>(inv, inv_index(i));
        let w = window;
        let (wx, wy, wi) = (
            w.px.each_mut().map(|v| v.as_mut_ptr()),
            w.py.each_mut().map(|v| v.as_mut_ptr()),
            w.inv.each_mut().map(|v| v.as_mut_ptr()),
        );
        let forward_open = w.forward.as_mut_ptr();
        let mut count = 0u32;
        let full = n - n % V;
        let mut k = 0;
        while k < full {
            let x = _mm256_loadu_ps(xs.as_ptr().add(k));
            let y = _mm256_loadu_ps(ys.as_ptr().add(k));
            let hint = _mm256_loadu_si256(hints.as_ptr().add(k).cast::<__m256i>());
            let h = _mm256_min_epu32(hint, last_v);
            let old_p: [(__m256, __m256); 5] = std::array::from_fn(|j| {
                (_mm256_loadu_ps(wx[j].add(k)), _mm256_loadu_ps(wy[j].add(k)))
            });
            let old_q: [__m256; 4] = std::array::from_fn(|j| _mm256_loadu_ps(wi[j].add(k)));
            let was_forward = load_bools(forward_open.add(k));
            let active = if REFINE {
                load_bools(unresolved.as_ptr().add(k))
            } else {
                all
            };
            let before = _mm256_sub_epi32(_mm256_max_epu32(h, one), one);
            let (p, q) = if REFINE {
                let (f2, f3) = (point(add(h, 2)), point(add(h, 3)));
                let (fi1, fi2) = (inv_at(add(h, 1)), inv_at(add(h, 2)));
                let (b0, bi0) = (point(before), inv_at(before));
                let sel = |a: (__m256, __m256), b: (__m256, __m256)| {
                    (select(was_forward, a.0, b.0), select(was_forward, a.1, b.1))
                };
                (
                    [
                        sel(old_p[2], b0),
                        sel(old_p[3], old_p[0]),
                        sel(old_p[4], old_p[1]),
                        sel(f2, old_p[2]),
                        sel(f3, old_p[3]),
                    ],
                    [
                        select(was_forward, old_q[2], bi0),
                        select(was_forward, old_q[3], old_q[0]),
                        select(was_forward, fi1, old_q[1]),
                        select(was_forward, fi2, old_q[2]),
                    ],
                )
            } else {
                (old_p, old_q)
            };
            let d0 = distance_sq(p[1], p[2], q[1], x, y);
            let next = _mm256_min_epu32(add(h, 1), last_v);
            let d1 = distance_sq(p[2], p[3], q[2], x, y);
            let h_is_last = _mm256_castsi256_ps(_mm256_cmpeq_epi32(h, last_v));
            let forward = _mm256_andnot_ps(h_is_last, _mm256_cmp_ps::<_CMP_LE_OQ>(d1, d0));
            let third = select_i(forward, _mm256_min_epu32(add(h, 2), last_v), before);
            let d3 = select(
                forward,
                distance_sq(p[3], p[4], q[3], x, y),
                distance_sq(p[0], p[1], q[0], x, y),
            );
            let h_is_zero = _mm256_castsi256_ps(_mm256_cmpeq_epi32(h, zero_i));
            let backward = _mm256_andnot_ps(
                _mm256_or_ps(forward, h_is_zero),
                _mm256_cmp_ps::<_CMP_LT_OQ>(d3, d0),
            );
            let next_is_last = _mm256_castsi256_ps(_mm256_cmpeq_epi32(next, last_v));
            let open = _mm256_or_ps(
                _mm256_and_ps(
                    _mm256_andnot_ps(next_is_last, forward),
                    _mm256_cmp_ps::<_CMP_LE_OQ>(d3, d1),
                ),
                backward,
            );
            let segment = select_i(open, third, select_i(forward, next, h));
            let d = select(open, d3, select(forward, d1, d0));
            let ahead = _mm256_andnot_ps(open, forward);
            let g4 = point_index(add(h, 4));
            let gx = _mm256_mask_i32gather_ps::<4>(zero, px, g4, ahead);
            let gy = _mm256_mask_i32gather_ps::<4>(zero, py, g4, ahead);
            let gi = _mm256_mask_i32gather_ps::<4>(zero, inv, inv_index(add(h, 3)), ahead);
            let shifted_p = [p[1], p[2], p[3], p[4], (gx, gy)];
            let shifted_q = [q[1], q[2], q[3], gi];
            for j in 0..5 {
                let sx = select(ahead, shifted_p[j].0, p[j].0);
                let sy = select(ahead, shifted_p[j].1, p[j].1);
                _mm256_storeu_ps(wx[j].add(k), select(active, sx, old_p[j].0));
                _mm256_storeu_ps(wy[j].add(k), select(active, sy, old_p[j].1));
            }
            for j in 0..4 {
                let sq = select(ahead, shifted_q[j], q[j]);
                _mm256_storeu_ps(wi[j].add(k), select(active, sq, old_q[j]));
            }
            let still_open = _mm256_and_ps(active, open);
            _mm256_storeu_si256(
                hints.as_mut_ptr().add(k).cast::<__m256i>(),
                select_i(active, segment, hint),
            );
            let old_d = _mm256_loadu_ps(distance_sq_m2.as_ptr().add(k));
            _mm256_storeu_ps(distance_sq_m2.as_mut_ptr().add(k), select(active, d, old_d));
            store_bools(forward_open.add(k), select(active, forward, was_forward));
            store_bools(unresolved.as_mut_ptr().add(k), still_open);
            count += _mm256_movemask_ps(still_open).count_ones();
            k += V;
        }
        count
            + path.track_window_portable::<REFINE>(
                xs,
                ys,
                hints,
                w,
                distance_sq_m2,
                unresolved,
                full,
            )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projects_onto_an_l_shape() {
        let path = ReferencePath::new(&[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]]).unwrap();
        assert_eq!(path.length_m(), 20.0);
        let p = path.project(4.0, 1.0);
        assert_eq!(p.segment, 0);
        assert!((p.distance_sq_m2 - 1.0).abs() < 1e-6);
        assert!((p.arc_m - 4.0).abs() < 1e-6);
        let q = path.project(11.0, 6.0);
        assert_eq!(q.segment, 1);
        assert!((q.arc_m - 16.0).abs() < 1e-5);
    }

    #[test]
    fn tracking_agrees_with_global_projection_along_a_curve() {
        let points: Vec<[f32; 2]> = (0..200)
            .map(|i| {
                let a = i as f32 * 0.02;
                [20.0 * a.cos(), 20.0 * a.sin()]
            })
            .collect();
        let path = ReferencePath::new(&points).unwrap();
        let mut hint = path.project(20.5, 0.0).segment;
        for i in 0..300 {
            let a = i as f32 * 0.012;
            let (x, y) = (20.7 * a.cos(), 20.7 * a.sin());
            let tracked = path.track(hint, x, y);
            let global = path.project(x, y);
            assert!((tracked.distance_sq_m2 - global.distance_sq_m2).abs() < 1e-4);
            hint = tracked.segment;
        }
    }

    #[test]
    fn single_point_and_duplicates() {
        let path = ReferencePath::new(&[[1.0, 1.0], [1.0, 1.0]]).unwrap();
        assert_eq!(path.points().len(), 1);
        let p = path.project(4.0, 5.0);
        assert!((p.distance_sq_m2 - 25.0).abs() < 1e-5);
        assert!(ReferencePath::new(&[]).is_err());
        assert!(ReferencePath::new(&[[f32::NAN, 0.0]]).is_err());
    }

    /// Runs the batch tracker as the cost pass does (batch step, up to
    /// `refine_passes` refinement passes, then `track` for the samples still
    /// open) and checks every step against the scalar `track` from the same hints,
    /// bit for bit, and the final arc lengths; returns the final segments.
    fn check_batch_against_track(
        path: &ReferencePath,
        start: usize,
        trajectories: &[Vec<[f32; 2]>],
        refine_passes: usize,
    ) -> Vec<u32> {
        let n = trajectories.len();
        let steps = trajectories[0].len();
        let mut hints = vec![start as u32; n];
        let mut window = TrackWindow::new(n);
        path.fill_window(start as u32, &mut window);
        let (mut distance, mut unresolved) = (vec![0.0; n], vec![false; n]);
        let mut scalar: Vec<Projection> = vec![path.track(start, 0.0, 0.0); n];
        let mut scalar_hint = vec![start; n];
        for t in 0..steps {
            let xs: Vec<f32> = trajectories.iter().map(|p| p[t][0]).collect();
            let ys: Vec<f32> = trajectories.iter().map(|p| p[t][1]).collect();
            let mut open = path.track_batch(
                &xs,
                &ys,
                &mut hints,
                &mut window,
                &mut distance,
                &mut unresolved,
            );
            assert_eq!(open as usize, unresolved.iter().filter(|u| **u).count());
            for _ in 0..refine_passes {
                let before = open;
                open = path.refine_batch(
                    &xs,
                    &ys,
                    &mut hints,
                    &mut window,
                    &mut distance,
                    &mut unresolved,
                );
                assert_eq!(open as usize, unresolved.iter().filter(|u| **u).count());
                assert!(open <= before);
            }
            for k in 0..n {
                if unresolved[k] {
                    let p = path.track(hints[k] as usize, xs[k], ys[k]);
                    hints[k] = p.segment as u32;
                    distance[k] = p.distance_sq_m2;
                    path.set_window(k, p.segment, &mut window);
                }
                scalar[k] = path.track(scalar_hint[k], xs[k], ys[k]);
                scalar_hint[k] = scalar[k].segment;
                assert_eq!(hints[k] as usize, scalar[k].segment, "t {t} k {k}");
                assert_eq!(
                    distance[k].to_bits(),
                    scalar[k].distance_sq_m2.to_bits(),
                    "t {t} k {k}"
                );
            }
            let mut arc = vec![0.0; n];
            path.arc_batch(&xs, &ys, &hints, &mut arc);
            for k in 0..n {
                assert_eq!(arc[k].to_bits(), scalar[k].arc_m.to_bits(), "t {t} k {k}");
            }
        }
        hints
    }

    fn wobbly_trajectories(
        n: usize,
        steps: usize,
        speed: f32,
        seed: u64,
        origin: [f32; 2],
    ) -> Vec<Vec<[f32; 2]>> {
        let mut state = seed;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 40) as f32 / (1u64 << 24) as f32 - 0.5
        };
        (0..n)
            .map(|_| {
                let (mut x, mut y, mut heading) = (origin[0], origin[1], next());
                let v = speed * (1.0 + next());
                (0..steps)
                    .map(|_| {
                        heading += 0.6 * next();
                        x += v * heading.cos();
                        y += v * heading.sin();
                        [x, y]
                    })
                    .collect()
            })
            .collect()
    }

    #[test]
    fn batch_tracking_matches_scalar_tracking() {
        let arc: Vec<[f32; 2]> = (0..300)
            .map(|i| {
                let a = i as f32 * 0.02;
                [15.0 * a.sin(), 15.0 - 15.0 * a.cos()]
            })
            .collect();
        let zigzag: Vec<[f32; 2]> = (0..80)
            .map(|i| [i as f32 * 0.3, if i % 2 == 0 { 0.0 } else { 0.4 }])
            .collect();
        let hairpin = vec![
            [0.0, 0.0],
            [20.0, 0.0],
            [20.0, 3.0],
            [0.0, 3.0],
            [0.0, 6.0],
            [30.0, 6.0],
        ];
        let straight: Vec<[f32; 2]> = (0..100)
            .map(|i| [i as f32 - 10.0, 0.1 * i as f32])
            .collect();
        for (points, speed) in [
            (arc, 0.8f32),
            (zigzag, 0.5),
            (hairpin, 1.5),
            (straight, 0.9),
            (vec![[3.0, 4.0]], 1.0),
        ] {
            let path = ReferencePath::new(&points).unwrap();
            for (seed, origin) in [(1u64, [0.0f32, 0.0]), (7, [2.0, 1.0]), (99, [10.0, 3.0])] {
                let start = path.project(origin[0], origin[1]).segment;
                let trajectories = wobbly_trajectories(37, 60, speed, seed, origin);
                for refine_passes in [0, 1, 3] {
                    check_batch_against_track(&path, start, &trajectories, refine_passes);
                }
            }
        }
    }

    /// Along a smooth curve the tracked projection is the global one.
    #[test]
    fn batch_tracking_agrees_with_global_projection_along_a_curve() {
        let points: Vec<[f32; 2]> = (0..200)
            .map(|i| {
                let a = i as f32 * 0.02;
                [20.0 * a.cos(), 20.0 * a.sin()]
            })
            .collect();
        let path = ReferencePath::new(&points).unwrap();
        let trajectories: Vec<Vec<[f32; 2]>> = [19.5f32, 20.0, 20.7, 21.3]
            .iter()
            .map(|r| {
                (0..300)
                    .map(|i| {
                        let a = i as f32 * 0.012;
                        [r * a.cos(), r * a.sin()]
                    })
                    .collect()
            })
            .collect();
        let start = path.project(20.5, 0.0).segment;
        let hints = check_batch_against_track(&path, start, &trajectories, 2);
        for (k, trajectory) in trajectories.iter().enumerate() {
            let end = trajectory[trajectory.len() - 1];
            let global = path.project(end[0], end[1]);
            assert_eq!(hints[k] as usize, global.segment);
        }
    }

    /// Dense paths (many segments crossed per step): the refinement passes reach
    /// the scalar walk's result bit for bit, and with enough of them no sample is
    /// left to the scalar code.
    #[test]
    fn refinement_settles_multi_segment_moves_on_dense_paths() {
        for spacing in [0.05f32, 0.1, 0.3] {
            let count = (60.0 / spacing) as usize;
            let points: Vec<[f32; 2]> = (0..count)
                .map(|i| {
                    let s = i as f32 * spacing;
                    [s, 3.0 * (s / 8.0).sin()]
                })
                .collect();
            let path = ReferencePath::new(&points).unwrap();
            for (seed, origin) in [(3u64, [1.0f32, 0.5]), (17, [5.0, -1.0])] {
                let start = path.project(origin[0], origin[1]).segment;
                let trajectories = wobbly_trajectories(40, 45, 1.0, seed, origin);
                for refine_passes in [1, 4, 64] {
                    check_batch_against_track(&path, start, &trajectories, refine_passes);
                }
                // With passes to spare nothing is left open.
                let n = trajectories.len();
                let mut hints = vec![start as u32; n];
                let mut window = TrackWindow::new(n);
                path.fill_window(start as u32, &mut window);
                let (mut distance, mut unresolved) = (vec![0.0; n], vec![false; n]);
                for t in 0..trajectories[0].len() {
                    let xs: Vec<f32> = trajectories.iter().map(|p| p[t][0]).collect();
                    let ys: Vec<f32> = trajectories.iter().map(|p| p[t][1]).collect();
                    let mut open = path.track_batch(
                        &xs,
                        &ys,
                        &mut hints,
                        &mut window,
                        &mut distance,
                        &mut unresolved,
                    );
                    let mut passes = 0;
                    while open > 0 {
                        open = path.refine_batch(
                            &xs,
                            &ys,
                            &mut hints,
                            &mut window,
                            &mut distance,
                            &mut unresolved,
                        );
                        passes += 1;
                        assert!(passes < 1000, "refinement does not terminate");
                    }
                }
            }
        }
    }

    /// Brute force: the squared distance to the nearest of all segments, in f64.
    fn brute_force_distance_sq(points: &[[f32; 2]], x: f32, y: f32) -> f64 {
        let (x, y) = (x as f64, y as f64);
        points
            .windows(2)
            .map(|w| {
                let (ax, ay) = (w[0][0] as f64, w[0][1] as f64);
                let (dx, dy) = (w[1][0] as f64 - ax, w[1][1] as f64 - ay);
                let s = (((x - ax) * dx + (y - ay) * dy) / (dx * dx + dy * dy)).clamp(0.0, 1.0);
                (ax + s * dx - x).powi(2) + (ay + s * dy - y).powi(2)
            })
            .fold(f64::INFINITY, f64::min)
    }

    /// The same smooth curve sampled sparsely (1 m) and densely (0.05 m): along
    /// rollouts that stay near it, the batch tracker (with refinement, as the cost
    /// pass runs it) finds the brute-force nearest distance of each polyline, and
    /// the two polylines agree to their chord error.
    #[test]
    fn dense_and_sparse_paths_match_brute_force_nearest_segment() {
        let curve = |s: f32| [s, 4.0 * (s / 10.0).sin()];
        let sample = |spacing: f32| -> Vec<[f32; 2]> {
            (0..=(80.0 / spacing).round() as usize)
                .map(|i| curve(i as f32 * spacing))
                .collect()
        };
        let (sparse_points, dense_points) = (sample(1.0), sample(0.05));
        let trajectories: Vec<Vec<[f32; 2]>> = (0..24)
            .map(|k| {
                let offset = -1.5 + 3.0 * k as f32 / 23.0;
                let speed = 0.6 + 0.05 * k as f32;
                (1..60)
                    .map(|t| {
                        let s = t as f32 * speed;
                        let c = curve(s);
                        [c[0], c[1] + offset]
                    })
                    .collect()
            })
            .collect();
        let mut tracked = Vec::new();
        for points in [&sparse_points, &dense_points] {
            let path = ReferencePath::new(points).unwrap();
            let n = trajectories.len();
            let start = path.project(0.0, 0.0).segment;
            let mut hints = vec![start as u32; n];
            let mut window = TrackWindow::new(n);
            path.fill_window(start as u32, &mut window);
            let (mut distance, mut unresolved) = (vec![0.0f32; n], vec![false; n]);
            let mut all = Vec::new();
            for t in 0..trajectories[0].len() {
                let xs: Vec<f32> = trajectories.iter().map(|p| p[t][0]).collect();
                let ys: Vec<f32> = trajectories.iter().map(|p| p[t][1]).collect();
                let mut open = path.track_batch(
                    &xs,
                    &ys,
                    &mut hints,
                    &mut window,
                    &mut distance,
                    &mut unresolved,
                );
                for _ in 0..2 {
                    open = path.refine_batch(
                        &xs,
                        &ys,
                        &mut hints,
                        &mut window,
                        &mut distance,
                        &mut unresolved,
                    );
                }
                for k in 0..n {
                    if unresolved[k] {
                        let p = path.track(hints[k] as usize, xs[k], ys[k]);
                        hints[k] = p.segment as u32;
                        distance[k] = p.distance_sq_m2;
                        path.set_window(k, p.segment, &mut window);
                    }
                    let want = brute_force_distance_sq(points, xs[k], ys[k]);
                    let got = distance[k] as f64;
                    assert!(
                        (got - want).abs() <= 1e-4 * (1.0 + want),
                        "t {t} k {k}: {got} vs brute force {want}"
                    );
                    all.push(got);
                }
                let _ = open;
            }
            tracked.push(all);
        }
        // Chord error of 1 m chords on this curve: below 1 cm, so the distances
        // (about 0..1.5 m) agree to within 0.03 m^2.
        for (a, b) in tracked[0].iter().zip(&tracked[1]) {
            assert!((a.sqrt() - b.sqrt()).abs() < 0.01, "{a} vs {b}");
        }
    }

    #[test]
    fn a_nan_point_stays_on_its_hint() {
        let points: Vec<[f32; 2]> = (0..30).map(|i| [i as f32, 0.0]).collect();
        let path = ReferencePath::new(&points).unwrap();
        let p = path.track(7, f32::NAN, 0.0);
        assert_eq!(p.segment, 7);
        assert!(p.distance_sq_m2.is_nan());
        let n = 2;
        let mut hints = vec![7u32; n];
        let mut window = TrackWindow::new(n);
        path.fill_window(7, &mut window);
        let (mut distance, mut unresolved) = (vec![0.0; n], vec![false; n]);
        let open = path.track_batch(
            &[f32::NAN, 12.0],
            &[0.0, f32::NAN],
            &mut hints,
            &mut window,
            &mut distance,
            &mut unresolved,
        );
        assert_eq!(open, 0);
        assert_eq!(hints, vec![7, 7]);
        assert!(distance.iter().all(|d| d.is_nan()));
    }
}
