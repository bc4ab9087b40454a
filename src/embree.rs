//! Embree 3's `rtcOccluded1` as an [`Answerer`]: the ray caster users would
//! pick instead of qvis, measured in the same run (feature `embree`, which
//! links the system's `libembree3`; Debian's `libembree-dev`).
//!
//! Same rule as [`Reference`](crate::reference::Reference): a segment
//! p0 → p1 is occluded when a triangle meets it at a parameter
//! t ∈ [ε, 1 − ε] with ε = [`ENDPOINT_TRIM`], one ray per segment from p0
//! along the unit direction with tnear = ε·length and tfar = (1 − ε)·length,
//! in f32 as obvhs gets them. The two casters can still disagree on grazing
//! segments (an edge, a vertex, or a hit at t within f32 rounding of tnear
//! or tfar), where each decides by its own arithmetic; robust mode (the
//! scene flag) keeps Embree from missing hits through shared edges.
//!
//! The `embree` 0.3 crate's safe types chain lifetimes (device → scene →
//! committed scene), so one value cannot own all three, and they set no scene
//! flags; this module uses its raw bindings (`embree::sys`) and owns the
//! handles itself.

use embree::sys;
use glam::DVec3;

use crate::query::{Answer, Answerer, LocalSegment};
use crate::reference::ENDPOINT_TRIM;
use crate::scene::Scene;

/// Embree refused to build the scene.
#[derive(Debug, thiserror::Error)]
#[error("Embree: {0}")]
pub struct EmbreeError(String);

/// A committed, robust Embree scene of one [`Scene`]'s local triangles.
pub struct Embree {
    device: sys::RTCDevice,
    scene: sys::RTCScene,
    empty: bool,
}

// SAFETY: the handles are only used for `rtcOccluded1` on a committed scene,
// which Embree documents as thread-safe, and released once in `Drop`; nothing
// mutates the scene after `new` returns.
unsafe impl Send for Embree {}
// SAFETY: as for `Send`: concurrent `rtcOccluded1` calls on a committed scene are allowed.
unsafe impl Sync for Embree {}

impl Embree {
    /// Build the BVH over `scene`'s triangles (Embree's default build
    /// quality, robust traversal), unindexed: three vertices per triangle.
    pub fn new(scene: &Scene) -> Result<Self, EmbreeError> {
        // SAFETY: a null config string asks for the default device.
        let device = unsafe { sys::rtcNewDevice(std::ptr::null()) };
        if device.is_null() {
            return Err(EmbreeError("no device (unsupported CPU?)".into()));
        }
        // SAFETY: `device` is a live device; the scene is released in `Drop`.
        let handle = unsafe { sys::rtcNewScene(device) };
        let embree = Self {
            device,
            scene: handle,
            empty: scene.triangles.is_empty(),
        };
        embree.check()?;
        if !embree.empty {
            embree.attach(&scene.triangles)?;
        }
        // SAFETY: `scene` is live and only this thread holds it until `new` returns.
        unsafe {
            sys::rtcSetSceneFlags(embree.scene, sys::RTCSceneFlags::ROBUST);
            sys::rtcCommitScene(embree.scene);
        }
        embree.check()?;
        Ok(embree)
    }

    /// Attach one triangle geometry holding `triangles`.
    fn attach(&self, triangles: &[crate::scene::Triangle]) -> Result<(), EmbreeError> {
        let vertices = 3 * triangles.len();
        // SAFETY: the device is live; the geometry is released below once
        // attached (the scene keeps its own reference).
        let geometry = unsafe { sys::rtcNewGeometry(self.device, sys::RTCGeometryType::TRIANGLE) };
        // SAFETY: Embree allocates each buffer for `count` items of the
        // stride given (12 bytes: FLOAT3 and UINT3) and returns null on
        // failure; a non-null pointer is valid for that many writes of
        // `[f32; 3]` / `[u32; 3]`, which are 4-byte aligned like the buffer.
        unsafe {
            let positions = sys::rtcSetNewGeometryBuffer(
                geometry,
                sys::RTCBufferType::VERTEX,
                0,
                sys::RTCFormat::FLOAT3,
                12,
                vertices,
            ) as *mut [f32; 3];
            let indices = sys::rtcSetNewGeometryBuffer(
                geometry,
                sys::RTCBufferType::INDEX,
                0,
                sys::RTCFormat::UINT3,
                12,
                triangles.len(),
            ) as *mut [u32; 3];
            if positions.is_null() || indices.is_null() {
                sys::rtcReleaseGeometry(geometry);
                return Err(self
                    .error()
                    .unwrap_or_else(|| EmbreeError("no buffer".into())));
            }
            let positions = std::slice::from_raw_parts_mut(positions, vertices);
            let indices = std::slice::from_raw_parts_mut(indices, triangles.len());
            for (k, (t, i)) in triangles.iter().zip(indices).enumerate() {
                let first = 3 * k as u32;
                *i = [first, first + 1, first + 2];
                for (c, p) in t.iter().enumerate() {
                    positions[3 * k + c] = p.to_array();
                }
            }
            sys::rtcCommitGeometry(geometry);
            sys::rtcAttachGeometry(self.scene, geometry);
            sys::rtcReleaseGeometry(geometry);
        }
        self.check()
    }

    /// The device's pending error, if any (reading it clears it).
    fn error(&self) -> Option<EmbreeError> {
        // SAFETY: the device is live.
        let code = unsafe { sys::rtcGetDeviceError(self.device) };
        (code != sys::RTCError::NONE).then(|| EmbreeError(format!("{code:?}")))
    }

    fn check(&self) -> Result<(), EmbreeError> {
        self.error().map_or(Ok(()), Err)
    }

    /// Is the segment between local points `p0` and `p1` occluded?
    pub fn occluded(&self, p0: DVec3, p1: DVec3) -> bool {
        let delta = p1 - p0;
        let length = delta.length();
        if length == 0.0 || self.empty {
            return false;
        }
        let [org_x, org_y, org_z] = p0.as_vec3().to_array();
        let [dir_x, dir_y, dir_z] = (delta / length).as_vec3().to_array();
        let mut ray = sys::RTCRay {
            org_x,
            org_y,
            org_z,
            tnear: (length * ENDPOINT_TRIM) as f32,
            dir_x,
            dir_y,
            dir_z,
            time: 0.0,
            tfar: (length * (1.0 - ENDPOINT_TRIM)) as f32,
            mask: u32::MAX,
            id: 0,
            flags: 0,
        };
        let mut context = sys::RTCIntersectContext {
            flags: sys::RTCIntersectContextFlags::INCOHERENT,
            filter: None,
            instID: [u32::MAX],
        };
        // SAFETY: the scene is committed and outlives the call; `context`
        // is initialised as `rtcInitIntersectContext` would (no filter, no
        // instance) and `ray` is a valid, 16-byte aligned RTCRay, both
        // exclusively borrowed for the call.
        unsafe { sys::rtcOccluded1(self.scene, &mut context, &mut ray) };
        // Embree marks an occluded ray by setting tfar to −∞.
        ray.tfar == f32::NEG_INFINITY
    }
}

impl Drop for Embree {
    fn drop(&mut self) {
        // SAFETY: the device is live (checked in `new`), the scene live
        // unless Embree could not make one; each is released exactly once,
        // the scene first.
        unsafe {
            if !self.scene.is_null() {
                sys::rtcReleaseScene(self.scene);
            }
            sys::rtcReleaseDevice(self.device);
        }
    }
}

/// The exact answers by Embree: all or nothing, never graded.
impl Answerer for Embree {
    fn answer(&self, segment: &LocalSegment) -> Answer {
        Answer::all_or_nothing(self.occluded(segment.p0, segment.p1))
    }
}
