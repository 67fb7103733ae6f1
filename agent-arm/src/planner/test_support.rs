//! Builders shared by the planner's unit tests.

use nalgebra::{Isometry3, Vector3};
use world_state::{
    pose_feature, table_pose, ArmId, ArmSpec, ComponentId, ComponentState, PlannerParams, Scenario,
    Workspace,
};

use super::{
    ComponentView, HandView, PeerSubGoal, Phase, Planner, TickInput, TickOutput, WorkMemory,
};

pub(crate) fn arm(id: u16, min: [f64; 3], max: [f64; 3]) -> ArmSpec {
    let ws = Workspace::boxed(Vector3::from(min), Vector3::from(max));
    ArmSpec {
        id: ArmId(id),
        name: format!("arm{id}"),
        home: table_pose(0.0, 0.0, 0.3, 0.0),
        workspace: ws,
        reachable: ws,
        mount: None,
    }
}

pub(crate) fn planner() -> Planner {
    Planner::new(
        &arm(0, [-1.0, -1.0, 0.0], [1.0, 1.0, 0.6]),
        PlannerParams::default(),
    )
}

pub(crate) fn view(
    id: u16,
    pose: Isometry3<f64>,
    goal: Isometry3<f64>,
    held_by: Option<ArmId>,
) -> ComponentView {
    ComponentView::new(&ComponentState {
        id: ComponentId(id),
        pose,
        goal,
        held_by,
    })
}

pub(crate) fn hand(x: f64, y: f64, z: f64) -> HandView {
    HandView {
        pose: table_pose(x, y, z, 0.0),
        gripper_closed: false,
    }
}

pub(crate) fn tick(
    p: &Planner,
    hand: &HandView,
    comps: &[ComponentView],
    peers: &[PeerSubGoal],
) -> TickOutput {
    p.tick(&TickInput {
        hand,
        components: comps,
        peers,
        published: None,
        memory: &WorkMemory::default(),
    })
}

/// A scenario of `parts` (`name, size, goal` lines of TOML) and one arm
/// over the whole table.
pub(crate) fn scenario(parts: &[(&str, [f64; 3], [f64; 4])]) -> Scenario {
    let mut text = String::from("[scenario]\nname = \"t\"\nsteps = 10\n");
    for (name, size, goal) in parts {
        text += &format!(
            "[[component]]\nname = \"{name}\"\nkind = \"beam\"\nsize = {size:?}\ngoal = {goal:?}\n"
        );
    }
    text += "[[arm]]\nname = \"a\"\nhome = [0.0, 0.0, 0.3, 0.0]\n[arm.workspace]\nmin = [-1.0, -1.0, 0.0]\nmax = [1.0, 1.0, 0.6]\n";
    Scenario::parse(&text, "<test>").expect("test scenario")
}

pub(crate) fn spec_view(s: &Scenario, id: u16, pose: Isometry3<f64>) -> ComponentView {
    view(id, pose, s.components[usize::from(id)].goal, None)
}

/// Tick `p` with the hand going wherever it is sent, the parts in
/// `comps` carried rigidly by it while it holds one, until the phase is
/// `until` (or 300 ticks); the last output, hand and parts.
pub(crate) fn drive(
    p: &Planner,
    mut h: HandView,
    mut comps: Vec<ComponentView>,
    until: Phase,
) -> (TickOutput, HandView, Vec<ComponentView>) {
    for _ in 0..300 {
        let out = tick(p, &h, &comps, &[]);
        if out.sub_goal.phase == until {
            return (out, h, comps);
        }
        let moved = out.command.target;
        for c in comps.iter_mut().filter(|c| c.held_by == Some(p.arm())) {
            *c = ComponentView {
                pose: moved * h.pose.inverse() * c.pose,
                ..*c
            };
            c.feature = pose_feature(&c.pose);
        }
        h.pose = moved;
    }
    panic!("never reached {until:?}");
}
