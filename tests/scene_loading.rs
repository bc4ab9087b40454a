//! Scene loading: the real third-party models, small hand-made glTF documents
//! for each rule of the glTF loader, and OBJ.

use std::path::{Path, PathBuf};

use base64::Engine as _;
use base64::engine::general_purpose::STANDARD as BASE64;
use glam::DVec3;
use qvis::scene::{Scene, SceneError};

/// The real models and their triangle counts, from `scenes-real/README.md`.
const REAL_MODELS: [(&str, usize); 6] = [
    ("sponza/Sponza.gltf", 262_087),
    ("breakfast-room/BreakfastRoom.gltf", 262_687),
    ("fern-02/fern_02.glb", 6_232),
    ("painted-wooden-stool/painted_wooden_stool_1k.gltf", 676),
    ("medieval-fence/fence.glb", 208),
    ("stanford-bunny/stanford-bunny.obj", 69_451),
];

/// Primitive modes.
const POINTS: u32 = 0;
const LINES: u32 = 1;
const TRIANGLES: u32 = 4;
const TRIANGLE_STRIP: u32 = 5;
const TRIANGLE_FAN: u32 = 6;

/// Index component types.
const U8: u32 = 5121;
const U16: u32 = 5123;
const U32: u32 = 5125;

#[test]
fn real_models_load_with_the_stated_counts() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../shared/scenes-real");
    if !root.is_dir() {
        eprintln!("skipping: {} not found", root.display());
        return;
    }
    for (file, triangles) in REAL_MODELS {
        let path = root.join(file);
        let scene = load(&path);
        let stats = &scene.stats;
        let bounds = scene.world_bounds();
        println!(
            "{file}: read {}, kept {}, dropped {} degenerate + {} non-finite, \
             {} instances, {} warnings, bounds {:.4} to {:.4}",
            stats.triangles_read,
            stats.kept(),
            stats.dropped_degenerate,
            stats.dropped_non_finite,
            stats.mesh_instances,
            stats.warnings.len(),
            bounds.min,
            bounds.max
        );
        for warning in &stats.warnings {
            println!("    warning: {warning}");
        }
        assert_eq!(stats.triangles_read, triangles, "{file}");
        assert!(stats.kept() > 0, "{file}");
        assert!(bounds.min.is_finite() && bounds.max.is_finite(), "{file}");
        assert_eq!(load(&path).content_hash, scene.content_hash, "{file}");
    }
}

#[test]
fn node_transforms_compose_down_the_hierarchy() {
    let doc = Doc {
        nodes: Some(
            r#""nodes":[{"translation":[10,0,0],"scale":[2,2,2],"children":[1]},
                        {"translation":[0,1,0],"scale":[1,1,3],"mesh":0}],
               "scenes":[{"nodes":[0]}],"scene":0"#,
        ),
        ..Doc::default()
    }
    .prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 1.]], None);
    let scene = load_gltf("hierarchy", &doc);
    // world = T(10,0,0) S(2) T(0,1,0) S(1,1,3) p
    let bounds = scene.world_bounds();
    assert_eq!(bounds.min, DVec3::new(10., 2., 0.));
    assert_eq!(bounds.max, DVec3::new(12., 4., 6.));
}

#[test]
fn strips_and_fans_make_n_minus_2_triangles_and_points_lines_are_skipped() {
    let strip = [
        [0., 0., 0.],
        [0., 1., 0.],
        [1., 0., 0.],
        [1., 1., 0.],
        [2., 0., 0.],
    ];
    let fan = [
        [0., 0., 0.],
        [1., 0., 0.],
        [1., 1., 0.],
        [0., 1., 0.],
        [-1., 1., 0.],
        [-1., 0., 0.],
    ];
    let doc = Doc::default()
        .prim(TRIANGLE_STRIP, &strip, None)
        .prim(TRIANGLE_FAN, &fan, None)
        .prim(POINTS, &strip, None)
        .prim(LINES, &fan, None);
    let stats = load_gltf("strip-fan", &doc).stats;
    assert_eq!(stats.triangles_read, 3 + 4);
    assert_eq!(stats.kept(), 7);
    assert_eq!(stats.skipped_point_line_primitives, 2);
    assert_eq!(stats.mesh_instances, 2);
}

#[test]
fn indices_of_each_width_and_out_of_range_ones() {
    let quad = [[0., 0., 0.], [1., 0., 0.], [1., 1., 0.], [0., 1., 0.]];
    let doc = Doc::default()
        .prim(TRIANGLES, &quad, Some((U8, &[0, 1, 2, 0, 2, 3])))
        .prim(TRIANGLES, &quad, Some((U16, &[0, 1, 2, 0, 2, 3])))
        .prim(TRIANGLES, &quad, Some((U32, &[0, 1, 2, 0, 2, 3])))
        .prim(TRIANGLES, &quad, Some((U16, &[0, 1, 2, 0, 2, 9])));
    let stats = load_gltf("indices", &doc).stats;
    assert_eq!(stats.triangles_read, 2 + 2 + 2 + 1);
    assert!(
        has_warning(&stats.warnings, "out-of-range"),
        "{:?}",
        stats.warnings
    );
}

#[test]
fn unknown_required_extension_and_missing_image_only_warn() {
    let doc = Doc {
        extra: r#""extensionsUsed":["VENDOR_unknown"],"extensionsRequired":["VENDOR_unknown"],
                  "images":[{"uri":"missing.png"}],"textures":[{"source":0}],
                  "materials":[{"pbrMetallicRoughness":{"baseColorTexture":{"index":0}}}]"#,
        material: true,
        ..Doc::default()
    }
    .prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]], None);
    let stats = load_gltf("extension-image", &doc).stats;
    assert_eq!(stats.triangles_read, 1);
    assert!(
        has_warning(&stats.warnings, "VENDOR_unknown"),
        "{:?}",
        stats.warnings
    );
}

#[test]
fn degenerate_and_non_finite_triangles_are_dropped_and_counted() {
    let nan = f32::NAN;
    let positions = [
        [0., 0., 0.],
        [1., 0., 0.],
        [0., 1., 0.], // kept
        [0., 0., 0.],
        [0., 0., 0.],
        [1., 1., 1.], // repeated vertex
        [0., 0., 0.],
        [nan, 0., 0.],
        [0., 1., 0.], // NaN vertex
    ];
    let doc = Doc::default().prim(TRIANGLES, &positions, None);
    let stats = load_gltf("dropped", &doc).stats;
    assert_eq!(stats.triangles_read, 3);
    assert_eq!(stats.dropped_degenerate, 1);
    assert_eq!(stats.dropped_non_finite, 1);
    assert_eq!(stats.kept(), 1);
}

#[test]
fn glb_and_external_buffers_load_and_a_missing_buffer_is_an_io_error() {
    let doc = Doc::default().prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]], None);
    let dir = TempDir::new("buffers");
    std::fs::write(dir.0.join("t.glb"), doc.glb()).unwrap();
    assert_eq!(load(&dir.0.join("t.glb")).stats.triangles_read, 1);

    let (json, bin) = doc.gltf_with_bin("my%20geometry.bin");
    std::fs::write(dir.0.join("t.gltf"), &json).unwrap();
    let error = Scene::load(&dir.0.join("t.gltf")).unwrap_err();
    assert!(matches!(error, SceneError::Io { ref path, .. } if path.ends_with("my geometry.bin")));
    std::fs::write(dir.0.join("my geometry.bin"), bin).unwrap();
    assert_eq!(load(&dir.0.join("t.gltf")).stats.triangles_read, 1);
}

#[test]
fn malformed_files_are_errors_not_panics() {
    let dir = TempDir::new("malformed");
    let error_for = |name: &str, bytes: &[u8]| {
        let path = dir.0.join(name);
        std::fs::write(&path, bytes).unwrap();
        Scene::load(&path).err()
    };
    let mut short_glb = b"glTF\x02\0\0\0\x04\0\0\0".to_vec();
    short_glb.extend_from_slice(&[0; 8]);
    let missing_accessor = Doc::default()
        .prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]], None)
        .gltf()
        .replace(r#""POSITION":0"#, r#""POSITION":99"#);
    let too_many_vertices = Doc::default()
        .prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]], None)
        .gltf()
        .replace(r#""count":3"#, r#""count":3000000000"#);
    assert!(matches!(
        error_for("garbage.gltf", b"{ not json"),
        Some(SceneError::Gltf { .. })
    ));
    assert!(matches!(
        error_for("short.glb", &short_glb),
        Some(SceneError::Gltf { .. })
    ));
    assert!(matches!(
        error_for("accessor.gltf", missing_accessor.as_bytes()),
        Some(SceneError::Gltf { .. })
    ));
    assert!(matches!(
        error_for("count.gltf", too_many_vertices.as_bytes()),
        Some(SceneError::Empty { .. })
    ));
}

#[test]
fn a_node_cycle_is_cut_with_a_warning() {
    let doc = Doc {
        nodes: Some(
            r#""nodes":[{"mesh":0,"children":[1]},{"children":[0]}],"scenes":[{"nodes":[0]}]"#,
        ),
        ..Doc::default()
    }
    .prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]], None);
    let stats = load_gltf("cycle", &doc).stats;
    assert_eq!(stats.triangles_read, 1);
    assert!(
        has_warning(&stats.warnings, "reached twice"),
        "{:?}",
        stats.warnings
    );
}

#[test]
fn obj_faces_are_triangulated_and_a_missing_mtl_only_warns() {
    let dir = TempDir::new("obj");
    let path = dir.0.join("quad-and-triangle.obj");
    let obj = "mtllib missing.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\n\
               usemtl paint\nf 1 2 3 4\nf 1 2 5\n";
    std::fs::write(&path, obj).unwrap();
    let stats = load(&path).stats;
    assert_eq!(stats.triangles_read, 3);
    assert_eq!(stats.kept(), 3);
    assert_eq!(stats.mesh_instances, 1);
    assert!(
        has_warning(&stats.warnings, "missing.mtl"),
        "{:?}",
        stats.warnings
    );
}

fn load(path: &Path) -> Scene {
    Scene::load(path).unwrap_or_else(|e| panic!("{e}"))
}

/// Write `doc` as a self-contained `.gltf` in a fresh directory and load it.
fn load_gltf(name: &str, doc: &Doc) -> Scene {
    let dir = TempDir::new(name);
    let path = dir.0.join(format!("{name}.gltf"));
    std::fs::write(&path, doc.gltf()).unwrap();
    load(&path)
}

fn has_warning(warnings: &[String], needle: &str) -> bool {
    warnings.iter().any(|w| w.contains(needle))
}

/// A directory under the system temp dir, removed when dropped.
struct TempDir(PathBuf);

impl TempDir {
    fn new(name: &str) -> Self {
        let dir =
            std::env::temp_dir().join(format!("qvis-scene-loading-{}-{name}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        Self(dir)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

/// One primitive: mode, positions and optional (component type, indices).
struct Prim {
    mode: u32,
    positions: Vec<[f32; 3]>,
    indices: Option<(u32, Vec<u32>)>,
}

/// A glTF document with one mesh per primitive, all in one buffer.
#[derive(Default)]
struct Doc {
    prims: Vec<Prim>,
    /// `nodes`, `scenes` and `scene` members; default: one root node per mesh.
    nodes: Option<&'static str>,
    /// Further top-level members.
    extra: &'static str,
    /// Whether every primitive uses material 0.
    material: bool,
}

impl Doc {
    fn prim(mut self, mode: u32, positions: &[[f32; 3]], indices: Option<(u32, &[u32])>) -> Self {
        self.prims.push(Prim {
            mode,
            positions: positions.to_vec(),
            indices: indices.map(|(kind, list)| (kind, list.to_vec())),
        });
        self
    }

    /// The document with its buffer in a base64 data URI.
    fn gltf(&self) -> String {
        let (bin, members) = self.encode();
        let uri = format!(
            "data:application/octet-stream;base64,{}",
            BASE64.encode(&bin)
        );
        self.document(
            &members,
            &format!(r#"{{"byteLength":{},"uri":"{uri}"}}"#, bin.len()),
        )
    }

    /// The document referring to its buffer as the file `uri`, and the buffer.
    fn gltf_with_bin(&self, uri: &str) -> (String, Vec<u8>) {
        let (bin, members) = self.encode();
        let buffer = format!(r#"{{"byteLength":{},"uri":"{uri}"}}"#, bin.len());
        (self.document(&members, &buffer), bin)
    }

    /// The document as GLB, its buffer in the binary chunk.
    fn glb(&self) -> Vec<u8> {
        let (bin, members) = self.encode();
        let mut json = self.document(&members, &format!(r#"{{"byteLength":{}}}"#, bin.len()));
        while !json.len().is_multiple_of(4) {
            json.push(' ');
        }
        let length = 12 + 8 + json.len() + 8 + bin.len();
        let mut glb = b"glTF".to_vec();
        for word in [2, length, json.len()] {
            glb.extend_from_slice(&(word as u32).to_le_bytes());
        }
        glb.extend_from_slice(b"JSON");
        glb.extend_from_slice(json.as_bytes());
        glb.extend_from_slice(&(bin.len() as u32).to_le_bytes());
        glb.extend_from_slice(b"BIN\0");
        glb.extend_from_slice(&bin);
        glb
    }

    fn document(&self, members: &str, buffer: &str) -> String {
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
            self.nodes.map_or(default_nodes, str::to_string),
        ];
        parts.extend((!self.extra.is_empty()).then(|| self.extra.to_string()));
        format!("{{{}}}", parts.join(","))
    }

    /// The buffer and the `bufferViews`, `accessors` and `meshes` members.
    fn encode(&self) -> (Vec<u8>, String) {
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
