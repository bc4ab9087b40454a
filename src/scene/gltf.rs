//! glTF 2.0 (`.gltf` + buffers, `.glb`) geometry loading.
//!
//! Only geometry is read: the positions and indices of the triangle primitives
//! of the mesh instances reachable from the scene. Images are never opened and
//! only the buffers those accessors use are loaded, so a file whose textures
//! were not shipped still loads.
//!
//! The scene is the default scene, else the first one; a file without scenes
//! contributes every root node (a node that is no other node's child).
//!
//! The document is parsed without the crate's all-or-nothing validation,
//! which rejects unknown required extensions (Crytek Sponza requires a vendor
//! material extension). The crate's checks are still run, since its accessors
//! unwrap what they check, but only errors in the parts geometry reading goes
//! through are fatal; the others become warnings.
//!
//! Every check that keeps the crate from panicking on a malformed file is
//! made here before the crate is asked to read, and notes which crate
//! assumption it covers.
//!
//! Nothing is gathered before it is known to fit [`LoadLimits`]: the
//! triangles of every instance are counted from the accessors' declared
//! sizes (each checked to lie inside its bufferView), and only then are
//! buffers read, each no further than its `byteLength`, from where
//! [`LoadLimits::external_files`] allows.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use base64::Engine as _;
use base64::engine::{DecodePaddingMode, GeneralPurpose, GeneralPurposeConfig};
use glam::{DMat4, DQuat, DVec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::binary::Glb;
use gltf::buffer::{Source, View};
use gltf::json::validation::{Checked, Error as ValidationError, Validate};
use gltf::mesh::Mode;
use gltf::scene::Transform;
use gltf::{Accessor, Buffer, Document, Gltf, Mesh, Node, Primitive, Semantic};

use super::files::{BufferFiles, ReadBudget};
use super::{BufferProblem, LoadLimits, LoadStats, SceneProblem};

/// Top-level members that geometry reading goes through.
const GEOMETRY_MEMBERS: [&str; 7] = [
    "scene",
    "scenes",
    "nodes",
    "meshes",
    "accessors",
    "bufferViews",
    "buffers",
];

/// Validation errors quoted in a fatal error message; the rest are counted.
const QUOTED_ERRORS: usize = 5;

/// Characters of a buffer uri quoted in an error (a data URI holds the whole buffer).
const QUOTED_URI_CHARS: usize = 64;

/// Bytes a decoded data URI may hold past its buffer's byteLength: writers
/// pad buffers to 4 bytes, as the GLB binary chunk is.
const DATA_URI_PADDING: usize = 3;

/// Base64 as in data URIs; some writers drop the padding.
const BASE64: GeneralPurpose = GeneralPurpose::new(
    &base64::alphabet::STANDARD,
    GeneralPurposeConfig::new().with_decode_padding_mode(DecodePaddingMode::Indifferent),
);

/// Buffer contents by buffer index; `None` for buffers not needed or not available.
type Buffers<'a> = Vec<Option<Cow<'a, [u8]>>>;

/// A mesh placed in the world by a node.
type Instance<'a> = (Mesh<'a>, DMat4);

/// Read every triangle of every mesh instance reachable from the default
/// scene, in world space.
///
/// The triangles that the instances expand to are counted from the
/// document's declared accessor sizes before any buffer is read or any
/// triangle gathered, and refused beyond `limits.max_triangles`.
pub fn read(
    path: &Path,
    limits: &LoadLimits,
) -> Result<(Vec<[DVec3; 3]>, LoadStats), SceneProblem> {
    let mut budget = ReadBudget::new(limits);
    let bytes = budget.read_scene_file(path)?;
    let gltf = parse(&bytes, limits)?;
    let mut log = Log {
        path,
        stats: LoadStats::default(),
    };
    validate(gltf.document.as_json(), &mut log).map_err(SceneProblem::Gltf)?;
    let instances = instances(&gltf.document, &mut log);
    let plans = plan_meshes(&instances, &mut log);
    let triangles = instances
        .iter()
        .map(|(mesh, _)| plans[&mesh.index()].triangles)
        .fold(0, u64::saturating_add);
    limits.check_triangles(triangles)?;
    let files = BufferFiles::new(path, limits.external_files);
    let buffers = load_buffers(&gltf, &plans, &files, &mut budget, &mut log)?;
    let world = place(&instances, &plans, &buffers, &mut log);
    Ok((world, log.stats))
}

/// Statistics of one file, and its warnings, logged as they come.
struct Log<'p> {
    path: &'p Path,
    stats: LoadStats,
}

impl Log<'_> {
    fn warn(&mut self, message: String) {
        tracing::warn!("{}: {message}", self.path.display());
        self.stats.warnings.push(message);
    }
}

/// Parse JSON or GLB without validation, once the JSON is known to hold
/// no more values than `limits.max_triangles`: a parsed value can take
/// 250 bytes (a node or an accessor) for the 3 that `{},` takes in the file.
fn parse(bytes: &[u8], limits: &LoadLimits) -> Result<Gltf, SceneProblem> {
    let invalid = |message: String| SceneProblem::Gltf(message);
    let is_glb = bytes.starts_with(b"glTF");
    // The crate subtracts the 12-byte header from the GLB length unchecked.
    let glb_length = bytes.get(8..12).and_then(|b| <[u8; 4]>::try_from(b).ok());
    if is_glb && glb_length.is_some_and(|l| u32::from_le_bytes(l) < 12) {
        return Err(invalid(
            "GLB header gives a length shorter than the header".into(),
        ));
    }
    let glb = match is_glb {
        true => Some(Glb::from_slice(bytes).map_err(|e| invalid(e.to_string()))?),
        false => None,
    };
    let json = glb.as_ref().map_or(bytes, |glb| &glb.json);
    // Every value but the first of an array or object follows a comma.
    let values = json
        .iter()
        .filter(|&&byte| matches!(byte, b',' | b'{' | b'['))
        .count() as u64;
    if values > limits.max_triangles as u64 {
        return Err(SceneProblem::JsonTooLarge {
            values,
            limit: limits.max_triangles,
        });
    }
    Gltf::from_slice_without_validation(bytes).map_err(|e| invalid(e.to_string()))
}

/// Run the crate's validation. Errors that could make geometry reading
/// panic are fatal; those that cost at most some primitives, or name an
/// unsupported required extension, are warnings; those in parts that geometry
/// reading never touches (materials, textures, ...) make one warning in all.
fn validate(root: &gltf::json::Root, log: &mut Log) -> Result<(), String> {
    check_position_accessors(root)?;
    let mut reports = Vec::new();
    root.validate(root, gltf::json::Path::new, &mut |path, error| {
        reports.push((path().to_string(), error));
    });
    let (mut fatal, mut unused) = (Vec::new(), Vec::new());
    for (path, error) in reports {
        let text = format!("{path}: {error}");
        match bearing(&path, error) {
            Bearing::Fatal => fatal.push(text),
            Bearing::Tolerated => log.warn(format!("{text}; reading goes on")),
            Bearing::Unused => unused.push(text),
        }
    }
    if let Some(first) = unused.first() {
        let count = unused.len();
        log.warn(format!(
            "{count} problems in parts that geometry does not use, ignored (first: {first})"
        ));
    }
    if fatal.is_empty() {
        return Ok(());
    }
    let more = fatal.len().saturating_sub(QUOTED_ERRORS);
    let more = if more > 0 {
        format!(" and {more} more")
    } else {
        String::new()
    };
    fatal.truncate(QUOTED_ERRORS);
    Err(format!("invalid document: {}{more}", fatal.join("; ")))
}

/// The crate's primitive validation indexes the POSITION accessor unchecked.
fn check_position_accessors(root: &gltf::json::Root) -> Result<(), String> {
    let positions = Checked::Valid(gltf::json::mesh::Semantic::Positions);
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            if let Some(index) = primitive.attributes.get(&positions)
                && index.value() >= root.accessors.len()
            {
                return Err(format!(
                    "meshes[{m}].primitives[{p}]: POSITION accessor {index} does not exist"
                ));
            }
        }
    }
    Ok(())
}

/// How a validation error bears on geometry reading.
enum Bearing {
    /// The crate could panic reading geometry.
    Fatal,
    /// At most the primitives needing the data are skipped (an accessor
    /// without a bufferView, as compressed meshes have; a primitive without
    /// POSITION), or the data is never used (POSITION `min`/`max`); an
    /// unsupported required extension may change geometry, so it is told too.
    Tolerated,
    /// Outside the members that geometry reading goes through.
    Unused,
}

fn bearing(path: &str, error: ValidationError) -> Bearing {
    let member = path.split(['.', '[']).next().unwrap_or_default();
    let bounds = path.ends_with(".min") || path.ends_with(".max");
    if matches!(error, ValidationError::Unsupported) {
        Bearing::Tolerated
    } else if !GEOMETRY_MEMBERS.contains(&member) {
        Bearing::Unused
    } else if bounds || matches!(error, ValidationError::Missing) {
        Bearing::Tolerated
    } else {
        Bearing::Fatal
    }
}

/// Mesh instances of the scene with their world matrices, depth first in document order.
fn instances<'a>(doc: &'a Document, log: &mut Log) -> Vec<Instance<'a>> {
    let mut stack: Vec<(Node, DMat4)> = roots(doc)
        .into_iter()
        .rev()
        .map(|node| (node, DMat4::IDENTITY))
        .collect();
    // A node met twice means a cycle (or a child shared between parents,
    // which glTF forbids too); skipping it keeps the walk finite.
    let mut visited = vec![false; doc.nodes().len()];
    let mut found = Vec::new();
    while let Some((node, parent)) = stack.pop() {
        if std::mem::replace(&mut visited[node.index()], true) {
            log.warn(format!("node {} is reached twice; skipped", node.index()));
            continue;
        }
        let world = parent * local_matrix(&node);
        if let Some(mesh) = node.mesh() {
            found.push((mesh, world));
        }
        let children: Vec<Node> = node.children().collect();
        stack.extend(children.into_iter().rev().map(|child| (child, world)));
    }
    found
}

/// Root nodes of the default scene, else the first scene, else of the whole node forest.
fn roots(doc: &Document) -> Vec<Node<'_>> {
    if let Some(scene) = doc.default_scene().or_else(|| doc.scenes().next()) {
        return scene.nodes().collect();
    }
    let mut is_child = vec![false; doc.nodes().len()];
    for child in doc.nodes().flat_map(|node| node.children()) {
        is_child[child.index()] = true;
    }
    doc.nodes().filter(|node| !is_child[node.index()]).collect()
}

/// The node's local transform in f64. A decomposed transform is composed in
/// f64 (not through the crate's f32 matrix) with its rotation normalised, so
/// that a quaternion stored to f32 precision does not scale the mesh (a zero
/// quaternion gives NaN, and its triangles are dropped as non-finite).
fn local_matrix(node: &Node) -> DMat4 {
    let wide = |v: [f32; 3]| DVec3::from_array(v.map(f64::from));
    match node.transform() {
        Transform::Matrix { matrix } => {
            DMat4::from_cols_array_2d(&matrix.map(|c| c.map(f64::from)))
        }
        Transform::Decomposed {
            translation,
            rotation,
            scale,
        } => DMat4::from_scale_rotation_translation(
            wide(scale),
            DQuat::from_array(rotation.map(f64::from)).normalize(),
            wide(translation),
        ),
    }
}

fn is_triangles(mode: Mode) -> bool {
    matches!(
        mode,
        Mode::Triangles | Mode::TriangleStrip | Mode::TriangleFan
    )
}

/// The triangle primitives of one mesh that pass the checks made on the
/// document alone, and the triangles they declare.
#[derive(Default)]
struct MeshPlan<'a> {
    primitives: Vec<Primitive<'a>>,
    /// Triangles that `primitives` declare (saturating).
    triangles: u64,
    /// Point and line primitives skipped.
    skipped: usize,
}

/// Plans of the meshes that `instances` place, by mesh index: a mesh is
/// checked, and its problems told, once however often it is placed.
fn plan_meshes<'a>(instances: &[Instance<'a>], log: &mut Log) -> HashMap<usize, MeshPlan<'a>> {
    let mut plans = HashMap::new();
    for (mesh, _) in instances {
        plans
            .entry(mesh.index())
            .or_insert_with(|| plan_mesh(mesh, log));
    }
    plans
}

fn plan_mesh<'a>(mesh: &Mesh<'a>, log: &mut Log) -> MeshPlan<'a> {
    let mut plan = MeshPlan::default();
    for primitive in mesh.primitives() {
        if !is_triangles(primitive.mode()) {
            plan.skipped += 1;
            continue;
        }
        match declared_triangles(&primitive) {
            Ok(triangles) => {
                plan.triangles = plan.triangles.saturating_add(triangles);
                plan.primitives.push(primitive);
            }
            Err(why) => log.warn(format!(
                "mesh {} primitive {}: {why}; skipped",
                mesh.index(),
                primitive.index()
            )),
        }
    }
    plan
}

/// The triangles a primitive declares: its index count, or else its vertex
/// count, as a list, strip or fan. Its accessors are checked first, so the
/// count is one that its bufferViews can hold.
fn declared_triangles(primitive: &Primitive) -> Result<u64, String> {
    let positions = position_accessor(primitive)?;
    let corners = match index_accessor(primitive)? {
        Some(indices) => indices.count(),
        None => positions.count(),
    };
    let triangles = match primitive.mode() {
        Mode::Triangles => corners / 3,
        Mode::TriangleStrip | Mode::TriangleFan => corners.saturating_sub(2),
        Mode::Points | Mode::Lines | Mode::LineLoop | Mode::LineStrip => 0,
    };
    Ok(triangles as u64)
}

/// Load the buffers that the planned primitives read, and no others: the
/// rest may hold images or animations that were not shipped.
fn load_buffers<'a>(
    gltf: &'a Gltf,
    plans: &HashMap<usize, MeshPlan>,
    files: &BufferFiles,
    budget: &mut ReadBudget,
    log: &mut Log,
) -> Result<Buffers<'a>, SceneProblem> {
    let mut buffers: Buffers = vec![None; gltf.buffers().len()];
    for (index, buffer) in used_buffers(plans) {
        buffers[index] = match buffer.source() {
            Source::Bin => gltf
                .blob
                .as_deref()
                .filter(|_| index == 0)
                .map(Cow::Borrowed),
            Source::Uri(uri) => {
                let data = uri_data(uri, buffer.length(), files, budget).map_err(|problem| {
                    SceneProblem::Buffer {
                        index,
                        uri: shortened(uri),
                        problem,
                    }
                })?;
                Some(Cow::Owned(data))
            }
        };
        if buffers[index].is_none() {
            log.warn(format!(
                "buffer {index} has no uri and is not the GLB binary chunk; \
                 primitives reading it are skipped"
            ));
        }
    }
    Ok(buffers)
}

/// Buffers read by the accessors of the planned primitives, by index.
fn used_buffers<'a>(plans: &HashMap<usize, MeshPlan<'a>>) -> BTreeMap<usize, Buffer<'a>> {
    plans
        .values()
        .flat_map(|plan| &plan.primitives)
        .flat_map(|primitive| {
            primitive
                .get(&Semantic::Positions)
                .into_iter()
                .chain(primitive.indices())
        })
        .flat_map(|accessor| views(&accessor))
        .map(|view| (view.buffer().index(), view.buffer()))
        .collect()
}

/// The bufferViews an accessor reads: its own and those of its sparse part.
fn views<'a>(accessor: &Accessor<'a>) -> impl Iterator<Item = View<'a>> + use<'a> {
    let sparse = accessor
        .sparse()
        .map(|s| [s.indices().view(), s.values().view()]);
    accessor
        .view()
        .into_iter()
        .chain(sparse.into_iter().flatten())
}

/// A buffer's bytes from its uri: a data URI, or a file as `files` allows,
/// never read past `byte_length`.
fn uri_data(
    uri: &str,
    byte_length: usize,
    files: &BufferFiles,
    budget: &mut ReadBudget,
) -> Result<Vec<u8>, BufferProblem> {
    match uri.strip_prefix("data:") {
        Some(data_uri) => decode_data_uri(data_uri, byte_length),
        None => files.read(uri, byte_length as u64, budget),
    }
}

/// Decode what follows `data:` in a base64 data URI, which must hold the
/// buffer's `byte_length` bytes (and at most its padding more, dropped).
fn decode_data_uri(data_uri: &str, byte_length: usize) -> Result<Vec<u8>, BufferProblem> {
    let bad = |message: String| BufferProblem::BadDataUri(message);
    let (header, payload) = data_uri
        .split_once(',')
        .ok_or_else(|| bad("no comma".into()))?;
    if !header.ends_with(";base64") {
        return Err(bad(format!("`data:{header},...` is not base64")));
    }
    let mut decoded = BASE64
        .decode(payload)
        .map_err(|e| bad(format!("bad base64: {e}")))?;
    let padding = decoded.len().checked_sub(byte_length);
    if padding.is_none_or(|padding| padding > DATA_URI_PADDING) {
        return Err(BufferProblem::WrongLength {
            decoded: decoded.len(),
            byte_length,
        });
    }
    decoded.truncate(byte_length);
    Ok(decoded)
}

/// The first characters of a uri, for error messages.
fn shortened(uri: &str) -> String {
    match uri.char_indices().nth(QUOTED_URI_CHARS) {
        Some((end, _)) => format!("{}...", &uri[..end]),
        None => uri.to_owned(),
    }
}

/// World triangles of all instances; each mesh is read once however often it is placed.
fn place(
    instances: &[Instance],
    plans: &HashMap<usize, MeshPlan>,
    buffers: &Buffers,
    log: &mut Log,
) -> Vec<[DVec3; 3]> {
    let mut meshes: HashMap<usize, Vec<[DVec3; 3]>> = HashMap::new();
    let mut world = Vec::new();
    for (mesh, matrix) in instances {
        // Every placed mesh was planned.
        let plan = &plans[&mesh.index()];
        let triangles = meshes
            .entry(mesh.index())
            .or_insert_with(|| read_mesh(mesh.index(), plan, buffers, log));
        log.stats.skipped_point_line_primitives += plan.skipped;
        if !triangles.is_empty() {
            log.stats.mesh_instances += 1;
        }
        let placed = triangles
            .iter()
            .map(|tri| tri.map(|p| matrix.transform_point3(p)));
        world.extend(placed);
    }
    world
}

/// The triangles of a mesh's planned primitives, in mesh coordinates.
fn read_mesh(mesh: usize, plan: &MeshPlan, buffers: &Buffers, log: &mut Log) -> Vec<[DVec3; 3]> {
    let mut triangles = Vec::new();
    for primitive in &plan.primitives {
        let label = format!("mesh {mesh} primitive {}", primitive.index());
        match read_primitive(primitive, buffers) {
            Ok((read, out_of_range)) => {
                if out_of_range > 0 {
                    log.warn(format!(
                        "{label}: {out_of_range} triangles with out-of-range indices skipped"
                    ));
                }
                triangles.extend(read);
            }
            Err(why) => log.warn(format!("{label}: {why}; skipped")),
        }
    }
    triangles
}

/// The primitive's triangles in mesh coordinates, and how many were skipped
/// for an index past the last vertex.
fn read_primitive(
    primitive: &Primitive,
    buffers: &Buffers,
) -> Result<(Vec<[DVec3; 3]>, usize), String> {
    let positions = read_positions(primitive, buffers)?;
    let indices = match read_indices(primitive, buffers)? {
        Some(indices) => indices,
        None => (0..positions.len()).collect(),
    };
    let mut triangles = Vec::new();
    let mut out_of_range = 0;
    for [a, b, c] in corners(primitive.mode(), &indices) {
        match (positions.get(a), positions.get(b), positions.get(c)) {
            (Some(&a), Some(&b), Some(&c)) => triangles.push([a, b, c]),
            _ => out_of_range += 1,
        }
    }
    Ok((triangles, out_of_range))
}

/// Vertex triples of a triangle list, strip or fan. Strip triangles follow
/// the glTF order (odd ones swap their last two vertices), so all face alike.
fn corners(mode: Mode, indices: &[usize]) -> Vec<[usize; 3]> {
    match mode {
        Mode::Triangles => indices
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        Mode::TriangleStrip => indices
            .windows(3)
            .enumerate()
            .map(|(i, w)| {
                if i % 2 == 0 {
                    [w[0], w[1], w[2]]
                } else {
                    [w[0], w[2], w[1]]
                }
            })
            .collect(),
        Mode::TriangleFan => match indices.split_first() {
            Some((&first, rest)) => rest.windows(2).map(|w| [first, w[0], w[1]]).collect(),
            None => Vec::new(),
        },
        Mode::Points | Mode::Lines | Mode::LineLoop | Mode::LineStrip => Vec::new(),
    }
}

fn read_positions(primitive: &Primitive, buffers: &Buffers) -> Result<Vec<DVec3>, String> {
    let accessor = position_accessor(primitive)?;
    check_loaded(&accessor, buffers)?;
    let reader = primitive.reader(|buffer| buffers.get(buffer.index())?.as_deref());
    let positions = reader.read_positions().ok_or("POSITION data is missing")?;
    Ok(positions
        .map(|p| DVec3::from_array(p.map(f64::from)))
        .collect())
}

fn read_indices(primitive: &Primitive, buffers: &Buffers) -> Result<Option<Vec<usize>>, String> {
    let Some(accessor) = index_accessor(primitive)? else {
        return Ok(None);
    };
    check_loaded(&accessor, buffers)?;
    let reader = primitive.reader(|buffer| buffers.get(buffer.index())?.as_deref());
    let indices = reader.read_indices().ok_or("index data is missing")?;
    Ok(Some(indices.into_u32().map(|i| i as usize).collect()))
}

/// The POSITION accessor, if the crate can read it and its shape is sound.
fn position_accessor<'a>(primitive: &Primitive<'a>) -> Result<Accessor<'a>, String> {
    let accessor = primitive
        .get(&Semantic::Positions)
        .ok_or("no POSITION attribute")?;
    // The crate reads positions as f32 triples whatever the accessor holds.
    let kind = (accessor.data_type(), accessor.dimensions());
    if kind != (DataType::F32, Dimensions::Vec3) {
        return Err(format!(
            "POSITION is {:?} {:?}, not F32 Vec3 (quantized positions are not supported)",
            kind.0, kind.1
        ));
    }
    check_shape(&accessor)?;
    Ok(accessor)
}

/// The index accessor if there is one, if the crate can read it and its
/// shape is sound.
fn index_accessor<'a>(primitive: &Primitive<'a>) -> Result<Option<Accessor<'a>>, String> {
    let Some(accessor) = primitive.indices() else {
        return Ok(None);
    };
    // The crate reads indices as scalars of the component type, and has no
    // reader for other component types (it panics).
    let kind = (accessor.data_type(), accessor.dimensions());
    if !matches!(
        kind,
        (
            DataType::U8 | DataType::U16 | DataType::U32,
            Dimensions::Scalar
        )
    ) {
        return Err(format!(
            "indices are {:?} {:?}, not unsigned integer scalars",
            kind.0, kind.1
        ));
    }
    check_shape(&accessor)?;
    Ok(Some(accessor))
}

/// Check, on the document alone, what the crate's accessor iterator
/// assumes: at least one element (it computes `count - 1`), a stride no
/// shorter than an element (it asserts that), and elements that lie inside
/// their bufferView (it computes their end unchecked). Every element then
/// takes bytes of the file, so no count is larger than the file can back;
/// an accessor without a bufferView is refused for that reason too (the
/// crate would yield `count` zeros for a sparse one, and compressed
/// geometry has none).
fn check_shape(accessor: &Accessor) -> Result<(), String> {
    let (index, element) = (accessor.index(), accessor.size());
    if accessor.count() == 0 {
        return Err(format!("accessor {index} has no elements"));
    }
    let Some(view) = accessor.view() else {
        return Err(format!(
            "accessor {index} has no bufferView (compressed geometry such as \
             KHR_draco_mesh_compression, and sparse-only accessors, are not supported)"
        ));
    };
    check_fits(&view, accessor.offset(), element, accessor.count())?;
    if let Some(sparse) = accessor.sparse() {
        if sparse.count() == 0 {
            return Err(format!("accessor {index} has an empty sparse part"));
        }
        let (indices, values) = (sparse.indices(), sparse.values());
        let index_size = indices.index_type().size();
        check_fits(
            &indices.view(),
            indices.offset(),
            index_size,
            sparse.count(),
        )?;
        check_fits(&values.view(), values.offset(), element, sparse.count())?;
    }
    Ok(())
}

/// Check that `count` elements of `element` bytes from `offset`, a stride
/// apart, lie inside the view, and that the stride is no shorter than an element.
fn check_fits(view: &View, offset: usize, element: usize, count: usize) -> Result<(), String> {
    let stride = view.stride().unwrap_or(element);
    if stride < element {
        return Err(format!(
            "bufferView {} has byteStride {stride}, shorter than an element ({element} bytes)",
            view.index()
        ));
    }
    let end = count
        .checked_sub(1)
        .and_then(|last| last.checked_mul(stride))
        .and_then(|start| start.checked_add(offset))
        .and_then(|start| start.checked_add(element));
    if end.is_none_or(|end| end > view.length()) {
        return Err(format!(
            "{count} elements of {element} bytes from offset {offset} do not fit \
             bufferView {} ({} bytes)",
            view.index(),
            view.length()
        ));
    }
    Ok(())
}

/// Check that every view the accessor reads lies inside its loaded buffer
/// (the crate adds offset and length unchecked).
fn check_loaded(accessor: &Accessor, buffers: &Buffers) -> Result<(), String> {
    for view in views(accessor) {
        let buffer = view.buffer().index();
        let available = buffers
            .get(buffer)
            .and_then(Option::as_deref)
            .map_or(0, <[u8]>::len);
        let inside = view
            .offset()
            .checked_add(view.length())
            .is_some_and(|end| end <= available);
        if !inside {
            return Err(format!(
                "bufferView {} does not fit in buffer {buffer} ({available} bytes loaded)",
                view.index()
            ));
        }
    }
    Ok(())
}
