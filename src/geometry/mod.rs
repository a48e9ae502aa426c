//! Exact planar geometry for CMM: half-plane intersection and polygon moments.
//!
//! Everything here is deterministic floating-point geometry with no sampling. The feasible set
//! Ω of the paper (eq. 4) is an intersection of half-planes; [`intersect_half_planes`] returns
//! it as a convex polygon in near-linear time (redundant constraints are discarded before the
//! sort), or says that it is unbounded or empty. [`intersect_half_planes_reference`] is the
//! classic O(N log N) sort and sweep it is checked against and falls back to.

mod edges;
mod halfplane;
mod polygon;
mod prune;
mod reference;
mod regions;
mod sweep;
mod tangent;

pub use halfplane::{intersect_half_planes, HalfPlane, Intersection};
pub(crate) use halfplane::{
    intersect_indexed, intersect_noise_free, intersect_with_noise_free, NoiseFree,
};
pub use polygon::ConvexPolygon;
pub use reference::intersect_half_planes_reference;
