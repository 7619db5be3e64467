//! Shared by the property tests (`tests/prop_*.rs`): the case count, where failing
//! seeds are kept, "wild" float strategies, and an allocator that records the
//! largest request so a test can assert that no input makes the core ask for an
//! absurd buffer.
#![allow(dead_code)] // each test crate uses a different part

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicUsize, Ordering};

use proptest::prelude::*;
use proptest::test_runner::FileFailurePersistence;

/// The case count: `PROPTEST_CASES` when set (the long run), else `default`, small
/// enough that `cargo test` stays fast on two cores.
pub fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES")
        .ok()
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(default)
}

/// A config of `cases(default)` cases whose failing seeds go to
/// `rust/core/proptest-regressions/<file>` (cargo runs integration tests in the
/// package root; proptest's default, beside `src/lib.rs`, does not apply to
/// `tests/`), to be committed with the fix.
pub fn config(default: u32, file: &'static str) -> ProptestConfig {
    ProptestConfig {
        cases: cases(default),
        failure_persistence: Some(Box::new(FileFailurePersistence::Direct(file))),
        ..ProptestConfig::default()
    }
}

/// Deterministic values in `[lo, hi)` (splitmix64), so that a case's arrays come
/// from one seed rather than thousands of separately shrunk draws.
pub fn fill(seed: u64, len: usize, lo: f32, hi: f32) -> Vec<f32> {
    let mut state = seed;
    (0..len)
        .map(|_| {
            state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^= z >> 31;
            lo + (hi - lo) * ((z >> 40) as f32 / (1u64 << 24) as f32)
        })
        .collect()
}

/// Any f32 a caller might pass: mostly ordinary, with the edges over-represented
/// (zeros, NaN, infinities, the extremes, subnormals, arbitrary bit patterns).
pub fn wild_f32() -> impl Strategy<Value = f32> + Clone {
    prop_oneof![
        8 => -10.0f32..10.0,
        1 => Just(0.0f32),
        1 => Just(-0.0f32),
        1 => Just(f32::NAN),
        1 => Just(f32::INFINITY),
        1 => Just(f32::NEG_INFINITY),
        1 => Just(f32::MAX),
        1 => Just(-f32::MAX),
        1 => Just(f32::MIN_POSITIVE),
        1 => Just(1.0e-45f32),
        1 => prop_oneof![-1.0e30f32..1.0e30, -1.0e38f32..1.0e38],
        1 => any::<u32>().prop_map(f32::from_bits),
    ]
}

/// Like `wild_f32` but finite.
pub fn wild_finite_f32() -> impl Strategy<Value = f32> + Clone {
    wild_f32().prop_map(|v| if v.is_finite() { v } else { 0.5 })
}

/// Requests above this are "absurd" for the inputs these tests build (a few
/// thousand values at most): a size computed from an unchecked product.
pub const ABSURD_BYTES: usize = 256 << 20;
/// Beyond this the allocator refuses outright (the process then aborts with the
/// size, rather than the machine swapping or the OOM killer choosing a victim).
const REFUSE_BYTES: usize = 64 << 30;

static LARGEST: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Bytes requested on this thread so far (never decremented).
    static REQUESTED: Cell<usize> = const { Cell::new(0) };
}

/// The system allocator, recording the largest request of the process and the
/// bytes requested per thread.
pub struct Recording;

// SAFETY: forwards to `System`, only adding bookkeeping that does not allocate.
unsafe impl GlobalAlloc for Recording {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if note(layout.size(), layout.size()) {
            // SAFETY: the caller's contract, forwarded.
            unsafe { System.alloc(layout) }
        } else {
            std::ptr::null_mut()
        }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        if note(layout.size(), layout.size()) {
            // SAFETY: as above.
            unsafe { System.alloc_zeroed(layout) }
        } else {
            std::ptr::null_mut()
        }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if note(new_size, new_size.saturating_sub(layout.size())) {
            // SAFETY: as above.
            unsafe { System.realloc(ptr, layout, new_size) }
        } else {
            std::ptr::null_mut()
        }
    }
}

/// Records a request for a block of `size` bytes, `added` more than the caller held
/// before; false when it is to be refused.
fn note(size: usize, added: usize) -> bool {
    LARGEST.fetch_max(size, Ordering::Relaxed);
    // `try_with`: a request during thread teardown is not counted.
    let _ = REQUESTED.try_with(|r| r.set(r.get().saturating_add(added)));
    size <= REFUSE_BYTES
}

/// The largest single request of the process so far (every test thread).
pub fn largest_request() -> usize {
    LARGEST.load(Ordering::Relaxed)
}

/// Bytes requested on this thread while running `f`, and its result.
pub fn requested_by<R>(f: impl FnOnce() -> R) -> (usize, R) {
    let before = REQUESTED.with(Cell::get);
    let result = f();
    (REQUESTED.with(Cell::get) - before, result)
}

/// Fails the case when some request so far was absurd (see `ABSURD_BYTES`).
pub fn no_absurd_allocation() -> Result<(), TestCaseError> {
    let largest = largest_request();
    prop_assert!(
        largest <= ABSURD_BYTES,
        "an allocation of {largest} bytes was requested"
    );
    Ok(())
}
