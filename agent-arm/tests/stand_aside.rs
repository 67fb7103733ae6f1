//! Two agent-arm services in this process on a loopback hub, the test playing
//! their bridges (hand states, the ready token) and world-state (snapshots):
//! an agent stands aside, publishing no sub-goal and no hand target, while the
//! cell's e-stop is engaged, and (the default) while its bridge's ready token
//! is absent, and its peer takes over its workspace; it plans again when
//! released. With `--require-bridge-ready=false` (the right arm here) an
//! agent plans whether the token is there or not.

use std::path::PathBuf;
use std::time::Duration;

use agent_arm::service::{run, Args, BRIDGE_NOT_READY};
use bus::{
    encode, encoding_of, BusConfig, EStopMsg, HandStateMsg, Keys, Message, SnapshotComponent,
    WirePose, WorldSnapshot,
};
use clap::Parser;
use world_state::Scenario;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::Subscriber;
use zenoh::sample::Sample;
use zenoh::Session;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

fn square() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scenarios/square.toml"
    ))
}

/// Every 10 ms: each arm's hand state at its home pose, and a snapshot with
/// every part fresh at its goal.
async fn feed(session: Session, keys: Keys, scenario: Scenario) {
    let components: Vec<SnapshotComponent> = scenario
        .components
        .iter()
        .map(|c| SnapshotComponent {
            id: c.id.0,
            pose: WirePose::from_isometry(&c.goal),
            goal: WirePose::from_isometry(&c.goal),
            goal_loss: 0.0,
            placed: true,
            held_by: None,
            stale: false,
        })
        .collect();
    for seq in 1u64.. {
        for arm in &scenario.arms {
            let state = HandStateMsg {
                arm: arm.id.0,
                seq,
                stamp_us: bus::now_us(),
                pose: WirePose::from_isometry(&arm.home),
                gripper_closed: false,
                halted: false,
            };
            put(&session, &keys.arm_state(&arm.name), &state).await;
        }
        let snapshot = WorldSnapshot {
            seq,
            stamp_us: bus::now_us(),
            components: components.clone(),
        };
        put(&session, &keys.world_snapshot(), &snapshot).await;
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

async fn put<M: Message>(session: &Session, key: &str, message: &M) {
    session
        .put(key, encode(message).expect("encode"))
        .encoding(encoding_of::<M>())
        .await
        .expect("put");
}

/// The arm's status JSON (null when it does not answer).
async fn status(session: &Session, keys: &Keys, arm: &str) -> serde_json::Value {
    let key = keys.status(bus::Role::Arm, arm);
    let replies = session
        .get(&key)
        .timeout(Duration::from_millis(500))
        .await
        .expect("query");
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            return serde_json::from_slice(&sample.payload().to_bytes()).unwrap_or_default();
        }
    }
    serde_json::Value::Null
}

/// Wait (at most 10 s) until the arm's status `field` is `want`.
async fn field_becomes(
    session: &Session,
    keys: &Keys,
    arm: &str,
    field: &str,
    want: serde_json::Value,
) {
    for _ in 0..100 {
        if status(session, keys, arm).await.get(field) == Some(&want) {
            return;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    panic!(
        "{arm}'s {field} never became {want}: {}",
        status(session, keys, arm).await
    );
}

/// Wait (at most 10 s) until the arm's `hold_reason` is `want`.
async fn hold_reason_becomes(session: &Session, keys: &Keys, arm: &str, want: Option<&str>) {
    field_becomes(session, keys, arm, "hold_reason", serde_json::json!(want)).await;
}

/// Samples that arrive on `sub` within `window` (after what came before).
async fn arriving(sub: &Subscriber<FifoChannelHandler<Sample>>, window: Duration) -> usize {
    while let Ok(Some(_)) = sub.try_recv() {}
    tokio::time::sleep(window).await;
    let mut n = 0;
    while let Ok(Some(_)) = sub.try_recv() {
        n += 1;
    }
    n
}

/// Wait (at most 10 s) until `sub` receives a sample.
async fn resumes(sub: &Subscriber<FifoChannelHandler<Sample>>, what: &str) {
    while let Ok(Some(_)) = sub.try_recv() {}
    assert!(
        tokio::time::timeout(Duration::from_secs(10), sub.recv_async())
            .await
            .is_ok(),
        "{what} never came"
    );
}

/// Put an e-stop message until the arm's status shows it taken.
async fn estop(session: &Session, keys: &Keys, engaged: bool) {
    let msg = EStopMsg {
        seq: 1,
        stamp_us: bus::now_us(),
        engaged,
        by: "test@loopback".into(),
    };
    for _ in 0..100 {
        put(session, &keys.estop(), &msg).await;
        let s = status(session, keys, "left").await;
        if s["estop"]["engaged"] == engaged && s["estop"]["since_us"] == msg.stamp_us {
            return;
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    panic!("the e-stop never reached the agent");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_agent_stands_aside_under_the_estop_and_without_its_bridge_and_comes_back() {
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let prefix = "stand-aside";
    let keys = Keys::new(prefix).expect("prefix");
    let scenario = Scenario::load(&square()).expect("square");
    let session = zenoh::open(BusConfig::hub(&hub).to_zenoh().expect("config"))
        .await
        .expect("hub session");
    let fifo = |key: String| {
        let session = session.clone();
        async move {
            session
                .declare_subscriber(key)
                .with(zenoh::handlers::FifoChannel::new(4096))
                .await
                .expect("subscriber")
        }
    };
    let left_subgoals = fifo(keys.arm_subgoal("left")).await;
    let left_targets = fifo(keys.arm_target("left")).await;
    let right_subgoals = fifo(keys.arm_subgoal("right")).await;
    let feeder = tokio::spawn(feed(session.clone(), keys.clone(), scenario));
    let agent = |arm: &str, extra: &[&str]| {
        let scenario = square();
        let mut argv = vec![
            "agent-arm",
            "--arm",
            arm,
            "--scenario",
            scenario.to_str().expect("utf-8"),
            "--prefix",
            prefix,
            "--hub",
            &hub,
        ];
        argv.extend_from_slice(extra);
        tokio::spawn(run(Args::parse_from(argv)))
    };
    let left = agent("left", &["--require-bridge-ready"]);
    let right = agent("right", &["--require-bridge-ready=false"]);

    // No ready token from left's bridge: left publishes nothing, right
    // (which does not require it) plans.
    hold_reason_becomes(&session, &keys, "left", Some(BRIDGE_NOT_READY)).await;
    let s = status(&session, &keys, "left").await;
    assert_eq!(s["bridge_ready"], false);
    assert_eq!(s["bridge_ready_required"], true);
    assert_eq!(s["sub_goal"]["phase"], "hold");
    assert_eq!(
        arriving(&left_subgoals, Duration::from_millis(300)).await,
        0
    );
    assert_eq!(arriving(&left_targets, Duration::from_millis(100)).await, 0);
    resumes(&right_subgoals, "right's sub-goal without a ready token").await;
    hold_reason_becomes(&session, &keys, "right", None).await;
    // Right sees no sub-goal of left: it takes over left's workspace.
    let taking_over = |arms: &[&str]| serde_json::json!(arms);
    field_becomes(
        &session,
        &keys,
        "right",
        "taking_over",
        taking_over(&["left"]),
    )
    .await;

    // Left's bridge is ready: left plans.
    let token = session
        .liveliness()
        .declare_token(keys.arm_ready("left"))
        .await
        .expect("token");
    resumes(&left_subgoals, "left's sub-goal with the ready token").await;
    resumes(&left_targets, "left's hand target with the ready token").await;
    hold_reason_becomes(&session, &keys, "left", None).await;
    assert_eq!(status(&session, &keys, "left").await["bridge_ready"], true);
    field_becomes(&session, &keys, "right", "taking_over", taking_over(&[])).await;

    // The e-stop: both stand aside, saying who engaged it.
    estop(&session, &keys, true).await;
    let reason = "e-stop engaged by test@loopback";
    hold_reason_becomes(&session, &keys, "left", Some(reason)).await;
    hold_reason_becomes(&session, &keys, "right", Some(reason)).await;
    assert_eq!(
        arriving(&left_subgoals, Duration::from_millis(300)).await,
        0
    );
    assert_eq!(arriving(&left_targets, Duration::from_millis(100)).await, 0);
    assert_eq!(
        arriving(&right_subgoals, Duration::from_millis(100)).await,
        0
    );

    // Reset: both plan again.
    estop(&session, &keys, false).await;
    resumes(&left_subgoals, "left's sub-goal after the reset").await;
    resumes(&right_subgoals, "right's sub-goal after the reset").await;
    hold_reason_becomes(&session, &keys, "left", None).await;

    // Left's bridge holds (its token goes): left stands aside again.
    drop(token);
    hold_reason_becomes(&session, &keys, "left", Some(BRIDGE_NOT_READY)).await;
    assert_eq!(
        arriving(&left_subgoals, Duration::from_millis(300)).await,
        0
    );
    resumes(&right_subgoals, "right's sub-goal while left is aside").await;
    field_becomes(
        &session,
        &keys,
        "right",
        "taking_over",
        taking_over(&["left"]),
    )
    .await;

    for task in [left, right] {
        task.abort();
    }
    feeder.abort();
}
