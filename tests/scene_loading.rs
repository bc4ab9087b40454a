//! Scene loading: the real third-party models, small hand-made glTF documents
//! for each rule of the glTF loader, and OBJ.

use std::path::{Path, PathBuf};

use glam::DVec3;
use qvis::scene::{BufferProblem, ExternalFiles, LoadLimits, Scene, SceneProblem};

mod common;
use common::gltf::{
    Doc, LINES, POINTS, TRIANGLE_FAN, TRIANGLE_STRIP, TRIANGLES, U8, U16, U32, data_uri_buffer,
    instancing_bomb,
};
use common::scenes::real_models;

/// The real models and their triangle counts, from `scenes-real/README.md`.
const REAL_MODELS: [(&str, usize); 6] = [
    ("sponza/Sponza.gltf", 262_087),
    ("breakfast-room/BreakfastRoom.gltf", 262_687),
    ("fern-02/fern_02.glb", 6_232),
    ("painted-wooden-stool/painted_wooden_stool_1k.gltf", 676),
    ("medieval-fence/fence.glb", 208),
    ("stanford-bunny/stanford-bunny.obj", 69_451),
];

#[test]
fn real_models_load_with_the_stated_counts() {
    let files: Vec<&str> = REAL_MODELS.iter().map(|(file, _)| *file).collect();
    for (file, path) in real_models(&files) {
        let (_, triangles) = REAL_MODELS.into_iter().find(|(f, _)| *f == file).unwrap();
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
               "scenes":[{"nodes":[0]}],"scene":0"#
                .into(),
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
fn glb_and_external_buffers_load_and_a_missing_buffer_is_named_by_its_uri() {
    let doc = Doc::default().prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]], None);
    let dir = TempDir::new("buffers");
    std::fs::write(dir.0.join("t.glb"), doc.glb()).unwrap();
    assert_eq!(load(&dir.0.join("t.glb")).stats.triangles_read, 1);

    let (json, bin) = doc.gltf_with_bin("my%20geometry.bin");
    std::fs::write(dir.0.join("t.gltf"), &json).unwrap();
    let error = Scene::load(&dir.0.join("t.gltf")).unwrap_err().problem;
    assert!(
        matches!(error, SceneProblem::Buffer { index: 0, ref uri, problem: BufferProblem::Unreadable(_) }
            if uri == "my%20geometry.bin"),
        "{error}"
    );
    std::fs::write(dir.0.join("my geometry.bin"), bin).unwrap();
    assert_eq!(load(&dir.0.join("t.gltf")).stats.triangles_read, 1);
}

#[test]
fn malformed_files_are_errors_not_panics() {
    let dir = TempDir::new("malformed");
    let error_for = |name: &str, bytes: &[u8]| {
        let path = dir.0.join(name);
        std::fs::write(&path, bytes).unwrap();
        Scene::load(&path).err().map(|e| e.problem)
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
        Some(SceneProblem::Gltf(_))
    ));
    assert!(matches!(
        error_for("short.glb", &short_glb),
        Some(SceneProblem::Gltf(_))
    ));
    assert!(matches!(
        error_for("accessor.gltf", missing_accessor.as_bytes()),
        Some(SceneProblem::Gltf(_))
    ));
    assert!(matches!(
        error_for("count.gltf", too_many_vertices.as_bytes()),
        Some(SceneProblem::Empty { .. })
    ));
}

#[test]
fn a_node_cycle_is_cut_with_a_warning() {
    let doc = Doc {
        nodes: Some(
            r#""nodes":[{"mesh":0,"children":[1]},{"children":[0]}],"scenes":[{"nodes":[0]}]"#
                .into(),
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
fn obj_faces_are_triangulated() {
    let dir = TempDir::new("obj");
    let path = dir.0.join("quad-and-triangle.obj");
    let obj = "mtllib missing.mtl\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nv 0 0 1\n\
               usemtl paint\nf 1 2 3 4\nf 1 2 5\n";
    std::fs::write(&path, obj).unwrap();
    let stats = load(&path).stats;
    assert_eq!(stats.triangles_read, 3);
    assert_eq!(stats.kept(), 3);
    assert_eq!(stats.mesh_instances, 1);
}

/// Issue 11, finding 1: an uploaded `.glb` whose buffer is `/etc/passwd`
/// was accepted and its bounds built from the file's bytes.
#[test]
fn finding1_an_upload_cannot_read_a_host_file_by_absolute_uri() {
    refused_naming_the_uri("/etc/passwd");
    refused_alike_whether_it_exists("absolute", |outside| {
        [outside.join("secret.bin"), outside.join("missing.bin")].map(|p| p.display().to_string())
    });
}

/// Issue 11, finding 1: the same through `../../../../etc/passwd`.
#[test]
fn finding1_an_upload_cannot_read_a_host_file_by_relative_uri() {
    refused_naming_the_uri("../../../../etc/passwd");
    refused_alike_whether_it_exists("relative", |_| {
        ["../secret.bin".into(), "../missing.bin".into()]
    });
}

/// Issue 11, finding 2: `"uri": "/dev/zero"` was read without bound.
#[test]
fn finding2_dev_zero_and_other_non_regular_files_are_refused() {
    let dir = TempDir::new("dev-zero");
    let doc = triangle();
    let zero = doc.glb_with_buffer(r#"{"byteLength":36,"uri":"/dev/zero"}"#);
    let problem = |rule| refused_buffer(&dir, "zero.glb", &zero, rule);
    assert!(matches!(
        problem(ExternalFiles::Embedded),
        BufferProblem::NotEmbedded
    ));
    assert!(matches!(
        problem(ExternalFiles::SameFolder),
        BufferProblem::NotInFolder
    ));
    // Even the CLI reads only regular files.
    assert!(matches!(
        problem(ExternalFiles::Any),
        BufferProblem::NotAFile
    ));
    // A symlink in the scene's folder to /dev/zero is no way in either.
    std::os::unix::fs::symlink("/dev/zero", dir.0.join("zero.bin")).unwrap();
    let (linked, _) = doc.gltf_with_bin("zero.bin");
    let problem = refused_buffer(
        &dir,
        "linked.gltf",
        linked.as_bytes(),
        ExternalFiles::SameFolder,
    );
    assert!(matches!(problem, BufferProblem::NotInFolder), "{problem}");
    // A FIFO is refused before it is opened (opening one waits for a writer).
    let fifo = dir.0.join("fifo.bin");
    if std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .is_ok_and(|s| s.success())
    {
        let (piped, _) = doc.gltf_with_bin("fifo.bin");
        for rule in [ExternalFiles::SameFolder, ExternalFiles::Any] {
            let problem = load_limited(&dir, "piped.gltf", piped.as_bytes(), rule)
                .unwrap_err()
                .problem;
            assert!(matches!(problem, SceneProblem::Buffer { .. }), "{problem}");
        }
    } else {
        eprintln!("mkfifo unavailable: the FIFO case is not run");
    }
}

/// Issue 11, finding 2: every read is bounded: a buffer file by its
/// byteLength, all reads together by `max_read_bytes`.
#[test]
fn finding2_reads_are_bounded_by_byte_length_and_the_read_limit() {
    let dir = TempDir::new("bounded");
    let doc = triangle();
    // A 64 GiB sparse file whose first 36 bytes are the buffer.
    let (json, bin) = doc.gltf_with_bin("huge.bin");
    let huge = std::fs::File::create(dir.0.join("huge.bin")).unwrap();
    std::io::Write::write_all(&mut &huge, &bin).unwrap();
    huge.set_len(64 << 30).unwrap();
    let scene = load_limited(
        &dir,
        "huge.gltf",
        json.as_bytes(),
        ExternalFiles::SameFolder,
    )
    .unwrap();
    assert_eq!(scene.stats.triangles_read, 1);

    // A byteLength beyond what is left of the limit is refused unread.
    let json = json.replace(r#""byteLength":36"#, r#""byteLength":68719476736"#);
    let problem = refused_buffer(
        &dir,
        "long.gltf",
        json.as_bytes(),
        ExternalFiles::SameFolder,
    );
    assert!(
        matches!(problem, BufferProblem::OverLimit { .. }),
        "{problem}"
    );

    // The scene file itself is bounded too.
    let path = dir.0.join("big.gltf");
    std::fs::write(&path, doc.gltf()).unwrap();
    let limits = LoadLimits {
        max_read_bytes: 100,
        ..LoadLimits::default()
    };
    let problem = Scene::load_with(&path, &limits).unwrap_err().problem;
    assert!(
        matches!(problem, SceneProblem::TooLarge { limit: 100 }),
        "{problem}"
    );
}

/// A data URI must hold its buffer's byteLength (and at most its padding more).
#[test]
fn a_data_uri_must_match_its_byte_length() {
    let dir = TempDir::new("data-uri");
    let doc = triangle();
    let (bin, members) = doc.encode();
    let load_data = |data: &[u8], byte_length: usize| {
        let gltf = doc.document(&members, &data_uri_buffer(data, byte_length));
        load_limited(&dir, "data.gltf", gltf.as_bytes(), ExternalFiles::Embedded)
    };
    let padded = [&bin[..], &[0; 3]].concat();
    assert_eq!(load_data(&padded, 36).unwrap().stats.triangles_read, 1);
    let long = [&bin[..], &[0; 4]].concat();
    for (data, byte_length) in [(&long, 36), (&bin, 40)] {
        let problem = load_data(data, byte_length).unwrap_err().problem;
        let decoded = data.len();
        assert!(
            matches!(problem, SceneProblem::Buffer { problem: BufferProblem::WrongLength { decoded: d, .. }, .. } if d == decoded),
            "{problem}"
        );
    }
}

/// Issue 11, finding 3: a small `.glb` with 100,000 nodes instancing one
/// 10,000-triangle mesh aborted the process allocating 5.9 GB.
#[test]
fn finding3_an_instancing_bomb_is_refused_before_anything_is_gathered() {
    let bomb = instancing_bomb(100_000, 10_000);
    assert!(bomb.len() < 2 << 20, "{} bytes", bomb.len());
    let dir = TempDir::new("bomb");
    let path = dir.0.join("bomb.glb");
    std::fs::write(&path, &bomb).unwrap();
    let limits = LoadLimits {
        max_triangles: 20_000_000,
        ..LoadLimits::default()
    };
    for error in [Scene::load_with(&path, &limits), Scene::load(&path)].map(Result::unwrap_err) {
        assert!(
            matches!(
                error.problem,
                SceneProblem::TooManyTriangles {
                    triangles: 1_000_000_000,
                    ..
                }
            ),
            "{error}"
        );
    }
    // Gathering would take 72 GB; refusing takes a few MB.
    if let Some(peak) = peak_memory_bytes() {
        assert!(peak < 1 << 30, "peak memory {peak} bytes");
    }
}

/// Parsing a glTF document's JSON costs memory per value, so its values
/// count against the triangle limit before it is parsed.
#[test]
fn json_values_count_against_the_triangle_limit() {
    let nodes = vec!["{}"; 1000].join(",");
    let doc = Doc {
        nodes: Some(format!(r#""nodes":[{nodes}]"#)),
        ..Doc::default()
    };
    let dir = TempDir::new("json-values");
    let path = dir.0.join("nodes.glb");
    std::fs::write(&path, doc.glb()).unwrap();
    let limits = LoadLimits {
        max_triangles: 100,
        ..LoadLimits::default()
    };
    let problem = Scene::load_with(&path, &limits).unwrap_err().problem;
    assert!(
        matches!(problem, SceneProblem::JsonTooLarge { values, limit: 100 } if values >= 1000),
        "{problem}"
    );
}

/// Declared counts large enough to overflow a product saturate, and are refused.
#[test]
fn triangle_counts_that_overflow_are_refused() {
    let nodes = vec![r#"{"mesh":0}"#; 16].join(",");
    let gltf = Doc {
        nodes: Some(format!(r#""nodes":[{nodes}]"#)),
        ..Doc::default()
    }
    .prim(
        TRIANGLES,
        &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]],
        Some((U8, &[0, 1, 2])),
    )
    .gltf();
    // Index view and accessor claim 2^62 one-byte indices.
    let huge = 1u64 << 62;
    let gltf = gltf
        .replace(
            r#""byteLength":39"#,
            &format!(r#""byteLength":{}"#, huge + 40),
        )
        .replace(
            r#""byteOffset":36,"byteLength":3"#,
            &format!(r#""byteOffset":36,"byteLength":{huge}"#),
        )
        .replace(
            r#""count":3,"type":"SCALAR""#,
            &format!(r#""count":{huge},"type":"SCALAR""#),
        );
    let dir = TempDir::new("overflow");
    let error = load_limited(
        &dir,
        "overflow.gltf",
        gltf.as_bytes(),
        ExternalFiles::Embedded,
    )
    .unwrap_err();
    assert!(
        matches!(
            error.problem,
            SceneProblem::TooManyTriangles {
                triangles: u64::MAX,
                ..
            }
        ),
        "{error}"
    );
}

/// Scenes registered by path may read their own folder, and nothing else.
#[test]
fn same_folder_allows_a_sibling_bin_and_refuses_escapes() {
    let dir = TempDir::new("same-folder");
    let scene_dir = dir.0.join("scene");
    std::fs::create_dir(&scene_dir).unwrap();
    let (_, bin) = triangle().gltf_with_bin("");
    std::fs::write(scene_dir.join("sibling.bin"), &bin).unwrap();
    std::fs::write(dir.0.join("outside.bin"), &bin).unwrap();
    std::os::unix::fs::symlink(dir.0.join("outside.bin"), scene_dir.join("link.bin")).unwrap();
    std::os::unix::fs::symlink(&dir.0, scene_dir.join("up")).unwrap();
    let confined = |uri: &str| {
        let (json, _) = triangle().gltf_with_bin(uri);
        let path = scene_dir.join("t.gltf");
        std::fs::write(&path, json).unwrap();
        let limits = LoadLimits {
            external_files: ExternalFiles::SameFolder,
            ..LoadLimits::default()
        };
        Scene::load_with(&path, &limits)
    };
    assert_eq!(confined("sibling.bin").unwrap().stats.triangles_read, 1);
    assert_eq!(confined("./sibling.bin").unwrap().stats.triangles_read, 1);
    let outside = dir.0.join("outside.bin").display().to_string();
    for uri in ["../outside.bin", "link.bin", "up/outside.bin", &outside] {
        let problem = confined(uri).unwrap_err().problem;
        assert!(
            matches!(
                problem,
                SceneProblem::Buffer {
                    problem: BufferProblem::NotInFolder,
                    ..
                }
            ),
            "{uri}: {problem}"
        );
    }
    // The CLI reads the user's own files wherever they are.
    let (json, _) = triangle().gltf_with_bin("../outside.bin");
    std::fs::write(scene_dir.join("cli.gltf"), json).unwrap();
    assert_eq!(load(&scene_dir.join("cli.gltf")).stats.triangles_read, 1);
}

/// OBJ material libraries are never opened: loading tells nothing about
/// whether the paths they name exist.
#[test]
fn obj_material_libraries_are_never_read() {
    let dir = TempDir::new("mtllib");
    std::fs::write(dir.0.join("present.mtl"), "this is not a material library").unwrap();
    let stats: Vec<_> = ["/etc/passwd", "present.mtl", "missing.mtl", "/dev/zero"]
        .map(|library| {
            let obj = format!("mtllib {library}\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl x\nf 1 2 3\n");
            load_limited(&dir, "m.obj", obj.as_bytes(), ExternalFiles::Embedded)
                .unwrap()
                .stats
        })
        .into();
    assert!(
        stats
            .iter()
            .all(|s| s == &stats[0] && s.warnings.is_empty()),
        "{stats:?}"
    );
}

/// OBJ faces count against the triangle limit too.
#[test]
fn obj_triangles_are_limited() {
    let dir = TempDir::new("obj-limit");
    let path = dir.0.join("quads.obj");
    std::fs::write(
        &path,
        "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\nf 1 2 3 4\n",
    )
    .unwrap();
    let limits = LoadLimits {
        max_triangles: 3,
        ..LoadLimits::default()
    };
    let problem = Scene::load_with(&path, &limits).unwrap_err().problem;
    assert!(
        matches!(
            problem,
            SceneProblem::TooManyTriangles {
                triangles: 4,
                limit: 3
            }
        ),
        "{problem}"
    );
}

/// An upload whose buffer is `uri` is refused, naming the uri as written.
fn refused_naming_the_uri(uri: &str) {
    let dir = TempDir::new(&format!("named-{}", uri.len()));
    let glb = triangle().glb_with_buffer(&format!(r#"{{"byteLength":36,"uri":"{uri}"}}"#));
    let error = load_limited(&dir, "upload.glb", &glb, ExternalFiles::Embedded).unwrap_err();
    assert_eq!(
        error.public_message(),
        format!(r#"buffer 0: uri "{uri}" is not an embedded data: buffer"#)
    );
}

/// A scene in `scene/` of a fresh folder, whose buffer is one of the two
/// uris that `uris` gives, is refused under `Embedded` and `SameFolder` with
/// the same message but for the uri, though the first names an existing
/// file: `secret.bin` in the folder that `uris` is given, outside `scene/`.
fn refused_alike_whether_it_exists(name: &str, uris: impl FnOnce(&Path) -> [String; 2]) {
    let dir = TempDir::new(&format!("alike-{name}"));
    let scene_dir = dir.0.join("scene");
    std::fs::create_dir(&scene_dir).unwrap();
    let (_, bin) = triangle().gltf_with_bin("");
    std::fs::write(dir.0.join("secret.bin"), bin).unwrap();
    let uris = uris(&dir.0);
    for rule in [ExternalFiles::Embedded, ExternalFiles::SameFolder] {
        let messages = uris.clone().map(|uri| {
            let glb = triangle().glb_with_buffer(&format!(r#"{{"byteLength":36,"uri":"{uri}"}}"#));
            let path = scene_dir.join("upload.glb");
            std::fs::write(&path, glb).unwrap();
            let limits = LoadLimits {
                external_files: rule,
                ..LoadLimits::default()
            };
            let error = Scene::load_with(&path, &limits).unwrap_err();
            assert!(
                matches!(error.problem, SceneProblem::Buffer { .. }),
                "{error}"
            );
            let message = error.public_message();
            assert!(!message.contains("upload.glb"), "{message}");
            message.replace(&uri, "URI")
        });
        assert_eq!(messages[0], messages[1], "{rule:?}");
    }
}

/// One triangle, its 36-byte buffer in a data URI by default.
fn triangle() -> Doc {
    Doc::default().prim(TRIANGLES, &[[0., 0., 0.], [1., 0., 0.], [0., 1., 0.]], None)
}

/// Write `bytes` as `name` in `dir` and load it with `external_files` and default sizes.
fn load_limited(
    dir: &TempDir,
    name: &str,
    bytes: &[u8],
    external_files: ExternalFiles,
) -> Result<Scene, qvis::scene::SceneError> {
    let path = dir.0.join(name);
    std::fs::write(&path, bytes).unwrap();
    let limits = LoadLimits {
        external_files,
        ..LoadLimits::default()
    };
    Scene::load_with(&path, &limits)
}

/// The buffer problem that loading `bytes` as `name` under `external_files` is refused for.
fn refused_buffer(
    dir: &TempDir,
    name: &str,
    bytes: &[u8],
    external_files: ExternalFiles,
) -> BufferProblem {
    match load_limited(dir, name, bytes, external_files) {
        Err(qvis::scene::SceneError {
            problem: SceneProblem::Buffer { problem, .. },
            ..
        }) => problem,
        other => panic!("expected a refused buffer, got {other:?}"),
    }
}

/// The process's peak resident memory, where the system tells it.
fn peak_memory_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|line| line.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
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
