//! A reference path (polyline) with arc length, and an incremental nearest-segment
//! tracker: rollouts move continuously, so each sample's nearest segment is found
//! by a local search from the previous step's, O(1) amortised per step.

use crate::error::{ensure_finite, Error, Result};

#[derive(Debug, Clone, PartialEq)]
pub struct ReferencePath {
    points: Vec<[f32; 2]>,
    /// Arc length at each point.
    arc_m: Vec<f32>,
    /// Per segment: start, direction `b - a`, `1 / |b - a|^2` (0 if degenerate) and
    /// length, precomputed so a projection needs no division or square root.
    segments: Vec<Segment>,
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
        let segments = (0..kept.len().saturating_sub(1).max(1))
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
        Ok(Self {
            points: kept,
            arc_m,
            segments,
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
