//! Whole simulated assemblies: the behaviours the paper reports, checked on
//! the shipped scenarios with fixed seeds (runs are deterministic).

use deploy::report::holders;
use deploy::{run_episode, Episode, RunOptions};
use tests::scenario;
use world_state::{
    goal_loss, pose_feature, table_pose, yaw_of, ComponentId, Disturbance, Scenario,
};

fn run(s: &Scenario, seed: u64) -> Episode {
    run_episode(s, seed, RunOptions::default()).expect("run starts")
}

fn component_loss(s: &Scenario, e: &Episode, row: usize, c: usize) -> f64 {
    goal_loss(
        &pose_feature(&e.records[row].poses[c]),
        &s.components[c].goal_feature(),
    )
}

#[test]
fn square_assembles_on_every_seed_of_a_sample() {
    // Assembled (every part within ε_g of its goal, none held), not only the
    // paper's normalised-loss criterion, which passes a run with one part
    // still far from its goal.
    let s = scenario("square");
    let failed: Vec<u64> = (0..24)
        .filter(|&seed| {
            let e = run(&s, seed);
            !(e.assembled && e.converged())
        })
        .collect();
    assert!(failed.is_empty(), "seeds that did not assemble: {failed:?}");
}

/// The staircase of the paper's loss curve (Fig. 4), component by
/// component: the total goal loss `Σ_n g_n` (equation `eq:goal`) falls in
/// steps, each step a part carried to its goal. Checked on each of a sample
/// of seeds of the square, from every row of the episode:
///
/// - a part's goal loss reaches `ε_g` (placed) only in a row where it is
///   carried: never pushed into its goal;
/// - a hand lets go of a part at its goal only at or below the release
///   threshold (selection's hysteresis, docs/method.md);
/// - after its last release every part stays placed to the end of the run
///   (a part knocked off its goal by another's carry is carried back);
/// - the episode's `placed` count is the number of parts within `ε_g`, row
///   by row, so the steps of the curve line up with placements;
/// - the run ends assembled with `Σ_n g_n ≤ N ε_g`, after at least one
///   carry per part.
///
/// Parts do move without being carried (a carried beam shoves a resting
/// one: seed 1 knocks three placed parts off by ~1e-3), so "the loss moves
/// only while something is carried" is not what is checked here: it holds
/// by construction of the simulator.
#[test]
fn the_loss_falls_in_steps_each_part_reaching_its_goal_only_while_carried() {
    let s = scenario("square");
    let n = s.components.len();
    let eps_g = s.planner.goal_threshold;
    let release = s.planner.release_threshold;
    for seed in 0..8 {
        let e = run(&s, seed);
        assert!(e.assembled, "seed {seed}: final loss {}", e.final_loss());
        for (c, spec) in s.components.iter().enumerate() {
            let g = |row: usize| component_loss(&s, &e, row, c);
            let mut carries = 0;
            let mut last_release = None;
            for row in 1..e.records.len() {
                let (a, b) = (&e.records[row - 1], &e.records[row]);
                let carried = a.held_by[c].is_some() || b.held_by[c].is_some();
                if g(row - 1) > eps_g && g(row) <= eps_g {
                    assert!(
                        carried,
                        "seed {seed}: {} reached its goal at step {} uncarried",
                        spec.name, b.step
                    );
                }
                if a.held_by[c].is_none() && b.held_by[c].is_some() {
                    carries += 1;
                }
                if a.held_by[c].is_some() && b.held_by[c].is_none() {
                    last_release = Some(row);
                    // Relative slack: the loss is recomputed from the poses.
                    assert!(
                        g(row) > eps_g || g(row) <= release * (1.0 + 1e-9),
                        "seed {seed}: {} let go of at its goal with g = {:e} > {release:e}",
                        spec.name,
                        g(row)
                    );
                }
            }
            assert!(carries >= 1, "seed {seed}: {} never carried", spec.name);
            let released = last_release
                .unwrap_or_else(|| panic!("seed {seed}: {} never let go of", spec.name));
            if let Some(row) = (released..e.records.len()).find(|&row| g(row) > eps_g) {
                panic!(
                    "seed {seed}: {} off its goal at step {} after its last release (g = {:e})",
                    spec.name,
                    e.records[row].step,
                    g(row)
                );
            }
        }
        for (row, r) in e.records.iter().enumerate() {
            let within = (0..n)
                .filter(|&c| component_loss(&s, &e, row, c) <= eps_g)
                .count();
            assert_eq!(r.placed, within, "seed {seed} step {}", r.step);
        }
        let last = e.records.last().expect("rows");
        #[allow(clippy::cast_precision_loss)]
        let floor = n as f64 * eps_g;
        assert!(
            last.total_loss <= floor,
            "seed {seed}: Σ g ends at {:e} > N ε_g = {floor:e}",
            last.total_loss
        );
        assert!(e.converged(), "seed {seed}");
    }
}

#[test]
fn same_seed_gives_a_bit_identical_run() {
    let s = scenario("square");
    let (a, b) = (run(&s, 5), run(&s, 5));
    assert_eq!(a.records, b.records);
    assert_ne!(run(&s, 6).records, a.records);
}

#[test]
fn two_arms_never_hold_the_same_component_and_parts_never_interpenetrate() {
    for name in ["square", "two-arrows", "handover"] {
        let s = scenario(name);
        for seed in 0..6 {
            let e = run(&s, seed);
            // The simulator grants a grasp on a part another hand holds
            // (sim's `closing_on_a_part_another_hand_holds_is_granted...`),
            // so only the planner's conflict rule keeps this at zero.
            assert_eq!(e.contested_grasps, 0, "{name} seed {seed}");
            for row in &e.records {
                let held: Vec<ComponentId> = row.arms.iter().filter_map(|a| a.holding).collect();
                let mut unique = held.clone();
                unique.sort();
                unique.dedup();
                assert_eq!(
                    held.len(),
                    unique.len(),
                    "{name} seed {seed} step {}: {held:?}",
                    row.step
                );
                for (arm_index, arm) in row.arms.iter().enumerate() {
                    if let Some(c) = arm.holding {
                        assert_eq!(
                            row.held_by[usize::from(c.0)].map(|a| usize::from(a.0)),
                            Some(arm_index)
                        );
                    }
                }
                assert!(
                    row.max_penetration <= s.sim.contact_slop + 1e-9,
                    "{name} seed {seed} step {}: penetration {}",
                    row.step,
                    row.max_penetration
                );
            }
        }
    }
}

#[test]
fn handover_scenario_completes_with_both_arms_having_held_each_part() {
    let s = scenario("handover");
    let e = run(&s, 0);
    assert!(e.assembled, "final loss {}", e.final_loss());
    for (c, arms) in holders(&e).iter().enumerate() {
        assert_eq!(
            arms.len(),
            2,
            "{} was held by {arms:?}",
            s.components[c].name
        );
    }
    // Nothing in the start or goal of the beam is reachable by both arms.
    let beam = &s.components[0];
    let start = beam.start.expect("fixed start").translation.vector;
    let goal = beam.goal.translation.vector;
    assert!(
        s.arms[0].workspace.contains(&start, 0.0) && !s.arms[1].workspace.contains(&start, 0.0)
    );
    assert!(!s.arms[0].workspace.contains(&goal, 0.0) && s.arms[1].workspace.contains(&goal, 0.0));
}

#[test]
fn a_placed_component_knocked_away_mid_run_is_placed_again() {
    let mut s = scenario("square");
    let seed = 1;
    let undisturbed = run(&s, seed);
    let eps_g = s.planner.goal_threshold;
    // The first component that is placed and let go.
    let (row, c) = (1..undisturbed.records.len())
        .find_map(|r| {
            (0..s.components.len()).find_map(|c| {
                let free = undisturbed.records[r].held_by[c].is_none();
                (free && component_loss(&s, &undisturbed, r, c) <= eps_g).then_some((r, c))
            })
        })
        .expect("something is placed");
    let placed_at = undisturbed.records[row].poses[c];
    let p = placed_at.translation.vector;
    let knock_step = undisturbed.records[row].step + 3;
    s.disturbances.push(Disturbance {
        step: knock_step,
        component: ComponentId(u16::try_from(c).expect("small")),
        pose: table_pose(p.x + 0.35, p.y - 0.25, p.z, yaw_of(&placed_at) + 0.8),
    });
    let e = run(&s, seed);
    let knocked = e
        .records
        .iter()
        .position(|r| r.step == knock_step + 1)
        .expect("run reached the disturbance");
    assert!(
        component_loss(&s, &e, knocked, c) > 0.05,
        "the disturbance moved it"
    );
    assert!(
        e.assembled,
        "rebuilt after the disturbance: final loss {}",
        e.final_loss()
    );
    let regrasped = e.records[knocked..].iter().any(|r| r.held_by[c].is_some());
    assert!(regrasped, "an arm picked the knocked component up again");
}

#[test]
fn two_arrows_assembles_on_a_sample_of_seeds() {
    // Every one of them: it used to accept 9 of 10, and all 10 assemble.
    let s = scenario("two-arrows");
    let failed: Vec<u64> = (0..10).filter(|&seed| !run(&s, seed).assembled).collect();
    assert!(failed.is_empty(), "seeds that did not assemble: {failed:?}");
}

#[test]
fn nothing_is_specific_to_two_arms_three_arms_share_a_row_of_parts() {
    // Three hands side by side along x, overlapping sets; six parts.
    let mut toml = String::from("[scenario]\nname = \"three\"\nsteps = 800\n[randomise]\noffset_x = 0.4\noffset_y = 0.4\nyaw_deg = 180.0\n");
    for i in 0..6 {
        let x = -1.0 + 0.4 * f64::from(i);
        toml.push_str(&format!(
            "[[component]]\nname = \"b{i}\"\nkind = \"beam\"\nsize = [0.3, 0.042, 0.042]\ngoal = [{x}, 0.0, 0.021, 90.0]\n"
        ));
    }
    for (name, lo, hi) in [("a", -1.6, -0.3), ("b", -0.6, 0.6), ("c", 0.3, 1.6)] {
        let home = (lo + hi) / 2.0;
        toml.push_str(&format!(
            "[[arm]]\nname = \"{name}\"\nhome = [{home}, 0.6, 0.3, 0.0]\n[arm.workspace]\nmin = [{lo}, -1.0, 0.0]\nmax = [{hi}, 1.0, 0.6]\n"
        ));
    }
    let s = Scenario::parse(&toml, "<three arms>").expect("valid");
    for seed in 0..4 {
        let e = run(&s, seed);
        assert!(e.assembled, "seed {seed}: final loss {}", e.final_loss());
        let arms_used: std::collections::BTreeSet<usize> = holders(&e)
            .iter()
            .flatten()
            .map(|a| usize::from(a.0))
            .collect();
        assert_eq!(arms_used.len(), 3, "seed {seed}: every arm worked");
    }
}

#[test]
fn the_livelocks_and_stranded_parts_of_issue_11_are_gone() {
    // Seeds that did not assemble before the planner's issue-#11 rules
    // (docs/method.md, "parts that are in each other's way"): two-arrows
    // seed 11 (a beam lowered onto another shoved it out of reach), rot90
    // seeds 9 and 18 (a beam wedged between two placed ones, both hands
    // re-placing the neighbours forever), three hands seed 254 (31
    // placements for 8 parts), crowded decks seed 8 (planks slid through
    // their neighbours), two-arrows seeds 165 and 652 (a front beam shoved
    // just past the set edge at x = 0.2, its centre out of reach: now
    // grasped along its length). Each must assemble with at most 3
    // placements per part.
    for (name, seed) in [
        ("two-arrows", 11),
        ("two-arrows", 165),
        ("two-arrows", 652),
        ("variants/square-rot90", 9),
        ("variants/square-rot90", 18),
        ("variants/square-three-hands", 254),
        ("variants/crowded-decks", 8),
    ] {
        let s = scenario(name);
        let e = run(&s, seed);
        let placements: usize = deploy::report::arm_summaries(&s, &e)
            .iter()
            .map(|a| a.placed)
            .sum();
        assert!(e.assembled, "{name} seed {seed} did not assemble");
        assert!(
            placements <= 3 * s.components.len(),
            "{name} seed {seed}: {placements} placements for {} parts",
            s.components.len()
        );
    }
}

#[test]
fn with_gravity_the_four_squares_livelocks_are_gone() {
    // Four-squares with `sim.gravity`. Seed 555: a pin lying beside the end
    // of the beam its goal rests on was carried diagonally up through that
    // end, shoving the beam off its goal; let go at its goal height, it fell
    // back, and the hand placed 75 times (now a carried part rises in place
    // to its place's height first). Seed 975: a beam lying on another that
    // lies on its goal, each waiting for the other; the fallback always took
    // the top one, pressed it onto the other and let go, 273 times (now the
    // fallback takes the part let go of fewest times first). Each must
    // assemble with at most 3 releases (placements and handovers) per part.
    let s = scenario("variants/four-squares")
        .with_table_physics(true, false)
        .expect("its goals rest on the table and on each other");
    for seed in [555, 975] {
        let e = run(&s, seed);
        let releases: usize = deploy::report::arm_summaries(&s, &e)
            .iter()
            .map(|a| a.placed + a.handed_over)
            .sum();
        assert!(
            e.assembled,
            "seed {seed} did not assemble: final loss {}",
            e.final_loss()
        );
        assert!(
            releases <= 3 * s.components.len(),
            "seed {seed}: {releases} releases for {} parts",
            s.components.len()
        );
    }
}
