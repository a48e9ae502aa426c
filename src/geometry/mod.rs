//! Exact planar geometry for CMM: half-plane intersection and polygon moments.
//!
//! Everything here is deterministic floating-point geometry with no sampling. The feasible set
//! Ω of the paper (eq. 4) is an intersection of half-planes; [`intersect_half_planes`] returns
//! it as a convex polygon in O(N log N), or says that it is unbounded or empty.

mod halfplane;
mod polygon;

pub use halfplane::{intersect_half_planes, HalfPlane, Intersection};
pub use polygon::ConvexPolygon;
