//! A planner tick allocates nothing: counted with a global allocator, per
//! thread, so the test harness's own threads (printing, timing) do not count.
//! The planner is the one the agents run ([`Planner::for_scenario`]), in a
//! closed loop through every phase.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

use agent_arm::fixture::{Fixture, Situation};
use agent_arm::{Gripper, PeerSubGoal, Phase, Planner, TickInput};
use world_state::pose_feature;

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

/// The phases the first tick in each situation must produce: the allocation
/// count is only meaningful if the ticks took the paths the situation names.
fn first(situation: Situation) -> &'static [Phase] {
    match situation {
        Situation::Approach => &[Phase::Approach, Phase::Descend],
        Situation::Carry | Situation::Handover => &[Phase::Carry],
        Situation::Release => &[Phase::Release],
    }
}

/// Ticks of each closed loop: enough for several parts to be approached,
/// grasped, carried and let go of.
const TICKS: usize = 400;

/// The scenario-aware planner of the benchmarks ([`Planner::for_scenario`]:
/// goal supports, occupied goals, grasps along beams), in a closed loop that
/// starts from each situation with the arm's own commitment and memory: the
/// hand goes where it is sent, the gripper closes on the part when the tick
/// says grasp, the part follows the hand while held and stays where it is
/// let go of; the tick publishes, and remembers, as the agents do. Only the
/// ticks are counted (the memory grows when it first counts a part).
#[test]
fn a_tick_does_not_allocate_through_approach_grasp_carry_and_release() {
    for situation in Situation::ALL {
        for n in [8u16, 32, 128] {
            let f = Fixture::with(n, situation);
            let name = situation.name();
            let planner = Planner::for_scenario(&f.arm, &f.scenario);
            let stall_ticks = planner.params().stall_ticks;
            let (mut hand, mut parts) = (f.hand, f.components.clone());
            let (mut published, mut memory) = (f.published, f.memory.clone());
            let mut seen = Vec::with_capacity(TICKS);
            let mut allocated = 0;
            for _ in 0..TICKS {
                let before = allocations();
                let out = planner.tick(&TickInput {
                    hand: &hand,
                    components: &parts,
                    peers: &f.peers,
                    published: published.as_ref(),
                    memory: &memory,
                });
                allocated += allocations() - before;
                let sub = out.sub_goal;
                seen.push(sub.phase);
                memory.record(&hand, &sub, stall_ticks);
                published = Some(PeerSubGoal {
                    arm: f.arm.id,
                    component: sub.component,
                    energy: sub.energy,
                    holding: sub.holding,
                });
                // The world: the held part moves rigidly with the hand.
                let to = out.command.target;
                for c in parts.iter_mut().filter(|c| c.held_by == Some(f.arm.id)) {
                    c.pose = to * hand.pose.inverse() * c.pose;
                    c.feature = pose_feature(&c.pose);
                }
                hand.pose = to;
                match (out.command.gripper, sub.phase, sub.component) {
                    (Gripper::Closed, Phase::Grasp, Some(id)) => {
                        hand.gripper_closed = true;
                        if let Some(c) = parts.iter_mut().find(|c| c.id == id) {
                            c.held_by = Some(f.arm.id);
                        }
                    }
                    (Gripper::Open, _, _) => {
                        hand.gripper_closed = false;
                        for c in parts.iter_mut().filter(|c| c.held_by == Some(f.arm.id)) {
                            c.held_by = None;
                        }
                    }
                    _ => {}
                }
            }
            assert!(
                first(situation).contains(&seen[0]),
                "{name}, {n} components: the first tick was {:?}",
                seen[0]
            );
            for phase in [
                Phase::Approach,
                Phase::Descend,
                Phase::Grasp,
                Phase::Carry,
                Phase::Release,
            ] {
                assert!(
                    seen.contains(&phase),
                    "{name}, {n} components: never {phase:?} in {TICKS} ticks"
                );
            }
            let grasps = seen.iter().filter(|p| **p == Phase::Grasp).count();
            assert!(grasps >= 2, "{name}, {n} components: {grasps} grasp ticks");
            assert_eq!(
                allocated, 0,
                "{name}, {n} components: {allocated} allocations in {TICKS} ticks"
            );
        }
    }
}
