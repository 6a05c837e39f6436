//! DBC decode cost (a benchmark, not a test): every frame of a candump log
//! decoded in-process with [`Message::decode_into`] and a reused buffer, as
//! the node does, timed over the whole log (best of 5 passes), with every
//! heap allocation during the timed passes counted by a counting global
//! allocator. Prints one JSON line: frames, ns per frame, allocations per
//! frame, frames decoded and refused.
//!
//! Run: `cargo bench --bench codec -- DBC LOG` (`scripts/bench.sh` makes
//! the log from opendbc's `vw_mqb.dbc` and measures cantools on it too).

use std::alloc::{GlobalAlloc, Layout, System};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Instant;

use tcu_emu::dbc::candump::parse_line;
use tcu_emu::dbc::{Database, DecodeBuf, FrameId};

/// The system allocator, counting every allocation and reallocation.
struct Counting;

static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

#[allow(unsafe_code)] // a GlobalAlloc is unsafe by definition; this one only counts
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: the caller's contract is passed on to the system allocator.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let [dbc, log] = args.as_slice() else {
        eprintln!("usage: cargo bench --bench codec -- DBC LOG");
        std::process::exit(2);
    };
    let db = Database::load(Path::new(dbc)).unwrap_or_else(|e| panic!("{e}"));
    let text = std::fs::read_to_string(log).unwrap_or_else(|e| panic!("{log}: {e}"));
    let frames: Vec<(FrameId, Vec<u8>)> = text
        .lines()
        .filter_map(|l| parse_line(l).ok())
        .map(|f| (f.id, f.data))
        .collect();
    // The message of each frame, looked up once (the node keeps its slots).
    let messages: Vec<_> = frames.iter().map(|(id, _)| db.message_by_id(*id)).collect();
    let mut buf = DecodeBuf::default();
    let (mut decoded, mut refused, mut checksum) = (0u64, 0u64, 0.0f64);
    let mut pass = |count: bool| {
        for ((_, data), m) in frames.iter().zip(&messages) {
            let Some(m) = m else { continue };
            match m.decode_into(data, &mut buf) {
                Ok(()) => {
                    if count {
                        decoded += 1;
                    }
                    checksum += buf.values.first().map_or(0.0, |(_, v)| v.as_f64());
                }
                Err(_) if count => refused += 1,
                Err(_) => {}
            }
        }
    };
    pass(true);
    let mut best_s = f64::INFINITY;
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    for _ in 0..5 {
        let t0 = Instant::now();
        pass(false);
        best_s = best_s.min(t0.elapsed().as_secs_f64());
    }
    let allocations = ALLOCATIONS.load(Ordering::Relaxed) - before;
    let n = frames.len() as f64;
    println!(
        "{{\"frames\": {}, \"ns_per_frame\": {:.1}, \"allocations_per_frame\": {:.4}, \"decoded\": {decoded}, \"refused\": {refused}, \"checksum\": {checksum:.3}}}",
        frames.len(),
        best_s / n * 1e9,
        allocations as f64 / (5.0 * n),
    );
}
