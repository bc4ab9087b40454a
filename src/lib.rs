//! qvis — fast approximate quantitative visibility.
//!
//! A scene is turned into a 5D discretization of the space of bounded rays:
//! for each direction of a [`direction::DirectionSet`], a [`frame::Frame`]
//! holds a stack of binary slices of the scene ([`slice`]). A segment is then
//! classified by looking up one column (or the few columns its projection
//! crosses) instead of the triangles, so its cost does not grow with the
//! triangle count. [`reference`] is the exact BVH ray caster every accuracy
//! figure is measured against. See `ARCHITECTURE.md` for the walk-through.

pub mod archive;
pub mod bench;
pub mod client;
pub mod direction;
pub mod encoding;
pub mod frame;
pub mod query;
pub mod reference;
pub mod scene;
pub mod server;
pub mod slice;
pub mod stats;
pub mod wire;
pub mod workload;
