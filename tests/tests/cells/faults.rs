//! Faults injected from outside: arms killed while carrying, stopped and
//! restarted; world-state, tag-filter and a ROS 2 driver killed; garbage on
//! every key; the e-stop.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use bus::Keys;

use crate::harness::{
    bgbg, client, died, kill_left_while_carrying, kill_while_carrying, monitor_until_done,
    one_cell_at_a_time, placed, runtime, send_signal, status, until_holding, wait_for,
    wait_for_sync, Cell, ClaimMonitor,
};

/// A process's command line, from `/proc`.
fn cmdline(pid: u32) -> Vec<String> {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .expect("cmdline")
        .split(|b| *b == 0)
        .filter(|a| !a.is_empty())
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect()
}

#[test]
fn a_ros2_driver_killed_mid_run_leaves_its_workspace_and_its_arm_rejoins_when_it_is_back() {
    if tests::python_with(&["zenoh", "rosbags"]).is_none() {
        return;
    }
    let _serial = one_cell_at_a_time();
    // The run a new user tried: the left driver SIGKILLed 6 s into seed 31.
    let cell = Cell::start("torso", 31, &["--arm-backend", "ros2"]);
    let rt = runtime();
    let s = rt.block_on(client(&cell.hub));
    std::thread::sleep(Duration::from_secs(6));
    let pid = cell.pid("ros2-kortex-standin-left");
    let args = cmdline(pid);
    send_signal(pid, "KILL", "the left stand-in");
    let killed = Instant::now();
    let keys = Keys::new(&cell.prefix).expect("keys");
    let (mut left_held, mut left_agent_holds, mut right_takes_over) = (None, None, None);
    while killed.elapsed() < Duration::from_secs(4) {
        let bridge = rt.block_on(status(&s, &keys.status(bus::Role::Bridge, "left")));
        let agent = rt.block_on(status(&s, &keys.status(bus::Role::Arm, "left")));
        let right = rt.block_on(status(&s, &keys.status(bus::Role::Arm, "right")));
        let t = killed.elapsed().as_secs_f64();
        if std::env::var_os("BGBG_DEBUG").is_some() {
            println!("{t:.1} {bridge:?}\n{agent:?}\n{right:?}");
        }
        // Stale joints, or the controller gone from the ROS graph: either.
        if bridge.is_some_and(|b| b["hold"].is_object() && b["ready"] == false) {
            left_held.get_or_insert(t);
        }
        if agent.is_some_and(|a| {
            a["hold_reason"]
                .as_str()
                .is_some_and(|r| r.contains("bridge"))
        }) {
            left_agent_holds.get_or_insert(t);
        }
        if right.is_some_and(|r| {
            r["taking_over"]
                .as_array()
                .is_some_and(|a| a.iter().any(|n| n == "left"))
        }) {
            right_takes_over.get_or_insert(t);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    // The driver comes back, the arm where the bridge last measured it (a
    // driver's restart does not move the arm).
    let last: bus::JointStateMsg = rt
        .block_on(async {
            let sub = s
                .declare_subscriber(keys.arm_joints("left"))
                .with(zenoh::handlers::RingChannel::new(1))
                .await
                .expect("subscribe");
            let sample = tokio::time::timeout(Duration::from_secs(2), sub.recv_async())
                .await
                .expect("the left bridge's joints")
                .expect("sample");
            bus::decode(&sample.payload().to_bytes())
        })
        .expect("joints");
    let mut again = args.clone();
    let at = again
        .iter()
        .position(|a| a.starts_with("--initial-joints="))
        .expect("--initial-joints");
    let q: Vec<String> = last.position.iter().map(|q| format!("{q:.6}")).collect();
    again[at] = format!("--initial-joints={}", q.join(","));
    let mut back = Command::new(&again[0])
        .args(&again[1..])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("the stand-in again");
    let (ok, result, dir) = cell.finish();
    let _ = back.kill();
    let _ = back.wait();
    println!(
        "left driver killed: bridge held after {left_held:?} s, its agent stopped after \
         {left_agent_holds:?} s, the right arm took over after {right_takes_over:?} s"
    );
    assert!(left_held.is_some_and(|t| t < 1.0), "{left_held:?}");
    assert!(left_agent_holds.is_some(), "the left agent kept planning");
    assert!(right_takes_over.is_some(), "the right arm never took over");
    assert!(ok, "{result}");
    assert_eq!(result["placed"], result["components"], "{result}");
    let _ = dir;
}

#[test]
fn an_arm_killed_while_carrying_is_seen_gone_within_a_second_and_the_survivor_finishes() {
    let _serial = one_cell_at_a_time();
    for seed in [2, 5, 7] {
        let mut cell = Cell::start("square", seed, &[]);
        let rt = runtime();
        let (gone_after, monitor) = rt.block_on(async {
            let s = client(&cell.hub).await;
            let (alive, subgoals, mut monitor, killed) = kill_left_while_carrying(&cell, &s).await;
            let gone_after = loop {
                let sample = tokio::time::timeout(Duration::from_secs(5), alive.recv_async())
                    .await
                    .expect("liveliness change within 5 s")
                    .expect("sample");
                if sample.kind() == zenoh::sample::SampleKind::Delete {
                    break killed.elapsed();
                }
            };
            monitor_until_done(&mut cell, &subgoals, &mut monitor).await;
            (gone_after, monitor)
        });
        assert!(
            gone_after < Duration::from_secs(1),
            "seed {seed}: seen gone after {gone_after:?}"
        );
        assert!(
            monitor.violations.is_empty(),
            "seed {seed}: {:?}",
            monitor.violations
        );
        let (ok, result, _dir) = cell.finish();
        assert!(ok, "seed {seed}: {result}");
        assert_eq!(died(&result), ["agent-arm-left"], "seed {seed}");
        assert_eq!(result["contested_grasps"], 0, "seed {seed}: {result}");
    }
}

#[test]
fn with_three_arms_the_survivors_take_over_the_killed_middle_arms_slice() {
    let _serial = one_cell_at_a_time();
    // The middle hand's slice of the row lies outside both other hands'
    // assigned sets: the cell completes only if they grow over it.
    let mut cell = Cell::start("three-arms", 1, &[]);
    let keys = cell.keys();
    let rt = runtime();
    let monitor = rt.block_on(async {
        let s = client(&cell.hub).await;
        let (_alive, subgoals, mut monitor, _) = kill_while_carrying(&cell, &s, "middle", 1).await;
        wait_for(
            "the survivors to take over the middle slice",
            Duration::from_secs(5),
            async || {
                for name in ["west", "east"] {
                    let st = status(&s, &keys.status(bus::Role::Arm, name)).await?;
                    let over = st["taking_over"] == serde_json::json!(["middle"]);
                    if !(st["workspace"] == "grown" && over && st["peers"] == 1) {
                        return None;
                    }
                }
                Some(())
            },
        )
        .await;
        monitor_until_done(&mut cell, &subgoals, &mut monitor).await;
        monitor
    });
    assert!(monitor.violations.is_empty(), "{:?}", monitor.violations);
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(died(&result), ["agent-arm-middle"]);
    assert_eq!(result["contested_grasps"], 0, "{result}");
}

#[test]
fn a_killed_arm_restarted_rejoins_without_two_arms_holding_one_part() {
    let _serial = one_cell_at_a_time();
    let mut cell = Cell::start("square", 4, &["--restart"]);
    let keys = cell.keys();
    let rt = runtime();
    let monitor = rt.block_on(async {
        let s = client(&cell.hub).await;
        let (alive, subgoals, mut monitor, _) = kill_left_while_carrying(&cell, &s).await;
        // Gone, then back: the launcher restarts it.
        let mut went = false;
        loop {
            let sample = tokio::time::timeout(Duration::from_secs(10), alive.recv_async())
                .await
                .expect("liveliness change within 10 s")
                .expect("sample");
            match sample.kind() {
                zenoh::sample::SampleKind::Delete => went = true,
                zenoh::sample::SampleKind::Put if went => break,
                zenoh::sample::SampleKind::Put => {}
            }
        }
        // The two arms see each other again and both work on.
        wait_for(
            "the arms to see each other again",
            Duration::from_secs(10),
            async || {
                let left = status(&s, &keys.status(bus::Role::Arm, "left")).await?;
                let right = status(&s, &keys.status(bus::Role::Arm, "right")).await?;
                (left["peers"] == 1 && right["peers"] == 1).then_some(())
            },
        )
        .await;
        monitor_until_done(&mut cell, &subgoals, &mut monitor).await;
        monitor
    });
    assert!(monitor.violations.is_empty(), "{:?}", monitor.violations);
    assert!(
        monitor.seen > 100,
        "watched only {} sub-goals",
        monitor.seen
    );
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(died(&result), ["agent-arm-left"]);
    assert_eq!(result["contested_grasps"], 0, "{result}");
}

#[test]
fn a_stopped_arm_is_treated_as_gone_and_its_hand_stops_then_it_resumes_on_fresh_state() {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start("square", 3, &[]);
    let keys = cell.keys();
    let scenario = tests::scenario("square");
    let rt = runtime();
    rt.block_on(async {
        let s = client(&cell.hub).await;
        let snapshots = s
            .declare_subscriber(keys.world_snapshot())
            .with(zenoh::handlers::FifoChannel::new(100_000))
            .await
            .expect("subscribe");
        let left_subgoals = s
            .declare_subscriber(keys.arm_subgoal("left"))
            .with(zenoh::handlers::FifoChannel::new(100_000))
            .await
            .expect("subscribe");
        wait_for("a placed part", Duration::from_secs(60), async || {
            (placed(&s, &keys).await >= 1).then_some(())
        })
        .await;
        cell.signal("agent-arm-left", "STOP");
        let stopped = Instant::now();
        // The peer drops it from its stale sub-goal stamps, long before
        // zenoh's lease would expire (~10 s).
        let noticed = loop {
            let st = status(&s, &keys.status(bus::Role::Arm, "right")).await;
            if st.is_some_and(|st| st["peers"] == 0) {
                break stopped.elapsed();
            }
            assert!(
                stopped.elapsed() < Duration::from_secs(3),
                "the right arm still sees its peer"
            );
            tokio::time::sleep(Duration::from_millis(10)).await;
        };
        assert!(
            noticed < Duration::from_millis(500),
            "noticed after {noticed:?}"
        );
        // Its bridge's watchdog halts the hand.
        wait_for(
            "the left bridge to halt",
            Duration::from_secs(3),
            async || {
                let st = status(&s, &keys.status(bus::Role::Bridge, "left")).await?;
                (st["halted"] == true).then_some(())
            },
        )
        .await;
        // Stopped for longer than any input stays fresh.
        tokio::time::sleep(Duration::from_millis(700)).await;
        cell.signal("agent-arm-left", "CONT");
        // After SIGCONT: every plan (anything but `hold`) is made on a
        // snapshot that was fresh when the arm published its plan.
        tokio::time::sleep(Duration::from_secs(2)).await;
        let mut stamps = std::collections::HashMap::new();
        while let Ok(Some(sample)) = snapshots.try_recv() {
            if let Ok(snap) = bus::decode::<bus::WorldSnapshot>(&sample.payload().to_bytes()) {
                stamps.insert(snap.seq, snap.stamp_us);
            }
        }
        let limit_us = scenario.runtime.input_stale_ms * 1000 + 20_000;
        let (mut plans, mut holds) = (0, 0);
        while let Ok(Some(sample)) = left_subgoals.try_recv() {
            let Ok(m) = bus::decode::<bus::SubGoalMsg>(&sample.payload().to_bytes()) else {
                continue;
            };
            if m.phase == bus::Phase::Hold {
                holds += 1;
                continue;
            }
            if let Some(snap_stamp) = stamps.get(&m.snapshot_seq) {
                assert!(
                    m.stamp_us.saturating_sub(*snap_stamp) <= limit_us,
                    "planned on snapshot {} from {} ms before: {m:?}",
                    m.snapshot_seq,
                    m.stamp_us.saturating_sub(*snap_stamp) / 1000
                );
                plans += 1;
            }
        }
        assert!(
            plans > 0,
            "the arm made no plan after SIGCONT (holds: {holds})"
        );
    });
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(result["contested_grasps"], 0, "{result}");
}

#[test]
fn garbage_on_every_key_is_counted_and_survived() {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start_for("handover", 1, 30, &["--linger"]);
    let keys = cell.keys();
    let rt = runtime();
    rt.block_on(async {
        let s = client(&cell.hub).await;
        wait_for("the world state", Duration::from_secs(20), async || {
            status(&s, &keys.status(bus::Role::WorldState, "main")).await
        })
        .await;
        let nan_target = bus::HandTarget {
            arm: 0,
            seq: 1,
            stamp_us: bus::now_us(),
            pose: bus::WirePose {
                x: f64::NAN,
                y: 0.0,
                z: 0.2,
                qw: 1.0,
                qx: 0.0,
                qy: 0.0,
                qz: 0.0,
            },
            gripper: bus::Gripper::Closed,
        };
        let nan_bytes = bus::encode(&nan_target).expect("encodes: NaN is caught on decode");
        let mut truncated = bus::encode(&bus::Progress {
            seq: 1,
            stamp_us: 1,
            placed: 0,
            total: 2,
            normalised_loss: 0.5,
            assembled: false,
        })
        .expect("encode");
        truncated.truncate(truncated.len() - 2);
        let payloads: Vec<Vec<u8>> = vec![
            b"garbage".to_vec(),
            vec![0xff; 3],
            truncated,
            vec![0u8; bus::MAX_PAYLOAD + 10],
            nan_bytes,
        ];
        let targets = [
            keys.world_snapshot(),
            keys.world_progress(),
            keys.arm_subgoal("left"),
            keys.arm_target("left"),
            keys.arm_state("left"),
            keys.arm_state("right"),
            keys.camera_detections("top"),
            keys.tags_components(),
        ];
        for round in 0..5 {
            for key in &targets {
                for p in &payloads {
                    // One oversized burst is enough; more only congests the links.
                    if round > 0 && p.len() > bus::MAX_PAYLOAD {
                        continue;
                    }
                    s.put(key, p.clone()).await.expect("put");
                }
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
        tokio::time::sleep(Duration::from_millis(500)).await;
        for (role, name) in [
            (bus::Role::Bridge, "left"),
            (bus::Role::WorldState, "main"),
            (bus::Role::TagFilter, "main"),
            (bus::Role::Arm, "left"),
            (bus::Role::Sim, "table"),
        ] {
            let st = status(&s, &keys.status(role, name)).await.expect("status");
            let dropped = st["counters"]["dropped_bad_sample"].as_u64().unwrap_or(0);
            assert!(dropped > 0, "{role:?}/{name} counted no bad samples: {st}");
        }
        // The cell lingers (so that it is still up for the garbage above); once it has
        // assembled, end it rather than wait out its timeout.
        wait_for("the assembly", Duration::from_secs(25), async || {
            status(&s, &keys.status(bus::Role::WorldState, "main"))
                .await
                .filter(|st| st["assembled"] == true)
        })
        .await;
        // The launcher reads progress every 50 ms; give it that one message.
        tokio::time::sleep(Duration::from_millis(300)).await;
    });
    cell.stop();
    let (_, result, _dir) = cell.finish();
    assert!(
        result["died"].as_array().is_some_and(Vec::is_empty),
        "a process died: {result}"
    );
    assert_eq!(result["assembled"], true, "{result}");
}

#[test]
fn world_state_and_tag_filter_restarted_mid_run_the_cell_recovers() {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start("square", 1, &["--restart"]);
    let keys = cell.keys();
    let rt = runtime();
    rt.block_on(async {
        let s = client(&cell.hub).await;
        wait_for("a placed part", Duration::from_secs(60), async || {
            (placed(&s, &keys).await >= 1).then_some(())
        })
        .await;
        // A hung world-state: snapshots stop, the arms hold while their
        // inputs are stale, and resume when it comes back.
        cell.signal("world-state", "STOP");
        // Their status says why (`hold_reason`), and clears it on resuming.
        wait_for("the arms to hold", Duration::from_secs(5), async || {
            let st = status(&s, &keys.status(bus::Role::Arm, "right")).await?;
            (st["sub_goal"]["phase"] == "hold"
                && st["hold_reason"] == "the world snapshot is stale")
                .then_some(())
        })
        .await;
        cell.signal("world-state", "CONT");
        wait_for("the arms to resume", Duration::from_secs(5), async || {
            let st = status(&s, &keys.status(bus::Role::Arm, "right")).await?;
            (st["sub_goal"]["phase"] != "hold" && st["hold_reason"].is_null()).then_some(())
        })
        .await;
        // A dead world-state, restarted by the launcher (--restart), killed
        // while an arm carries a part: the new one must learn that the
        // closed gripper holds it (it never saw the grasp).
        let subgoals = s
            .declare_subscriber(keys.all_subgoals())
            .await
            .expect("subscribe");
        let mut monitor = ClaimMonitor::default();
        until_holding(&subgoals, &mut monitor, None, Duration::from_secs(30)).await;
        cell.signal("world-state", "KILL");
        tokio::time::sleep(Duration::from_millis(300)).await;
        wait_for("world-state back", Duration::from_secs(20), async || {
            status(&s, &keys.status(bus::Role::WorldState, "main")).await
        })
        .await;
        cell.signal("tag-filter", "KILL");
        wait_for("tag-filter back", Duration::from_secs(20), async || {
            status(&s, &keys.status(bus::Role::TagFilter, "main")).await
        })
        .await;
    });
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    let died: Vec<&str> = result["died"]
        .as_array()
        .expect("died")
        .iter()
        .filter_map(|d| d["name"].as_str())
        .collect();
    assert_eq!(died, ["world-state", "tag-filter"]);
}

/// `bgbg estop` or `bgbg estop --reset` against a cell; its output.
fn estop(cell: &Cell, reset: bool) -> String {
    let mut cmd = Command::new(bgbg());
    cmd.arg("estop");
    if reset {
        cmd.arg("--reset");
    }
    let out = cmd
        .args(["--hub", &cell.hub, "--prefix", &cell.prefix])
        .stdin(Stdio::null())
        .output()
        .expect("bgbg estop runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "bgbg estop (reset: {reset}) failed:\n{text}"
    );
    text
}

#[test]
fn the_estop_stops_the_default_cell_a_restarted_bridge_stays_stopped_and_only_the_reset_releases_it(
) {
    let _serial = one_cell_at_a_time();
    let cell = Cell::start("square", 3, &["--restart"]);
    let rt = runtime();
    let s = rt.block_on(client(&cell.hub));
    let keys = Keys::new(&cell.prefix).expect("keys");
    std::thread::sleep(Duration::from_secs(2));
    let said = estop(&cell, false);
    println!("{said}");
    let bridge = |arm: &str| rt.block_on(status(&s, &keys.status(bus::Role::Bridge, arm)));
    let agent = |arm: &str| rt.block_on(status(&s, &keys.status(bus::Role::Arm, arm)));
    // Each process's latch acknowledged at once; its control loop shows the
    // hold at its next cycle (a bridge's 10 ms, an agent's tick): within 2 s.
    for arm in ["left", "right"] {
        let b = wait_for_sync(Duration::from_secs(2), || {
            bridge(arm).filter(|b| b["hold"]["kind"] == "estop")
        });
        assert_eq!(b["ready"], false, "{b}");
        wait_for_sync(Duration::from_secs(2), || {
            agent(arm).filter(|a| {
                a["hold_reason"]
                    .as_str()
                    .is_some_and(|r| r.contains("e-stop"))
            })
        });
    }
    // The hands stand still (braked to rest within 1 s at 10x speed).
    let hands = |rt: &tokio::runtime::Runtime| {
        rt.block_on(async {
            let sub = s
                .declare_subscriber(format!("{}/arm/*/state", cell.prefix))
                .with(zenoh::handlers::FifoChannel::new(256))
                .await
                .expect("subscribe");
            let mut last: std::collections::BTreeMap<u16, [f64; 3]> = Default::default();
            let mut moved = 0.0f64;
            let until = Instant::now() + Duration::from_millis(800);
            std::thread::sleep(Duration::from_millis(300));
            while Instant::now() < until {
                if let Ok(Ok(sample)) =
                    tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await
                {
                    if let Ok(h) = bus::decode::<bus::HandStateMsg>(&sample.payload().to_bytes()) {
                        let p = [h.pose.x, h.pose.y, h.pose.z];
                        if let Some(q) = last.insert(h.arm, p) {
                            let d = ((p[0] - q[0]).powi(2)
                                + (p[1] - q[1]).powi(2)
                                + (p[2] - q[2]).powi(2))
                            .sqrt();
                            moved = moved.max(d);
                        }
                    }
                }
            }
            moved
        })
    };
    std::thread::sleep(Duration::from_secs(1));
    let moved = hands(&rt);
    assert!(
        moved < 1e-4,
        "a hand moved {moved} m in one state period under the e-stop"
    );
    // A bridge that starts while the e-stop is engaged starts stopped.
    let old = bridge("left").expect("status")["uptime_s"]
        .as_f64()
        .unwrap_or(0.0);
    cell.signal("kinova-bridge-left", "KILL");
    let again = wait_for_sync(Duration::from_secs(15), || {
        // Restarted, and running its control loop (its `hold` field set).
        bridge("left")
            .filter(|b| b["uptime_s"].as_f64().is_some_and(|u| u < old) && b.get("hold").is_some())
    });
    assert_eq!(
        again["hold"]["kind"], "estop",
        "a restarted bridge moved: {again}"
    );
    assert_eq!(again["estop"]["engaged"], true, "{again}");
    // Only the operator's reset releases it; then the cell assembles.
    estop(&cell, true);
    let (ok, result, _dir) = cell.finish();
    assert!(ok, "{result}");
    assert_eq!(result["placed"], result["components"], "{result}");
}
