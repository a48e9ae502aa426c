//! # cmm-accuracy
//!
//! Cooperative map matching (CMM) of connected vehicles, after Shen, Sun and Zhao,
//! *The Impact of Road Configuration in V2V-based Cooperative Localization*.
//!
//! The crate is layered. Domain modules hold the mathematics and know nothing of HTTP:
//!
//! - [`geometry`]: exact half-plane intersection, polygon moments, centroid Jacobians.
//! - [`estimator`]: CMM estimators (centroid rule, weighted posterior) built on [`geometry`].
//! - [`geodesy`]: WGS84 latitude/longitude to a local east/north tangent plane and back.
//! - [`theory`]: the paper's closed forms (eqs. 12-38) next to exact counterparts.
//! - [`traffic`]: BSM ingest, traffic distributions and accuracy prediction.
//! - [`osm`]: traffic distributions from OpenStreetMap road geometry.
//!
//! [`cancel`] holds the cancellation token that long domain computations check between units
//! of work; [`seed`] the SplitMix64 mixing that derives per-draw seeds;
//! [`parallelism`] the one thread budget sized at start-up. [`render`] turns
//! domain results into PNG, GeoJSON and SVG. The HTTP service lives
//! in [`api`] only; [`cli`] holds the command-line front end.

pub mod api;
pub mod cancel;
pub mod cli;
pub mod estimator;
pub mod geodesy;
pub mod geometry;
pub mod osm;
pub mod parallelism;
pub mod render;
pub mod seed;
pub mod theory;
pub mod traffic;
