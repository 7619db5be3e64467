//! A reference path (polyline) with arc length, and an incremental nearest-segment
//! tracker: rollouts move continuously, so each sample's nearest segment is found
//! by a local search from the previous step's, O(1) amortised per step.

use crate::error::{ensure_finite, Error, Result};

/// The most distinct waypoints a path may have: the batch tracker indexes segments
/// with `u32`.
pub const MAX_POINTS: usize = 1 << 31;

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

/// `Segment` fields as one array each (same values bit for bit).
#[derive(Debug, Clone, PartialEq, Default)]
struct SegmentLanes {
    start_x: Vec<f32>,
    start_y: Vec<f32>,
    dir_x: Vec<f32>,
    dir_y: Vec<f32>,
    inv_len_sq: Vec<f32>,
    len: Vec<f32>,
    /// Arc length at each segment's start.
    arc: Vec<f32>,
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
    /// `points`: `(N, 2)` world-frame waypoints, N >= 1; repeated points are dropped.
    pub fn new(points: &[[f32; 2]]) -> Result<Self> {
        if points.is_empty() {
            return Err(Error::shape("waypoints_xy", "(N, 2) with N >= 1", "(0, 2)"));
        }
        for p in points {
            ensure_finite("waypoints_xy", p)?;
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
        let lanes = SegmentLanes {
            start_x: segments.iter().map(|s| s.start[0]).collect(),
            start_y: segments.iter().map(|s| s.start[1]).collect(),
            dir_x: segments.iter().map(|s| s.direction[0]).collect(),
            dir_y: segments.iter().map(|s| s.direction[1]).collect(),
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
        let s = ((rx * seg.direction[0] + ry * seg.direction[1]) * seg.inv_len_sq).clamp(0.0, 1.0);
        let (px, py) = (s * seg.direction[0] - rx, s * seg.direction[1] - ry);
        Projection {
            segment: i,
            distance_sq_m2: px * px + py * py,
            arc_m: self.arc_m[i] + s * seg.len,
        }
    }

    /// Global nearest projection (used once per command for the current state).
    pub fn project(&self, x: f32, y: f32) -> Projection {
        (0..self.num_segments())
            .map(|i| self.project_on(i, x, y))
            .min_by(|a, b| a.distance_sq_m2.total_cmp(&b.distance_sq_m2))
            .expect("a path has at least one segment")
    }

    /// Local search from segment `hint`: walk to the neighbour while it is closer.
    #[inline]
    pub fn track(&self, hint: usize, x: f32, y: f32) -> Projection {
        let last = self.num_segments() - 1;
        let mut best = self.project_on(hint.min(last), x, y);
        while best.segment < last {
            let next = self.project_on(best.segment + 1, x, y);
            if next.distance_sq_m2 > best.distance_sq_m2 {
                break;
            }
            best = next;
        }
        while best.segment > 0 {
            let prev = self.project_on(best.segment - 1, x, y);
            if prev.distance_sq_m2 >= best.distance_sq_m2 {
                break;
            }
            best = prev;
        }
        best
    }

    /// One tracking step for a batch of samples: the same result as
    /// `track(hints[k], xs[k], ys[k])` for every `k`, written back into `hints[k]`
    /// (segment) and `distance_sq_m2[k]`, except for samples whose walk goes on past
    /// two segments: those are flagged in `unresolved[k]` with `hints[k]` left as it
    /// was, for the caller to finish with `track`. Returns the number flagged.
    ///
    /// Branch-free so that it vectorises in the caller's kernel: every sample
    /// projects on its hint, the next segment, and the one after the next (moving
    /// forward) or before the hint (otherwise); that settles all samples that move
    /// at most one segment forward, stay, or move back onto segment 0.
    #[inline(always)]
    pub(crate) fn track_batch(
        &self,
        xs: &[f32],
        ys: &[f32],
        hints: &mut [u32],
        distance_sq_m2: &mut [f32],
        unresolved: &mut [bool],
    ) -> u32 {
        let n = xs.len();
        let (ys, hints, distance_sq_m2, unresolved) =
            (&ys[..n], &mut hints[..n], &mut distance_sq_m2[..n], &mut unresolved[..n]);
        let lanes = &self.lanes;
        let m = lanes.start_x.len();
        let last = (m - 1) as u32;
        let (sx, sy) = (&lanes.start_x[..m], &lanes.start_y[..m]);
        let (dx, dy, inv) = (&lanes.dir_x[..m], &lanes.dir_y[..m], &lanes.inv_len_sq[..m]);
        // The same arithmetic as `project_on`; `i <= last` always, `min` drops the
        // bounds checks.
        let distance_sq = |i: u32, x: f32, y: f32| {
            let i = i.min(last) as usize;
            let (rx, ry) = (x - sx[i], y - sy[i]);
            let s = ((rx * dx[i] + ry * dy[i]) * inv[i]).clamp(0.0, 1.0);
            let (px, py) = (s * dx[i] - rx, s * dy[i] - ry);
            px * px + py * py
        };
        let mut count = 0u32;
        for k in 0..n {
            let (x, y) = (xs[k], ys[k]);
            let h = hints[k].min(last);
            let d0 = distance_sq(h, x, y);
            let next = (h + 1).min(last);
            let d1 = distance_sq(next, x, y);
            // `!(a > b)` rather than `a <= b`: `track` walks on over NaN distances.
            let forward = h < last && !(d1 > d0);
            let third = if forward { (h + 2).min(last) } else { h.saturating_sub(1) };
            let d3 = distance_sq(third, x, y);
            let backward = !forward && h > 0 && d3 < d0;
            // Forward stops at `next` unless the one after is no farther; backward
            // stops at `third` only on segment 0.
            let open = (forward && next < last && !(d3 > d1)) || (backward && third > 0);
            let (segment, d) = if forward {
                (next, d1)
            } else if backward {
                (third, d3)
            } else {
                (h, d0)
            };
            hints[k] = if open { hints[k] } else { segment };
            distance_sq_m2[k] = d;
            unresolved[k] = open;
            count += u32::from(open);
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
        let m = lanes.start_x.len();
        let last = (m - 1) as u32;
        let (sx, sy) = (&lanes.start_x[..m], &lanes.start_y[..m]);
        let (dx, dy, inv) = (&lanes.dir_x[..m], &lanes.dir_y[..m], &lanes.inv_len_sq[..m]);
        let (len, arc) = (&lanes.len[..m], &lanes.arc[..m]);
        for k in 0..n {
            let i = segments[k].min(last) as usize;
            let (rx, ry) = (xs[k] - sx[i], ys[k] - sy[i]);
            let s = ((rx * dx[i] + ry * dy[i]) * inv[i]).clamp(0.0, 1.0);
            arc_m[k] = arc[i] + s * len[i];
        }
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
}
