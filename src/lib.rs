//! qvis — fast approximate quantitative visibility.
//!
//! A scene is turned into a 5D discretization of the space of bounded rays:
//! for each direction of a [`direction::DirectionSet`], a [`frame::Frame`]
//! holds a stack of binary slices of the scene ([`slice`]). A segment is then
//! classified by looking up one column (or the few columns its projection
//! crosses) instead of the triangles, so its cost does not grow with the
//! triangle count. [`reference`] is the exact BVH ray caster every accuracy
//! figure is measured against. See `ARCHITECTURE.md` for the walk-through.
//!
//! The everyday path is re-exported here: load a [`Scene`], [`build`] its
//! [`Archive`], open it, and ask an [`Answerer`] — the archive's
//! [`Index`] or the exact [`Reference`] — about a batch of [`Segment`]s:
//!
//! ```
//! use qvis::{
//!     Answerer, Archive, BuildParams, DirectionMode, FrameParams, FrameSizing, QueryOptions,
//!     Reference, Scene, Segment, Verify,
//! };
//!
//! // The closed shell of the cube [-1, 1]³ (12 triangles), one of the samples.
//! let triangles = qvis::scene::samples::sample_triangles("closed_box").unwrap_or_default();
//! let world: Vec<_> = triangles.iter().map(|t| t.map(glam::Vec3::as_dvec3)).collect();
//! let scene = Scene::from_world("closed_box", &world, Default::default());
//!
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("closed_box.qvis");
//! // K = 3 · 3² = 27 directions of 64 × 64 × 63 voxels (the defaults: 507
//! // directions, voxels of 1/256 of the scene's diagonal).
//! let frames = FrameParams { resolution: 64, slices: 63 };
//! let params = BuildParams {
//!     direction_resolution: 3,
//!     sizing: Some(FrameSizing::Fixed(frames)),
//!     ..Default::default()
//! };
//! qvis::build(&scene, &params, &path, |_| std::ops::ControlFlow::Continue(()))?;
//! let archive = Archive::open(&path, Verify::AtOpen)?;
//!
//! // Through two walls, and above the lid.
//! let through = Segment::new([-2.0, 0.5, 0.5].into(), [2.0, 0.5, 0.5].into());
//! let above = Segment::new([-2.0, 1.5, 0.0].into(), [2.0, 1.5, 0.0].into());
//! let batch = [through, above].map(|s| s.to_local(scene.origin));
//! let batch = batch.into_iter().collect::<Result<Vec<_>, _>>()?;
//!
//! let approximate = archive
//!     .index()
//!     .answerer(QueryOptions::default(), DirectionMode::Nearest);
//! assert_eq!(approximate.answer_batch(&batch).occluded, [true, false]);
//! let exact = Reference::new(&scene);
//! assert_eq!(exact.answer_batch(&batch).occluded, [true, false]);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! # Features
//!
//! The core (everything above) needs none; all but `embree` are on by default.
//!
//! * `gpu` — the wgpu slicer ([`slice::gpu`], `Slicer::Gpu`); without it
//!   every build slices on the CPU.
//! * `server` — the HTTP service ([`server`]: axum, tokio) and the OpenAPI
//!   schemas (`utoipa`) of the wire types.
//! * `client` — the blocking HTTP client ([`client`]; implies `server`,
//!   whose JSON types it speaks).
//! * `cli` — what the `qvis` binary adds: `clap` derives on the core enums
//!   and the benchmark harness ([`bench`]). The binary needs `cli` and `server`.
//! * `embree` (off by default) — Embree 3 as a second exact answerer
//!   (`embree`), linked from the system's `libembree3`, so that `qvis bench`
//!   and `qvis query --exact` also measure it.

#![warn(missing_docs)]

pub mod archive;
#[cfg(feature = "cli")]
pub mod bench;
#[cfg(feature = "client")]
pub mod client;
pub mod direction;
#[cfg(feature = "embree")]
pub mod embree;
pub mod encoding;
pub mod frame;
pub mod query;
pub mod reference;
pub mod render;
pub mod scene;
#[cfg(feature = "server")]
pub mod server;
pub mod slice;
pub mod stats;
pub mod wire;
pub mod workload;

pub use archive::{Archive, ArchiveError, BuildParams, Verify, build};
pub use direction::DirectionSet;
pub use encoding::EncodingKind;
pub use frame::{FrameParams, FrameSizing};
pub use query::pencil::{PencilAnswer, PencilQuery};
pub use query::{
    Answer, Answerer, Answers, Cancel, DirectionMode, Index, LocalSegment, QueryError,
    QueryOptions, Segment, Variant,
};
pub use reference::Reference;
pub use scene::{LoadLimits, Scene, SceneError};
pub use slice::SliceRule;
