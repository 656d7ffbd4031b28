//! Peak heap memory of the lifted analysis grows linearly with the horizon: P (n m x n r)
//! is never formed. A counting global allocator measures it; this file holds one test so
//! that no other test allocates in the same process while it measures.
//!
//! `cargo test --release --test core_lifted_memory -- --nocapture` prints the figures.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use ilc_core::nalgebra::DMatrix;
use ilc_core::plants::{SingleLink, SingleLinkParams};
use ilc_core::{invert_reference, single_link_reference, LearningGain, LiftedSystem};

struct Counting;

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let ptr = unsafe { System.alloc(layout) };
        if !ptr.is_null() {
            let now = CURRENT.fetch_add(layout.size(), Ordering::SeqCst) + layout.size();
            PEAK.fetch_max(now, Ordering::SeqCst);
        }
        ptr
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        CURRENT.fetch_sub(layout.size(), Ordering::SeqCst);
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Peak bytes allocated by linearising along x_d and estimating ||M^j|| for j <= 3.
fn lifted_peak(horizon: usize) -> usize {
    let plant = SingleLink::new(SingleLinkParams::REPRODUCTION).unwrap();
    let (reference, x0) = single_link_reference(&plant, horizon, std::f64::consts::FRAC_PI_2).unwrap();
    let inv = invert_reference(&plant, &reference, &x0).unwrap();
    let gain = LearningGain::Constant(DMatrix::from_row_slice(1, 2, &[2.0, 2.0]));
    let base = CURRENT.load(Ordering::SeqCst);
    PEAK.store(base, Ordering::SeqCst);
    let sys = LiftedSystem::new(&plant, &inv.x, &inv.u, &gain).unwrap();
    let report = sys.analyze(3, 10, 0).unwrap();
    assert!(report.peak_norm.is_finite());
    drop(sys);
    PEAK.load(Ordering::SeqCst) - base
}

#[test]
fn lifted_analysis_memory_is_linear_in_the_horizon() {
    let small = lifted_peak(1_000);
    let large = lifted_peak(10_000);
    let ratio = large as f64 / small as f64;
    eprintln!("lifted analysis peak heap: n = 1000: {small} bytes; n = 10000: {large} bytes; ratio {ratio:.3}");
    // linear: ten times the horizon, about ten times the memory
    assert!((9.0..11.0).contains(&ratio), "ratio {ratio}");
    // a dense P would be (2n x n) doubles: 1.6e9 bytes at n = 10^4
    let dense = 2 * 10_000 * 10_000 * 8;
    assert!(large < dense / 100, "{large} bytes");
}
