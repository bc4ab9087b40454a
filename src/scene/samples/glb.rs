//! A minimal binary glTF 2.0 writer: one indexed triangle mesh, nothing else.

use std::borrow::Cow;
use std::collections::HashMap;

use glam::Vec3;
use gltf::json::{
    self, Accessor, Buffer, Index, Mesh, Node, Root, Scene, Value,
    accessor::{ComponentType, GenericComponentType, Type},
    buffer::{Target, View},
    mesh::{Mode, Primitive, Semantic},
    validation::{Checked::Valid, USize64},
};

/// Bytes of one POSITION element (three little-endian f32).
const POSITION_BYTES: usize = 12;
/// Bytes of one index (little-endian u32).
const INDEX_BYTES: usize = 4;

/// A `.glb` holding `triangles` as one mesh of one node of the default scene.
///
/// Vertices with identical bits are shared so that fans (needle tufts, leaf
/// clusters, tube rings) are stored once; the vertex order is the order of
/// first use, so the bytes depend only on `triangles`.
pub fn glb_from_triangles(triangles: &[[Vec3; 3]]) -> Vec<u8> {
    let (positions, indices) = index_vertices(triangles);
    let mut bin =
        Vec::with_capacity(positions.len() * POSITION_BYTES + indices.len() * INDEX_BYTES);
    // Explicit little endian: the glb layout must not depend on the host.
    bin.extend(
        positions
            .iter()
            .flat_map(|p| p.to_array())
            .flat_map(f32::to_le_bytes),
    );
    bin.extend(indices.iter().flat_map(|i| i.to_le_bytes()));
    let json = json::serialize::to_vec(&document(&positions, indices.len()))
        .expect("a glTF document of plain numbers always serializes");
    let glb = gltf::binary::Glb {
        header: gltf::binary::Header {
            magic: *b"glTF",
            version: 2,
            length: glb_length(json.len(), bin.len()),
        },
        json: Cow::Owned(json),
        bin: Some(Cow::Owned(bin)),
    };
    glb.to_vec().expect("writing into a Vec cannot fail")
}

/// Shared vertex positions and the u32 index list over them.
fn index_vertices(triangles: &[[Vec3; 3]]) -> (Vec<Vec3>, Vec<u32>) {
    let mut positions = Vec::new();
    let mut slot: HashMap<[u32; 3], u32> = HashMap::new();
    let indices = triangles
        .iter()
        .flatten()
        .map(|p| {
            *slot
                .entry(p.to_array().map(f32::to_bits))
                .or_insert_with(|| {
                    positions.push(*p);
                    u32::try_from(positions.len() - 1).expect("fewer than 2^32 vertices")
                })
        })
        .collect();
    (positions, indices)
}

/// Total file length: header, then each chunk's 8-byte header and its data
/// padded to 4 bytes (as `Glb::to_vec` pads it).
fn glb_length(json_len: usize, bin_len: usize) -> u32 {
    let chunk = |len: usize| 8 + len.next_multiple_of(4);
    u32::try_from(12 + chunk(json_len) + chunk(bin_len)).expect("a glb is smaller than 4 GiB")
}

/// The JSON chunk: buffer 0 holds the positions, then the indices.
fn document(positions: &[Vec3], index_count: usize) -> Root {
    let position_len = positions.len() * POSITION_BYTES;
    let index_len = index_count * INDEX_BYTES;
    let mut root = Root::default();
    root.asset.generator = Some("qvis samples".into());
    let buffer = root.push(Buffer {
        byte_length: USize64::from(position_len + index_len),
        name: None,
        uri: None,
        extensions: None,
        extras: Default::default(),
    });
    let position_view = root.push(view(buffer, 0, position_len, Target::ArrayBuffer));
    let index_view = root.push(view(
        buffer,
        position_len,
        index_len,
        Target::ElementArrayBuffer,
    ));
    let (min, max) = extent(positions);
    let position = root.push(accessor(
        position_view,
        positions.len(),
        ComponentType::F32,
        Type::Vec3,
        Some((min, max)),
    ));
    let indices = root.push(accessor(
        index_view,
        index_count,
        ComponentType::U32,
        Type::Scalar,
        None,
    ));
    let primitive = Primitive {
        attributes: [(Valid(Semantic::Positions), position)].into(),
        indices: Some(indices),
        material: None,
        mode: Valid(Mode::Triangles),
        targets: None,
        extensions: None,
        extras: Default::default(),
    };
    let mesh = root.push(Mesh {
        primitives: vec![primitive],
        weights: None,
        name: None,
        extensions: None,
        extras: Default::default(),
    });
    let node = root.push(Node {
        mesh: Some(mesh),
        ..Default::default()
    });
    let scene = root.push(Scene {
        nodes: vec![node],
        name: None,
        extensions: None,
        extras: Default::default(),
    });
    root.scene = Some(scene);
    root
}

fn view(buffer: Index<Buffer>, offset: usize, len: usize, target: Target) -> View {
    View {
        buffer,
        byte_length: USize64::from(len),
        byte_offset: Some(USize64::from(offset)),
        byte_stride: None,
        target: Some(Valid(target)),
        name: None,
        extensions: None,
        extras: Default::default(),
    }
}

/// A tightly packed accessor over a whole view; `bounds` is `(min, max)`,
/// which the spec requires for POSITION.
fn accessor(
    view: Index<View>,
    count: usize,
    component: ComponentType,
    type_: Type,
    bounds: Option<(Vec3, Vec3)>,
) -> Accessor {
    let to_json = |v: Vec3| Value::from(v.to_array().to_vec());
    Accessor {
        buffer_view: Some(view),
        byte_offset: None,
        count: USize64::from(count),
        component_type: Valid(GenericComponentType(component)),
        type_: Valid(type_),
        min: bounds.map(|(min, _)| to_json(min)),
        max: bounds.map(|(_, max)| to_json(max)),
        normalized: false,
        sparse: None,
        name: None,
        extensions: None,
        extras: Default::default(),
    }
}

/// Componentwise min and max of the positions (zero for none).
fn extent(positions: &[Vec3]) -> (Vec3, Vec3) {
    let first = positions.first().copied().unwrap_or(Vec3::ZERO);
    positions
        .iter()
        .fold((first, first), |(min, max), &p| (min.min(p), max.max(p)))
}
