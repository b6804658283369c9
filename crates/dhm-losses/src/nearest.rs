//! Closest-vertex and closest-triangle-point queries over `obvhs` BVHs.
//!
//! `obvhs` builds the trees ([`Bvh2`]) but traverses them only for rays,
//! boxes and points-inside-boxes; the nearest-neighbour search here is our
//! own branch-and-bound traversal over its nodes: pop the node with a box
//! lower bound, skip it when the bound exceeds the best distance so far,
//! visit the nearer child first.
//!
//! All distances are computed in `f64`. `obvhs` stores `f32` boxes; every box
//! handed to it is rounded *outwards*, so it always contains its `f64`
//! primitive and the box bound is a true lower bound.
//!
//! # Tie rule
//! Among primitives at the same (bit-identical) squared distance, the one
//! with the **smallest index** wins, in the BVH queries and in the brute-force
//! references alike, so both agree exactly on indices.
//! - Points: the box bound and the point distance are evaluated with the same
//!   operation sequence, so by the monotonicity of IEEE rounding the bound
//!   never exceeds the distance; pruning uses `bound > best` (strict), so an
//!   equally distant point with a smaller index is never pruned.
//! - Triangles: the closest point on a triangle is computed with rounding
//!   error, so pruning keeps a small absolute slack (`1e-9 * (1 + extent)` mm);
//!   every triangle whose computed distance could tie or beat the best is
//!   still visited.
//!
//! Inputs with NaN coordinates give unspecified (but memory-safe) results.

use glam::DVec3;
use obvhs::{
    BvhBuildParams,
    aabb::Aabb,
    bvh2::{Bvh2, builder::build_bvh2},
};
use rayon::prelude::*;

use crate::LossError;

/// Result of a closest-vertex query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NearestPoint {
    /// Index of the closest point in the input slice.
    pub index: usize,
    /// Its squared distance to the query (mm^2).
    pub distance_squared: f64,
}

/// Result of a closest-point-on-mesh query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NearestTrianglePoint {
    /// Index of the closest triangle.
    pub triangle: usize,
    /// The closest point on that triangle (mm).
    pub point: [f64; 3],
    /// Squared distance from the query to `point` (mm^2).
    pub distance_squared: f64,
}

/// Build parameters: few primitives per leaf, quick build (the trees are
/// rebuilt for every sample of every batch).
fn build_params() -> BvhBuildParams {
    BvhBuildParams::very_fast_build()
}

#[inline(always)]
fn distance_squared(a: DVec3, b: DVec3) -> f64 {
    let d = a - b;
    // Fixed evaluation order; the box bound below uses the same one.
    (d.x * d.x + d.y * d.y) + d.z * d.z
}

#[inline(always)]
fn axis_gap(q: f64, lo: f32, hi: f32) -> f64 {
    let (lo, hi) = (lo as f64, hi as f64);
    if q < lo {
        lo - q
    } else if q > hi {
        q - hi
    } else {
        0.0
    }
}

#[inline(always)]
fn box_distance_squared(q: DVec3, aabb: &Aabb) -> f64 {
    let gx = axis_gap(q.x, aabb.min.x, aabb.max.x);
    let gy = axis_gap(q.y, aabb.min.y, aabb.max.y);
    let gz = axis_gap(q.z, aabb.min.z, aabb.max.z);
    (gx * gx + gy * gy) + gz * gz
}

/// `f32` value `<= x` (for box minima).
fn f32_down(x: f64) -> f32 {
    let y = x as f32;
    if (y as f64) > x { y.next_down() } else { y }
}

/// `f32` value `>= x` (for box maxima).
fn f32_up(x: f64) -> f32 {
    let y = x as f32;
    if (y as f64) < x { y.next_up() } else { y }
}

fn outward_aabb(min: DVec3, max: DVec3) -> Aabb {
    let lo = [f32_down(min.x), f32_down(min.y), f32_down(min.z)];
    let hi = [f32_up(max.x), f32_up(max.y), f32_up(max.z)];
    Aabb {
        min: lo.into(),
        max: hi.into(),
    }
}

fn build(aabbs: &[Aabb]) -> Bvh2 {
    if aabbs.is_empty() {
        return Bvh2::default();
    }
    let mut build_time = std::time::Duration::ZERO;
    build_bvh2(aabbs, build_params(), &mut build_time)
}

/// Branch-and-bound traversal shared by both trees. `visit(primitive, best)`
/// evaluates one primitive and may lower `best` (the squared distance bound).
/// `slack` is added to `best` before pruning.
#[inline(always)]
fn traverse(
    bvh: &Bvh2,
    query: DVec3,
    slack: impl Fn(f64) -> f64,
    visit: impl FnMut(usize, &mut f64),
) {
    traverse_below(bvh, query, f64::INFINITY, slack, visit);
}

/// [`traverse`] starting from the squared distance bound `best` (a known
/// upper bound on the answer: nodes farther than it are never opened).
#[inline(always)]
fn traverse_below(
    bvh: &Bvh2,
    query: DVec3,
    mut best: f64,
    slack: impl Fn(f64) -> f64,
    mut visit: impl FnMut(usize, &mut f64),
) {
    let Some(root) = bvh.nodes.first() else {
        return;
    };
    let mut stack: Vec<(u32, f64)> = Vec::with_capacity(64);
    stack.push((0, box_distance_squared(query, root.aabb())));
    while let Some((node_id, bound)) = stack.pop() {
        if bound > slack(best) {
            continue;
        }
        let node = &bvh.nodes[node_id as usize];
        if node.is_leaf() {
            let first = node.first_index as usize;
            for slot in first..first + node.prim_count as usize {
                visit(bvh.primitive_indices[slot] as usize, &mut best);
            }
        } else {
            let left = node.first_index;
            let right = left + 1;
            let bound_left = box_distance_squared(query, bvh.nodes[left as usize].aabb());
            let bound_right = box_distance_squared(query, bvh.nodes[right as usize].aabb());
            // Push the farther child first so that the nearer one is popped first.
            let (near, far) = if bound_left <= bound_right {
                ((left, bound_left), (right, bound_right))
            } else {
                ((right, bound_right), (left, bound_left))
            };
            let limit = slack(best);
            if far.1 <= limit {
                stack.push(far);
            }
            if near.1 <= limit {
                stack.push(near);
            }
        }
    }
}

/// A BVH over a point cloud for closest-vertex queries.
#[derive(Clone)]
pub struct PointBvh {
    points: Vec<DVec3>,
    bvh: Bvh2,
}

impl PointBvh {
    /// Builds the tree over `points` (mm). An empty cloud is allowed; its
    /// queries return `None`.
    pub fn new(points: &[[f64; 3]]) -> Self {
        let points: Vec<DVec3> = points.iter().map(|p| DVec3::from_array(*p)).collect();
        let aabbs: Vec<Aabb> = points.iter().map(|p| outward_aabb(*p, *p)).collect();
        let bvh = build(&aabbs);
        Self { points, bvh }
    }

    /// Moves the points to new positions keeping the tree topology: leaf
    /// boxes are recomputed and the inner boxes refitted (`obvhs`
    /// `refit_all`). Much cheaper than a rebuild; queries stay exact (boxes
    /// always bound their points), only slower if the points moved far.
    ///
    /// # Panics
    /// If `points.len()` differs from the tree's point count.
    pub fn refit(&mut self, points: &[[f64; 3]]) {
        assert_eq!(
            points.len(),
            self.points.len(),
            "PointBvh::refit: point count"
        );
        for (dst, src) in self.points.iter_mut().zip(points) {
            *dst = DVec3::from_array(*src);
        }
        for node in &mut self.bvh.nodes {
            if node.is_leaf() {
                let first = node.first_index as usize;
                let ids = &self.bvh.primitive_indices[first..first + node.prim_count as usize];
                let mut lo = DVec3::INFINITY;
                let mut hi = DVec3::NEG_INFINITY;
                for &i in ids {
                    let p = self.points[i as usize];
                    lo = lo.min(p);
                    hi = hi.max(p);
                }
                node.set_aabb(outward_aabb(lo, hi));
            }
        }
        self.bvh.refit_all();
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// Whether the cloud is empty.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// The closest point to `query` (smallest index among exact ties).
    pub fn nearest(&self, query: [f64; 3]) -> Option<NearestPoint> {
        let query = DVec3::from_array(query);
        let index = self.nearest_below(query, usize::MAX, f64::INFINITY);
        (index != usize::MAX).then(|| NearestPoint {
            index,
            distance_squared: distance_squared(query, self.points[index]),
        })
    }

    /// The closest point's index, searching only below the squared
    /// distance `start` (that of point `index`, or infinity with
    /// `usize::MAX`: then `usize::MAX` for an empty cloud).
    fn nearest_below(&self, query: DVec3, index: usize, start: f64) -> usize {
        let mut best_index = index;
        traverse_below(
            &self.bvh,
            query,
            start,
            |best| best,
            |index, best| {
                let d2 = distance_squared(query, self.points[index]);
                if d2 < *best || (d2 == *best && index < best_index) {
                    *best = d2;
                    best_index = index;
                }
            },
        );
        best_index
    }

    /// Every point within distance `radius` of `query` (inclusive), in no
    /// particular order.
    pub fn within(&self, query: [f64; 3], radius: f64) -> Vec<usize> {
        let query = DVec3::from_array(query);
        let r2 = radius * radius;
        let mut found = Vec::new();
        traverse_below(
            &self.bvh,
            query,
            r2,
            |best| best,
            |index, _| {
                if distance_squared(query, self.points[index]) <= r2 {
                    found.push(index);
                }
            },
        );
        found
    }

    /// [`Self::nearest`] given a guess: the distance to point `hint` bounds
    /// the search, so a good guess (the answer for a nearby query or a
    /// slightly moved cloud) opens few nodes. The answer is the same as
    /// without it, tie rule included: a point at exactly the bound is still
    /// visited.
    ///
    /// # Panics
    /// If `hint` is not a point index.
    pub fn nearest_from(&self, query: [f64; 3], hint: usize) -> NearestPoint {
        let query = DVec3::from_array(query);
        let start = distance_squared(query, self.points[hint]);
        let index = self.nearest_below(query, hint, start);
        NearestPoint {
            index,
            distance_squared: distance_squared(query, self.points[index]),
        }
    }
}

/// Brute-force closest point (test reference; same tie rule as [`PointBvh`]).
pub fn nearest_point_brute_force(points: &[[f64; 3]], query: [f64; 3]) -> Option<NearestPoint> {
    let query = DVec3::from_array(query);
    let mut best: Option<NearestPoint> = None;
    for (index, p) in points.iter().enumerate() {
        let d2 = distance_squared(query, DVec3::from_array(*p));
        if best.is_none_or(|b| d2 < b.distance_squared) {
            best = Some(NearestPoint {
                index,
                distance_squared: d2,
            });
        }
    }
    best
}

/// Closest point to `p` on triangle `(a, b, c)` (Ericson, Real-Time Collision
/// Detection, 5.1.5: Voronoi regions of vertices, then edges, then the face).
/// Degenerate triangles are handled (the result lies on the segment/point).
pub fn closest_point_on_triangle(p: [f64; 3], a: [f64; 3], b: [f64; 3], c: [f64; 3]) -> [f64; 3] {
    closest_point_on_triangle_v(
        DVec3::from_array(p),
        DVec3::from_array(a),
        DVec3::from_array(b),
        DVec3::from_array(c),
    )
    .to_array()
}

fn closest_point_on_triangle_v(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    let ab = b - a;
    let ac = c - a;
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a; // vertex region A
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b; // vertex region B
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        let v = d1 / (d1 - d3);
        return a + v * ab; // edge AB
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c; // vertex region C
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        let w = d2 / (d2 - d6);
        return a + w * ac; // edge AC
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return b + w * (c - b); // edge BC
    }
    let denom = va + vb + vc;
    if denom.abs() <= f64::MIN_POSITIVE || !denom.is_finite() {
        // Degenerate (collinear) triangle not caught above: best of the edges.
        return closest_on_degenerate(p, a, b, c);
    }
    let inv = 1.0 / denom;
    let v = vb * inv;
    let w = vc * inv;
    a + ab * v + ac * w // face interior
}

fn closest_on_segment(p: DVec3, a: DVec3, b: DVec3) -> DVec3 {
    let ab = b - a;
    let len2 = ab.length_squared();
    if len2 == 0.0 {
        return a;
    }
    let t = ((p - a).dot(ab) / len2).clamp(0.0, 1.0);
    a + t * ab
}

fn closest_on_degenerate(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    let candidates = [
        closest_on_segment(p, a, b),
        closest_on_segment(p, b, c),
        closest_on_segment(p, c, a),
    ];
    let mut best = candidates[0];
    for q in &candidates[1..] {
        if distance_squared(p, *q) < distance_squared(p, best) {
            best = *q;
        }
    }
    best
}

/// A BVH over a triangle mesh for closest-point-on-surface queries (the mesh
/// error `M_err`: distance from output vertices to a reconstruction mesh).
#[derive(Clone)]
pub struct TriangleBvh {
    vertices: Vec<DVec3>,
    triangles: Vec<[u32; 3]>,
    bvh: Bvh2,
    slack_length: f64,
}

impl TriangleBvh {
    /// Builds the tree over `triangles` (vertex ids into `vertices`, mm).
    pub fn new(vertices: &[[f64; 3]], triangles: &[[u32; 3]]) -> Result<Self, LossError> {
        LossError::check_faces(triangles, vertices.len())?;
        let vertices: Vec<DVec3> = vertices.iter().map(|p| DVec3::from_array(*p)).collect();
        let aabbs: Vec<Aabb> = triangles
            .iter()
            .map(|t| {
                let [a, b, c] = t.map(|i| vertices[i as usize]);
                outward_aabb(a.min(b).min(c), a.max(b).max(c))
            })
            .collect();
        let extent = vertices
            .iter()
            .fold(0.0f64, |m, v| m.max(v.abs().max_element()));
        let bvh = build(&aabbs);
        Ok(Self {
            vertices,
            triangles: triangles.to_vec(),
            bvh,
            slack_length: 1e-9 * (1.0 + extent),
        })
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.triangles.len()
    }

    /// Whether the mesh has no triangle.
    pub fn is_empty(&self) -> bool {
        self.triangles.is_empty()
    }

    fn triangle_point(&self, triangle: usize, query: DVec3) -> DVec3 {
        let [a, b, c] = self.triangles[triangle].map(|i| self.vertices[i as usize]);
        closest_point_on_triangle_v(query, a, b, c)
    }

    /// The closest point on the mesh to `query` (smallest triangle index among
    /// exact ties of the computed squared distance).
    pub fn nearest(&self, query: [f64; 3]) -> Option<NearestTrianglePoint> {
        let query = DVec3::from_array(query);
        let eps = self.slack_length;
        let mut best_triangle = usize::MAX;
        let mut best_point = DVec3::ZERO;
        traverse(
            &self.bvh,
            query,
            // (sqrt(best) + eps)^2 without the square root.
            |best| {
                if best.is_finite() {
                    best + 2.0 * eps * best.sqrt() + eps * eps
                } else {
                    best
                }
            },
            |triangle, best| {
                let point = self.triangle_point(triangle, query);
                let d2 = distance_squared(query, point);
                if d2 < *best || (d2 == *best && triangle < best_triangle) {
                    *best = d2;
                    best_triangle = triangle;
                    best_point = point;
                }
            },
        );
        (best_triangle != usize::MAX).then(|| NearestTrianglePoint {
            triangle: best_triangle,
            point: best_point.to_array(),
            distance_squared: distance_squared(query, best_point),
        })
    }

    /// Distance (mm) from every query point to the mesh surface, in parallel.
    /// `M_err` is the mean of these over the output vertices. Empty mesh:
    /// every distance is `f64::INFINITY`.
    pub fn surface_distances(&self, queries: &[[f64; 3]]) -> Vec<f64> {
        queries
            .par_iter()
            .map(|q| {
                self.nearest(*q)
                    .map_or(f64::INFINITY, |n| n.distance_squared.sqrt())
            })
            .collect()
    }
}

/// Brute-force closest point on a triangle soup (test reference; same tie
/// rule as [`TriangleBvh`]). Panics on out-of-range vertex ids.
pub fn nearest_triangle_point_brute_force(
    vertices: &[[f64; 3]],
    triangles: &[[u32; 3]],
    query: [f64; 3],
) -> Option<NearestTrianglePoint> {
    let q = DVec3::from_array(query);
    let mut best: Option<NearestTrianglePoint> = None;
    for (triangle, t) in triangles.iter().enumerate() {
        let [a, b, c] = t.map(|i| DVec3::from_array(vertices[i as usize]));
        let point = closest_point_on_triangle_v(q, a, b, c);
        let d2 = distance_squared(q, point);
        if best.is_none_or(|b| d2 < b.distance_squared) {
            best = Some(NearestTrianglePoint {
                triangle,
                point: point.to_array(),
                distance_squared: d2,
            });
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::Rng;

    #[test]
    fn point_bvh_matches_brute_force_on_random_clouds() {
        let mut rng = Rng::new(7);
        for &n in &[1usize, 2, 3, 17, 500, 3000] {
            let points: Vec<[f64; 3]> = (0..n).map(|_| rng.point(-50.0, 50.0)).collect();
            let bvh = PointBvh::new(&points);
            for i in 0..300 {
                // Inside the cloud, around it, and far outside.
                let query = match i % 3 {
                    0 => rng.point(-50.0, 50.0),
                    1 => rng.point(-200.0, 200.0),
                    _ => rng.point(1.0e4, 1.0e5),
                };
                let fast = bvh.nearest(query).unwrap();
                let slow = nearest_point_brute_force(&points, query).unwrap();
                // Exact agreement (index and bit-identical distance).
                assert_eq!(fast, slow, "n = {n}, query = {query:?}");
                // Any hint gives the same answer: the true one, a random
                // point, the farthest-off index.
                for hint in [slow.index, (i * 7919) % n, n - 1] {
                    let hinted = bvh.nearest_from(query, hint);
                    assert_eq!(hinted, slow, "n = {n}, hint = {hint}, query = {query:?}");
                }
            }
        }
    }

    #[test]
    fn within_finds_exactly_the_points_in_the_ball() {
        let mut rng = Rng::new(23);
        let points: Vec<[f64; 3]> = (0..1500).map(|_| rng.point(-50.0, 50.0)).collect();
        let bvh = PointBvh::new(&points);
        for i in 0..100 {
            let q = rng.point(-60.0, 60.0);
            let r = [0.0, 3.0, 12.0, 40.0][i % 4];
            let mut got = bvh.within(q, r);
            got.sort_unstable();
            let want: Vec<usize> = (0..points.len())
                .filter(|&k| {
                    distance_squared(DVec3::from_array(q), DVec3::from_array(points[k])) <= r * r
                })
                .collect();
            assert_eq!(got, want, "query {q:?}, radius {r}");
        }
        // A point exactly on the sphere counts.
        assert_eq!(bvh.within(points[7], 0.0), vec![7]);
    }

    #[test]
    fn refitted_bvh_matches_brute_force() {
        let mut rng = Rng::new(17);
        let points: Vec<[f64; 3]> = (0..2000).map(|_| rng.point(-50.0, 50.0)).collect();
        let mut bvh = PointBvh::new(&points);
        // Move every point (small offsets and a few large jumps).
        let moved: Vec<[f64; 3]> = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let s = if i % 97 == 0 { 60.0 } else { 2.0 };
                let o = rng.point(-s, s);
                [p[0] + o[0], p[1] + o[1], p[2] + o[2]]
            })
            .collect();
        bvh.refit(&moved);
        for _ in 0..300 {
            let q = rng.point(-120.0, 120.0);
            assert_eq!(bvh.nearest(q), nearest_point_brute_force(&moved, q));
        }
    }

    #[test]
    fn point_ties_pick_the_smallest_index() {
        point_ties_pick_the_smallest_index_with(|bvh, q, _| bvh.nearest(q).unwrap());
        // Hinted at the largest index among the ties (or anywhere).
        point_ties_pick_the_smallest_index_with(|bvh, q, n| bvh.nearest_from(q, n - 1));
        point_ties_pick_the_smallest_index_with(|bvh, q, n| bvh.nearest_from(q, n / 2));
    }

    fn point_ties_pick_the_smallest_index_with(
        query_with: impl Fn(&PointBvh, [f64; 3], usize) -> NearestPoint,
    ) {
        // Grid points on integers: many exactly equidistant neighbours.
        let mut points = Vec::new();
        for x in 0..6 {
            for y in 0..6 {
                for z in 0..6 {
                    points.push([x as f64, y as f64, z as f64]);
                }
            }
        }
        // Duplicates at the end must never win over their first copy.
        let copies: Vec<[f64; 3]> = points.iter().rev().copied().collect();
        points.extend(copies);
        let bvh = PointBvh::new(&points);
        let mut rng = Rng::new(3);
        for i in 0..400 {
            // Half-integer queries sit at equal distance from 2, 4 or 8 points.
            let query = if i % 2 == 0 {
                [
                    (rng.next_u64() % 11) as f64 * 0.5,
                    (rng.next_u64() % 11) as f64 * 0.5,
                    (rng.next_u64() % 11) as f64 * 0.5,
                ]
            } else {
                rng.point(-3.0, 8.0)
            };
            let fast = query_with(&bvh, query, points.len());
            let slow = nearest_point_brute_force(&points, query).unwrap();
            assert_eq!(fast, slow, "query = {query:?}");
            assert!(fast.index < 216, "a duplicate won: {fast:?}");
        }
    }

    #[test]
    fn empty_inputs_give_none() {
        assert!(PointBvh::new(&[]).nearest([0.0; 3]).is_none());
        assert!(nearest_point_brute_force(&[], [0.0; 3]).is_none());
        let tris = TriangleBvh::new(&[], &[]).unwrap();
        assert!(tris.nearest([1.0, 2.0, 3.0]).is_none());
        assert_eq!(tris.surface_distances(&[[0.0; 3]]), vec![f64::INFINITY]);
    }

    #[test]
    fn closest_point_on_triangle_regions() {
        let a = [0.0, 0.0, 0.0];
        let b = [2.0, 0.0, 0.0];
        let c = [0.0, 2.0, 0.0];
        // (query, expected) pairs, hand-derived; tolerance 1e-12 mm.
        let cases = [
            ([0.5, 0.5, 3.0], [0.5, 0.5, 0.0]),   // face
            ([-1.0, -1.0, 1.0], [0.0, 0.0, 0.0]), // vertex A
            ([3.0, -1.0, 0.0], [2.0, 0.0, 0.0]),  // vertex B
            ([-1.0, 3.0, 0.0], [0.0, 2.0, 0.0]),  // vertex C
            ([1.0, -2.0, 0.5], [1.0, 0.0, 0.0]),  // edge AB
            ([-2.0, 1.0, 0.0], [0.0, 1.0, 0.0]),  // edge AC
            ([2.0, 2.0, -1.0], [1.0, 1.0, 0.0]),  // edge BC
        ];
        for (p, expected) in cases {
            let got = closest_point_on_triangle(p, a, b, c);
            for k in 0..3 {
                assert!((got[k] - expected[k]).abs() < 1e-12, "{p:?}: {got:?}");
            }
        }
        // Degenerate triangle (all three on a line): closest point on the segment.
        let got = closest_point_on_triangle([1.0, 1.0, 0.0], a, b, [1.0, 0.0, 0.0]);
        assert!((got[0] - 1.0).abs() < 1e-12 && got[1].abs() < 1e-12);
    }

    /// Closest point by dense sampling of the triangle (independent check of
    /// Ericson's routine): never closer than the exact answer.
    #[test]
    fn closest_point_on_triangle_beats_dense_sampling() {
        let mut rng = Rng::new(11);
        for _ in 0..50 {
            let [a, b, c] = [
                rng.point(-1.0, 1.0),
                rng.point(-1.0, 1.0),
                rng.point(-1.0, 1.0),
            ];
            let p = rng.point(-2.0, 2.0);
            let exact = closest_point_on_triangle(p, a, b, c);
            let d_exact = distance_squared(DVec3::from_array(p), DVec3::from_array(exact));
            let n = 60;
            let mut d_sampled = f64::INFINITY;
            for i in 0..=n {
                for j in 0..=(n - i) {
                    let (u, v) = (i as f64 / n as f64, j as f64 / n as f64);
                    let q = DVec3::from_array(a)
                        + u * (DVec3::from_array(b) - DVec3::from_array(a))
                        + v * (DVec3::from_array(c) - DVec3::from_array(a));
                    d_sampled = d_sampled.min(distance_squared(DVec3::from_array(p), q));
                }
            }
            // Exact <= sampled (tolerance 1e-12), and sampled is close (grid 1/60).
            assert!(d_exact <= d_sampled + 1e-12, "{d_exact} > {d_sampled}");
            assert!(d_sampled.sqrt() - d_exact.sqrt() < 0.1);
        }
    }

    #[test]
    fn triangle_bvh_matches_brute_force_on_random_soups() {
        let mut rng = Rng::new(5);
        for &n in &[1usize, 2, 9, 200, 2000] {
            let mut vertices = Vec::new();
            let mut triangles = Vec::new();
            for t in 0..n {
                let centre = rng.point(-40.0, 40.0);
                for _ in 0..3 {
                    let o = rng.point(-3.0, 3.0);
                    vertices.push([centre[0] + o[0], centre[1] + o[1], centre[2] + o[2]]);
                }
                let base = 3 * t as u32;
                triangles.push([base, base + 1, base + 2]);
            }
            let bvh = TriangleBvh::new(&vertices, &triangles).unwrap();
            for i in 0..200 {
                let query = match i % 3 {
                    0 => rng.point(-40.0, 40.0),
                    1 => rng.point(-150.0, 150.0),
                    _ => rng.point(-1.0e5, -1.0e4),
                };
                let fast = bvh.nearest(query).unwrap();
                let slow =
                    nearest_triangle_point_brute_force(&vertices, &triangles, query).unwrap();
                assert_eq!(fast, slow, "n = {n}, query = {query:?}");
            }
        }
    }

    #[test]
    fn triangle_ties_pick_the_smallest_index() {
        // The same square split twice (duplicate triangles): the first copy wins.
        let vertices = [
            [0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, 1.0, 0.0],
            [0.0, 1.0, 0.0],
        ];
        let triangles = [[0, 1, 2], [0, 2, 3], [0, 1, 2], [0, 2, 3]];
        let bvh = TriangleBvh::new(&vertices, &triangles).unwrap();
        let mut rng = Rng::new(9);
        for _ in 0..100 {
            let q = rng.point(-1.0, 2.0);
            let fast = bvh.nearest(q).unwrap();
            let slow = nearest_triangle_point_brute_force(&vertices, &triangles, q).unwrap();
            assert_eq!(fast, slow);
            assert!(fast.triangle < 2);
        }
        // On the shared diagonal both first triangles tie exactly: index 0 wins.
        let on_diagonal = bvh.nearest([0.5, 0.5, 1.0]).unwrap();
        assert_eq!(on_diagonal.triangle, 0);
        assert_eq!(on_diagonal.distance_squared, 1.0);
    }

    #[test]
    fn bad_triangle_index_is_an_error() {
        assert_eq!(
            TriangleBvh::new(&[[0.0; 3]; 3], &[[0, 1, 2], [0, 1, 3]]).err(),
            Some(LossError::FaceVertexOutOfRange {
                face: 1,
                vertex: 3,
                num_vertices: 3
            })
        );
    }
}
