//! The binary segment body is decoded without an allocation per record:
//! the server's path (`SegmentsRequest::decode`, then `to_local`) makes a
//! few allocations per batch whatever its size.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use glam::DVec3;
use qvis::client::SegmentOptions;
use qvis::query::Segment;
use qvis::scene::Bounds;
use qvis::server::SegmentsRequest;
use qvis::wire::encode_segments;

/// The system allocator, counting allocations.
struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is forwarded unchanged to `System`, which upholds the contract.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded with the caller's layout.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` came from `System.alloc` with this layout.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: forwarded unchanged; `ptr` came from `System` with `layout`.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_binary_batch_decodes_in_a_few_allocations() {
    let n = 100_000;
    let segments: Vec<Segment> = (0..n)
        .map(|k| {
            let x = k as f32 * 1e-3;
            Segment::new([x, 0.0, 0.0].into(), [x, 1.0, 2.0].into())
        })
        .collect();
    let body = encode_segments(&segments);
    let bounds = Bounds {
        min: DVec3::splat(-1.0),
        max: DVec3::splat(200.0),
    };
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let request = SegmentsRequest::decode(&body, SegmentOptions::default()).unwrap();
    let local = request.to_local(DVec3::ZERO, &bounds).unwrap();
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    assert_eq!(local.len(), n);
    // The record vector, then the local one growing by doubling (its
    // iterator's length is not known through the error check): ~log₂ n.
    assert!(
        allocations <= 40,
        "{allocations} allocations for {n} records"
    );
}
