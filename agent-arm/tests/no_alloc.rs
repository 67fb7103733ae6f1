//! A planner tick allocates nothing: counted with a global allocator.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use agent_arm::fixture::Fixture;
use agent_arm::{Planner, PlannerParams, TickInput};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::SeqCst);
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn a_tick_does_not_allocate() {
    for n in [8u16, 32, 128] {
        let f = Fixture::new(n);
        let planner = Planner::new(&f.arm, PlannerParams::default());
        let mut hand = f.hand;
        let before = ALLOCATIONS.load(Ordering::SeqCst);
        let mut phases = 0usize;
        for _ in 0..200 {
            let out = planner.tick(&TickInput {
                hand: &hand,
                components: &f.components,
                peers: &f.peers,
                published: None,
            });
            hand.pose = out.command.target;
            phases += out.sub_goal.phase as usize;
        }
        let after = ALLOCATIONS.load(Ordering::SeqCst);
        assert_eq!(
            after - before,
            0,
            "{n} components: {} allocations",
            after - before
        );
        assert!(phases > 0, "the ticks did real work");
    }
}
