//! A planner tick allocates nothing: counted with a global allocator, per
//! thread, so the test harness's own threads (printing, timing) do not count.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use agent_arm::fixture::{Fixture, Situation};
use agent_arm::{Phase, Planner, PlannerParams, TickInput, WorkMemory};

struct Counting;

thread_local! {
    // A const-initialised Cell: reading and bumping it never allocates.
    static ALLOCATIONS: Cell<usize> = const { Cell::new(0) };
}

fn count() {
    // `try_with`: during thread teardown the slot may be gone; not ours then.
    let _ = ALLOCATIONS.try_with(|n| n.set(n.get() + 1));
}

fn allocations() -> usize {
    ALLOCATIONS.with(Cell::get)
}

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

/// The phases a tick in each situation must produce: the allocation count is
/// only meaningful if the ticks took the path the situation names.
fn expected(situation: Situation) -> &'static [Phase] {
    match situation {
        Situation::Approach => &[Phase::Approach, Phase::Descend, Phase::Grasp],
        Situation::Carry | Situation::Handover => &[Phase::Carry],
        Situation::Release => &[Phase::Release],
    }
}

#[test]
fn a_tick_does_not_allocate_in_any_situation() {
    for situation in Situation::ALL {
        for n in [8u16, 32, 128] {
            let f = Fixture::with(n, situation);
            let planner = Planner::new(&f.arm, PlannerParams::default());
            let mut hand = f.hand;
            let before = allocations();
            let mut wrong = None;
            for _ in 0..200 {
                let out = planner.tick(&TickInput {
                    hand: &hand,
                    components: &f.components,
                    peers: &f.peers,
                    published: None,
                    memory: &WorkMemory::default(),
                });
                if !expected(situation).contains(&out.sub_goal.phase) && wrong.is_none() {
                    wrong = Some(out.sub_goal.phase);
                }
                // Approaching, close the loop: the hand goes where commanded
                // (toward the pre-grasp, then down). Holding, the same tick
                // again: a carried part reaches its goal and is released.
                if situation == Situation::Approach {
                    hand.pose = out.command.target;
                }
            }
            let after = allocations();
            let name = situation.name();
            assert_eq!(
                wrong, None,
                "{name}, {n} components: a tick left the situation"
            );
            assert_eq!(
                after - before,
                0,
                "{name}, {n} components: {} allocations",
                after - before
            );
        }
    }
}
