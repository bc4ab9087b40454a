// Conservative slicing, one invocation per (triangle, column) pair of the
// triangle's padded column box. The method and the f32 certainty rule are
// described in `gpu.rs`; in short, each pair is clipped twice in f32, to the
// column prism grown by the triangle's margin d and to the prism shrunk by d,
// and the depth range of each polygon is padded the same way. When both give
// the same slices they are exactly the slices the f64 CPU slicer marks for the
// pair, and they are set here; otherwise the pair is recorded as uncertain and
// the CPU replays it in f64.

struct Params {
    // First triangle record of this dispatch in `tris` (and in `starts`).
    tri_base: u32,
    tri_count: u32,
    // (triangle, column) pairs of this dispatch.
    items: u32,
    // First u32 word of the frame's grid in `grid`.
    grid_base: u32,
    nu: u32,
    slices: u32,
    // u32 words per column (twice the u64 words of the CPU layout).
    column_words: u32,
    // Workgroups along x of this dispatch (pairs are numbered row by row).
    groups_x: u32,
}

struct Triangle {
    // xyz: a vertex relative to `cell.xyz`, in voxels; p0.w: the margin d.
    p0: vec4<f32>,
    p1: vec4<f32>,
    p2: vec4<f32>,
    // xyz: anchor = first column, first row and a base slice of the triangle's
    // column box; w: columns per row of the box.
    cell: vec4<i32>,
}

// A triangle clipped by four planes has at most 7 vertices; rounding can in
// principle add more to a nearly degenerate one, which is then flagged.
const MAX_POINTS: u32 = 8u;
const OVERFLOW: u32 = MAX_POINTS + 1u;

// One coordinate of a polygon's points (structure of arrays: no padding, and
// the clipped axis is chosen by passing its array, not by indexing a vector).
alias Coords = array<f32, MAX_POINTS>;

// The depth range of a polygon; `points` is 0 when empty, OVERFLOW when lost.
struct Depth {
    zmin: f32,
    zmax: f32,
    points: u32,
}

@group(0) @binding(0) var<uniform> params: Params;
@group(0) @binding(1) var<storage, read> tris: array<Triangle>;
// For each record: its first pair, counted from the start of its dispatch.
@group(0) @binding(2) var<storage, read> starts: array<u32>;
@group(0) @binding(3) var<storage, read_write> grid: array<atomic<u32>>;
// Uncertain pairs: (record index, column index j * nu + i).
@group(0) @binding(4) var<storage, read_write> uncertain: array<vec2<u32>>;
@group(0) @binding(5) var<storage, read_write> uncertain_count: atomic<u32>;

// Keep the closed half-space side * (c - plane) >= 0 of the n-point polygon
// (c, o, z), writing it to (c2, o2, z2) (Sutherland–Hodgman); points created
// on the plane get exactly c = plane. Returns the new count, or OVERFLOW.
fn clip(
    c: ptr<function, Coords>,
    o: ptr<function, Coords>,
    z: ptr<function, Coords>,
    n: u32,
    c2: ptr<function, Coords>,
    o2: ptr<function, Coords>,
    z2: ptr<function, Coords>,
    plane: f32,
    side: f32,
) -> u32 {
    if n == 0u || n == OVERFLOW {
        return n;
    }
    var m = 0u;
    var ac = (*c)[n - 1u];
    var ao = (*o)[n - 1u];
    var az = (*z)[n - 1u];
    var a_in = side * (ac - plane) >= 0.0;
    for (var k = 0u; k < n; k += 1u) {
        let bc = (*c)[k];
        let bo = (*o)[k];
        let bz = (*z)[k];
        let b_in = side * (bc - plane) >= 0.0;
        if a_in != b_in {
            if m == MAX_POINTS {
                return OVERFLOW;
            }
            let t = (plane - ac) / (bc - ac);
            (*c2)[m] = plane;
            (*o2)[m] = ao + (bo - ao) * t;
            (*z2)[m] = az + (bz - az) * t;
            m += 1u;
        }
        if b_in {
            if m == MAX_POINTS {
                return OVERFLOW;
            }
            (*c2)[m] = bc;
            (*o2)[m] = bo;
            (*z2)[m] = bz;
            m += 1u;
        }
        ac = bc;
        ao = bo;
        az = bz;
        a_in = b_in;
    }
    return m;
}

// The depth range of the triangle's part in the prism [lo.x, hi.x] × [lo.y, hi.y] × R.
fn depth(tri: ptr<function, Triangle>, lo: vec2<f32>, hi: vec2<f32>) -> Depth {
    var x = Coords((*tri).p0.x, (*tri).p1.x, (*tri).p2.x, 0.0, 0.0, 0.0, 0.0, 0.0);
    var y = Coords((*tri).p0.y, (*tri).p1.y, (*tri).p2.y, 0.0, 0.0, 0.0, 0.0, 0.0);
    var z = Coords((*tri).p0.z, (*tri).p1.z, (*tri).p2.z, 0.0, 0.0, 0.0, 0.0, 0.0);
    var x2: Coords;
    var y2: Coords;
    var z2: Coords;
    var n = clip(&y, &x, &z, 3u, &y2, &x2, &z2, lo.y, 1.0);
    n = clip(&y2, &x2, &z2, n, &y, &x, &z, hi.y, -1.0);
    n = clip(&x, &y, &z, n, &x2, &y2, &z2, lo.x, 1.0);
    n = clip(&x2, &y2, &z2, n, &x, &y, &z, hi.x, -1.0);
    var out = Depth(z[0], z[0], n);
    for (var k = 1u; k < min(n, MAX_POINTS); k += 1u) {
        out.zmin = min(out.zmin, z[k]);
        out.zmax = max(out.zmax, z[k]);
    }
    return out;
}

// Slices (lo, hi) of the grid touched by the depth range grown by `pad` at
// both ends (shrunk when negative), relative slice + z0; lo > hi when none.
fn slice_range(depth: Depth, pad: f32, z0: i32) -> vec2<i32> {
    if depth.points == 0u {
        return vec2<i32>(1, 0);
    }
    let d = i32(params.slices);
    let lo = clamp(i32(ceil(depth.zmin - pad)) - 1 + z0, 0, d);
    let hi = clamp(i32(floor(depth.zmax + pad)) + z0, -1, d - 1);
    if lo > hi {
        return vec2<i32>(1, 0);
    }
    return vec2<i32>(lo, hi);
}

// The record of this dispatch whose pairs contain `item`: the last one whose
// start is at most `item` (records with no pairs are skipped over).
fn find_triangle(item: u32) -> u32 {
    var lo = 0u;
    var hi = params.tri_count;
    while hi - lo > 1u {
        let mid = (lo + hi) / 2u;
        if starts[params.tri_base + mid] <= item {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    return lo;
}

// Set slices lo..=hi of the column whose first word is `base`.
fn set_bits(base: u32, lo: u32, hi: u32) {
    for (var w = lo / 32u; w <= hi / 32u; w += 1u) {
        let first = max(lo, w * 32u) - w * 32u;
        let last = min(hi, w * 32u + 31u) - w * 32u;
        let mask = (0xffffffffu << first) & (0xffffffffu >> (31u - last));
        atomicOr(&grid[base + w], mask);
    }
}

fn record_uncertain(record: u32, column: u32) {
    let n = atomicAdd(&uncertain_count, 1u);
    if n < arrayLength(&uncertain) {
        uncertain[n] = vec2<u32>(record, column);
    }
}

@compute @workgroup_size(64)
fn main(@builtin(workgroup_id) group: vec3<u32>, @builtin(local_invocation_index) lane: u32) {
    let item = (group.y * params.groups_x + group.x) * 64u + lane;
    if item >= params.items {
        return;
    }
    let t = find_triangle(item);
    let record = params.tri_base + t;
    var tri = tris[record];
    let k = item - starts[record];
    let width = u32(tri.cell.w);
    let ci = k % width;
    let cj = k / width;
    let column = (u32(tri.cell.y) + cj) * params.nu + u32(tri.cell.x) + ci;
    let lo = vec2<f32>(f32(ci), f32(cj));
    let d = tri.p0.w;
    let outer_depth = depth(&tri, lo - d, lo + 1.0 + d);
    if outer_depth.points == OVERFLOW {
        record_uncertain(record, column);
        return;
    }
    let outer = slice_range(outer_depth, d, tri.cell.z);
    if outer.x > outer.y {
        return;
    }
    let inner_depth = depth(&tri, lo + d, lo + 1.0 - d);
    let inner = slice_range(inner_depth, -d, tri.cell.z);
    if inner_depth.points == OVERFLOW || any(inner != outer) {
        record_uncertain(record, column);
        return;
    }
    set_bits(params.grid_base + column * params.column_words, u32(outer.x), u32(outer.y));
}
