//! The perceived surface allocates nothing per frame once its buffers exist (issue 12: "no
//! allocation per frame after the first"). Its own test binary: the counting allocator below
//! is global to the binary and counts only the calling thread.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use dataflow_api::geometry::GridFrame;
use dataflow_api::messages::sensor::DepthView;
use dataflow_perception::backproject::{Backprojector, SurfaceSettings};
use dataflow_perception::bench::benchmark_scene;

struct Counting;

thread_local! {
    static ALLOCATIONS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: forwards to the system allocator; the counter is a thread-local `Cell` (no
// allocation, no lock).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.with(|a| a.set(a.get() + 1));
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn allocations() -> u64 {
    ALLOCATIONS.with(|a| a.get())
}

#[test]
fn the_surface_allocates_only_on_the_first_frame() {
    let (scene, depth) = benchmark_scene(320, 180);
    let bytes: Vec<u8> = depth.iter().flat_map(|d| d.to_le_bytes()).collect();
    let view = DepthView::metres(320, 180, &bytes);
    let grid = GridFrame { width: 200, height: 200, resolution: 0.05, origin_x: -5.0, origin_y: -5.0 };
    let settings = SurfaceSettings::default();
    let mut bp = Backprojector::new();

    let before = allocations();
    let first = bp.surface(&view, &scene.camera, &grid, &settings).unwrap().point_count;
    let first_frame = allocations() - before;
    assert!(first_frame > 0, "the first frame sizes the buffers (so the counter counts)");
    assert!(first > 10_000);

    let before = allocations();
    for _ in 0..5 {
        let s = bp.surface(&view, &scene.camera, &grid, &settings).unwrap();
        assert_eq!(s.point_count, first);
    }
    assert_eq!(allocations() - before, 0, "steady-state frames allocate");
}
