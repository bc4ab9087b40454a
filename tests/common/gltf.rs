//! glTF documents written by hand for the tests: one mesh per primitive,
//! every buffer as a data URI, a file or a GLB binary chunk.
#![allow(dead_code)] // each test binary uses a different part of the builder

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;

/// Primitive modes.
pub const POINTS: u32 = 0;
pub const LINES: u32 = 1;
pub const TRIANGLES: u32 = 4;
pub const TRIANGLE_STRIP: u32 = 5;
pub const TRIANGLE_FAN: u32 = 6;

/// Index component types.
pub const U8: u32 = 5121;
pub const U16: u32 = 5123;
pub const U32: u32 = 5125;

/// One primitive: mode, positions and optional (component type, indices).
pub struct Prim {
    pub mode: u32,
    pub positions: Vec<[f32; 3]>,
    pub indices: Option<(u32, Vec<u32>)>,
}

/// A glTF document with one mesh per primitive, all in one buffer.
#[derive(Default)]
pub struct Doc {
    pub prims: Vec<Prim>,
    /// `nodes`, `scenes` and `scene` members; default: one root node per mesh.
    pub nodes: Option<String>,
    /// Further top-level members.
    pub extra: &'static str,
    /// Whether every primitive uses material 0.
    pub material: bool,
}

impl Doc {
    pub fn prim(
        mut self,
        mode: u32,
        positions: &[[f32; 3]],
        indices: Option<(u32, &[u32])>,
    ) -> Self {
        self.prims.push(Prim {
            mode,
            positions: positions.to_vec(),
            indices: indices.map(|(kind, list)| (kind, list.to_vec())),
        });
        self
    }

    /// The document with its buffer in a base64 data URI.
    pub fn gltf(&self) -> String {
        let (bin, members) = self.encode();
        self.document(&members, &data_uri_buffer(&bin, bin.len()))
    }

    /// The document referring to its buffer as the file `uri`, and the buffer.
    pub fn gltf_with_bin(&self, uri: &str) -> (String, Vec<u8>) {
        let (bin, members) = self.encode();
        let buffer = format!(r#"{{"byteLength":{},"uri":"{uri}"}}"#, bin.len());
        (self.document(&members, &buffer), bin)
    }

    /// The document as GLB, its buffer in the binary chunk.
    pub fn glb(&self) -> Vec<u8> {
        let (bin, members) = self.encode();
        let json = self.document(&members, &format!(r#"{{"byteLength":{}}}"#, bin.len()));
        glb(json, Some(&bin))
    }

    /// The document as GLB without a binary chunk, its buffer given as JSON.
    pub fn glb_with_buffer(&self, buffer: &str) -> Vec<u8> {
        let (_, members) = self.encode();
        glb(self.document(&members, buffer), None)
    }

    pub fn document(&self, members: &str, buffer: &str) -> String {
        let roots: Vec<String> = (0..self.prims.len()).map(|i| i.to_string()).collect();
        let nodes: Vec<String> = (0..self.prims.len())
            .map(|i| format!(r#"{{"mesh":{i}}}"#))
            .collect();
        let default_nodes = format!(
            r#""nodes":[{}],"scenes":[{{"nodes":[{}]}}],"scene":0"#,
            nodes.join(","),
            roots.join(",")
        );
        let mut parts = vec![
            r#""asset":{"version":"2.0"}"#.to_string(),
            members.to_string(),
            format!(r#""buffers":[{buffer}]"#),
            self.nodes.clone().unwrap_or(default_nodes),
        ];
        parts.extend((!self.extra.is_empty()).then(|| self.extra.to_string()));
        format!("{{{}}}", parts.join(","))
    }

    /// The buffer and the `bufferViews`, `accessors` and `meshes` members.
    pub fn encode(&self) -> (Vec<u8>, String) {
        let mut layout = Layout::default();
        let mut meshes = Vec::new();
        for prim in &self.prims {
            let bytes: Vec<u8> = prim
                .positions
                .iter()
                .flatten()
                .flat_map(|v| v.to_le_bytes())
                .collect();
            let (min, max) = bounds(&prim.positions);
            let kind = format!(r#""type":"VEC3","min":{min:?},"max":{max:?}"#);
            let position = layout.add(&bytes, 5126, prim.positions.len(), &kind);
            let mut fields = format!(
                r#""attributes":{{"POSITION":{position}}},"mode":{}"#,
                prim.mode
            );
            if let Some((component_type, list)) = &prim.indices {
                let bytes = index_bytes(*component_type, list);
                let indices = layout.add(&bytes, *component_type, list.len(), r#""type":"SCALAR""#);
                fields += &format!(r#","indices":{indices}"#);
            }
            if self.material {
                fields += r#","material":0"#;
            }
            meshes.push(format!(r#"{{"primitives":[{{{fields}}}]}}"#));
        }
        let members = format!(
            r#""bufferViews":[{}],"accessors":[{}],"meshes":[{}]"#,
            layout.views.join(","),
            layout.accessors.join(","),
            meshes.join(",")
        );
        (layout.bin, members)
    }
}

/// A small GLB of `nodes` root nodes each placing one mesh of `triangles`
/// triangles (all on the same three vertices): an instancing bomb.
pub fn instancing_bomb(nodes: usize, triangles: usize) -> Vec<u8> {
    let corners: Vec<u32> = [0, 1, 2].repeat(triangles);
    let nodes = vec![r#"{"mesh":0}"#; nodes].join(",");
    // No scenes: every root node is placed.
    Doc {
        nodes: Some(format!(r#""nodes":[{nodes}]"#)),
        ..Doc::default()
    }
    .prim(
        TRIANGLES,
        &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]],
        Some((U8, &corners)),
    )
    .glb()
}

/// A buffer being filled, with its views and accessors as JSON.
#[derive(Default)]
struct Layout {
    bin: Vec<u8>,
    views: Vec<String>,
    accessors: Vec<String>,
}

impl Layout {
    /// Append `bytes` (4-aligned) with a view and an accessor over them; returns the accessor index.
    fn add(&mut self, bytes: &[u8], component_type: u32, count: usize, kind: &str) -> usize {
        self.bin.resize(self.bin.len().next_multiple_of(4), 0);
        let (offset, length) = (self.bin.len(), bytes.len());
        self.views.push(format!(
            r#"{{"buffer":0,"byteOffset":{offset},"byteLength":{length}}}"#
        ));
        self.bin.extend_from_slice(bytes);
        let view = self.views.len() - 1;
        self.accessors.push(format!(
            r#"{{"bufferView":{view},"componentType":{component_type},"count":{count},{kind}}}"#
        ));
        self.accessors.len() - 1
    }
}

/// A buffer holding `data` in a base64 data URI, declaring `byte_length` bytes.
pub fn data_uri_buffer(data: &[u8], byte_length: usize) -> String {
    let uri = format!(
        "data:application/octet-stream;base64,{}",
        BASE64.encode(data)
    );
    format!(r#"{{"byteLength":{byte_length},"uri":"{uri}"}}"#)
}

/// A GLB file: the JSON chunk, then the binary chunk if any.
pub fn glb(mut json: String, bin: Option<&[u8]>) -> Vec<u8> {
    while !json.len().is_multiple_of(4) {
        json.push(' ');
    }
    let bin_chunk = bin.map_or(0, |bin| 8 + bin.len());
    let length = 12 + 8 + json.len() + bin_chunk;
    let mut glb = b"glTF".to_vec();
    for word in [2, length, json.len()] {
        glb.extend_from_slice(&(word as u32).to_le_bytes());
    }
    glb.extend_from_slice(b"JSON");
    glb.extend_from_slice(json.as_bytes());
    if let Some(bin) = bin {
        glb.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        glb.extend_from_slice(b"BIN\0");
        glb.extend_from_slice(bin);
    }
    glb
}

fn index_bytes(kind: u32, indices: &[u32]) -> Vec<u8> {
    let width = match kind {
        U8 => 1,
        U16 => 2,
        _ => 4,
    };
    indices
        .iter()
        .flat_map(|i| i.to_le_bytes()[..width].to_vec())
        .collect()
}

/// Per-axis min and max, ignoring NaN (as the JSON must hold numbers).
fn bounds(positions: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let mut min = [f32::INFINITY; 3];
    let mut max = [f32::NEG_INFINITY; 3];
    for p in positions {
        for axis in 0..3 {
            min[axis] = min[axis].min(p[axis]);
            max[axis] = max[axis].max(p[axis]);
        }
    }
    (min, max)
}
