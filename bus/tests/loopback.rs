//! Two zenoh sessions of one cell on loopback: a sample published by one is
//! received and decoded by the other, with the documented encoding; and the
//! cell's e-stop latch (`bus::estop`) between processes of one cell.

use std::time::Duration;

use bus::{
    decode, encode, encoding_of, BusConfig, EStopLatch, EStopMsg, Keys, Node, Phase, Role,
    SubGoalMsg,
};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_sub_goal_crosses_the_bus() {
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let keys = Keys::new("test-cell").expect("prefix");
    let a = zenoh::open(BusConfig::hub(&hub).to_zenoh().expect("config"))
        .await
        .expect("hub session");
    let b = zenoh::open(BusConfig::member(&hub).to_zenoh().expect("config"))
        .await
        .expect("member session");
    let sub = b
        .declare_subscriber(keys.all_subgoals())
        .await
        .expect("subscriber");
    let publisher = a
        .declare_publisher(keys.arm_subgoal("left"))
        .encoding(encoding_of::<SubGoalMsg>())
        .await
        .expect("publisher");
    let msg = SubGoalMsg {
        arm: 0,
        seq: 1,
        stamp_us: bus::now_us(),
        component: Some(2),
        energy: 0.5,
        holding: false,
        phase: Phase::Approach,
        snapshot_seq: 3,
    };
    let payload = encode(&msg).expect("encode");
    // Discovery takes a moment: publish until the subscriber sees it.
    let got = tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            publisher.put(payload.clone()).await.expect("put");
            if let Ok(Ok(sample)) =
                tokio::time::timeout(Duration::from_millis(100), sub.recv_async()).await
            {
                return sample;
            }
        }
    })
    .await
    .expect("sample within 10 s");
    assert_eq!(got.key_expr().as_str(), "test-cell/arm/left/subgoal");
    assert_eq!(
        got.encoding().to_string(),
        "application/octet-stream;bgbg.SubGoal.v1"
    );
    assert_eq!(decode::<SubGoalMsg>(&got.payload().to_bytes()), Ok(msg));
}

/// A cell on loopback for the e-stop tests: the hub (the operator puts
/// from it) and an arm that holds a latch.
struct EStopCell {
    hub: String,
    keys: Keys,
    operator: Node,
    arm: Node,
    latch: EStopLatch,
}

impl EStopCell {
    async fn open(prefix: &str) -> Self {
        let hub = format!("tcp/127.0.0.1:{}", free_port());
        let keys = Keys::new(prefix).expect("prefix");
        let operator = Node::open(&BusConfig::hub(&hub), keys.clone(), Role::Launch, "main")
            .await
            .expect("hub node");
        let arm = member(&hub, &keys, Role::Arm, "left").await;
        let latch = EStopLatch::open(&arm).await.expect("latch");
        Self {
            hub,
            keys,
            operator,
            arm,
            latch,
        }
    }
}

async fn member(hub: &str, keys: &Keys, role: Role, name: &str) -> Node {
    Node::open(&BusConfig::member(hub), keys.clone(), role, name)
        .await
        .expect("member node")
}

fn estop(stamp_us: u64, engaged: bool) -> EStopMsg {
    EStopMsg {
        seq: 1,
        stamp_us,
        engaged,
        by: "test@loopback".into(),
    }
}

/// Put `payload` on the e-stop key every 50 ms until `done` (at most 10 s).
async fn put_until(node: &Node, payload: &[u8], mut done: impl FnMut() -> bool) -> bool {
    let key = node.keys().estop();
    for _ in 0..200 {
        node.session()
            .put(&key, payload.to_vec())
            .encoding(encoding_of::<EStopMsg>())
            .await
            .expect("put");
        tokio::time::sleep(Duration::from_millis(50)).await;
        if done() {
            return true;
        }
    }
    false
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_engage_reaches_a_running_latch_and_a_latch_opened_after_it_starts_engaged() {
    let EStopCell {
        hub,
        keys,
        operator,
        arm,
        mut latch,
    } = EStopCell::open("estop-engage").await;
    let first = latch.poll();
    assert!(!first.engaged && !first.changed, "{first:?}");
    assert_eq!(
        arm.status().field("estop"),
        Some(serde_json::json!({"engaged": false, "since_us": null, "by": null}))
    );
    let engage = estop(bus::now_us(), true);
    let mut seen = None;
    assert!(
        put_until(&operator, &encode(&engage).expect("encode"), || {
            let s = latch.poll();
            let engaged = s.engaged;
            seen = Some(s);
            engaged
        })
        .await,
        "the running latch saw the engage"
    );
    let seen = seen.expect("polled");
    assert!(seen.changed);
    assert_eq!(seen.since_us, Some(engage.stamp_us));
    assert_eq!(seen.by.as_deref(), Some("test@loopback"));
    assert_eq!(
        arm.status().field("estop"),
        Some(
            serde_json::json!({"engaged": true, "since_us": engage.stamp_us, "by": "test@loopback"})
        )
    );
    // A process that starts now starts engaged: at its first poll, before
    // any new message.
    let world = member(&hub, &keys, Role::WorldState, "main").await;
    let mut late = EStopLatch::open(&world).await.expect("latch");
    let s = late.poll();
    assert!(s.engaged && s.changed, "{s:?}");
    assert_eq!(late.held(), Some(engage));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_reset_releases_but_not_one_stamped_before_the_engage() {
    let EStopCell {
        operator,
        arm,
        mut latch,
        ..
    } = EStopCell::open("estop-reset").await;
    let engage = estop(bus::now_us(), true);
    assert!(
        put_until(&operator, &encode(&engage).expect("encode"), || latch
            .poll()
            .engaged)
        .await
    );
    // A reset from before the engage, delivered after it: counted, ignored.
    let late_reset = estop(engage.stamp_us - 1, false);
    assert!(
        put_until(&operator, &encode(&late_reset).expect("encode"), || {
            arm.counter("estop_older_ignored") > 0
        })
        .await
    );
    let s = latch.poll();
    assert!(s.engaged && !s.changed, "{s:?}");
    // The operator's reset, stamped after the engage, releases it.
    let reset = estop(bus::now_us(), false);
    assert!(
        put_until(&operator, &encode(&reset).expect("encode"), || !latch
            .poll()
            .engaged)
        .await
    );
    assert_eq!(latch.held(), Some(reset));
    assert_eq!(
        arm.status().field("estop").expect("field")["engaged"],
        false
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn garbage_on_the_estop_key_is_counted_and_changes_nothing() {
    let EStopCell {
        operator,
        arm,
        mut latch,
        ..
    } = EStopCell::open("estop-garbage").await;
    let mut long_by = encode(&EStopMsg {
        by: "x".repeat(65),
        ..estop(bus::now_us(), true)
    })
    .expect("encode");
    assert!(
        put_until(&operator, b"not an e-stop", || arm
            .counter("dropped_bad_sample")
            > 0)
        .await
    );
    assert!(
        put_until(&operator, &long_by, || arm.counter("dropped_bad_sample")
            > 1)
        .await
    );
    long_by.truncate(7);
    assert!(
        put_until(&operator, &long_by, || arm.counter("dropped_bad_sample")
            > 2)
        .await
    );
    let s = latch.poll();
    assert!(!s.engaged && !s.changed, "{s:?}");
    assert_eq!(latch.held(), None);
}

/// `Node::subscriber`: typed reads decode with the bus codec, a bad sample
/// is skipped and counted (never returned), and the key comes with each
/// message.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_typed_subscriber_decodes_and_counts_bad_samples() {
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let keys = Keys::new("test-typed").expect("prefix");
    let a = Node::open(&BusConfig::hub(&hub), keys.clone(), Role::Arm, "left")
        .await
        .expect("hub node");
    let b = Node::open(&BusConfig::member(&hub), keys.clone(), Role::Arm, "right")
        .await
        .expect("member node");
    let sub = b
        .subscriber::<SubGoalMsg>(keys.all_subgoals(), bus::Queue::Fifo(64))
        .await
        .expect("subscriber");
    let publisher = a
        .publisher::<SubGoalMsg>(keys.arm_subgoal("left"))
        .await
        .expect("publisher");
    let mut msg = SubGoalMsg {
        arm: 0,
        seq: 1,
        stamp_us: bus::now_us(),
        component: Some(2),
        energy: 0.5,
        holding: false,
        phase: Phase::Approach,
        snapshot_seq: 3,
    };
    // Discovery takes a moment: publish until the subscriber sees one.
    tokio::time::timeout(Duration::from_secs(10), async {
        loop {
            publisher.put(&msg).await.expect("put");
            if tokio::time::timeout(Duration::from_millis(100), sub.recv())
                .await
                .is_ok()
            {
                return;
            }
        }
    })
    .await
    .expect("a sub-goal within 10 s");
    while sub.try_recv().is_some() {}
    // Garbage, then a good message: only the good one is read.
    a.session()
        .put(keys.arm_subgoal("left"), vec![0xff_u8; 7])
        .await
        .expect("put garbage");
    msg.seq = 99;
    publisher.put(&msg).await.expect("put");
    let (key, got) = tokio::time::timeout(Duration::from_secs(5), sub.recv_keyed())
        .await
        .expect("within 5 s")
        .expect("open");
    assert_eq!(key, "test-typed/arm/left/subgoal");
    assert_eq!(got, msg);
    // The garbage went on another priority: it may arrive after the good
    // message. Reading it yields nothing, and counts it.
    let deadline = std::time::Instant::now() + Duration::from_secs(5);
    while b.counter("dropped_bad_sample") == 0 && std::time::Instant::now() < deadline {
        assert!(sub.try_recv().is_none(), "nothing but the garbage is left");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    assert_eq!(
        b.counter("dropped_bad_sample"),
        1,
        "the garbage was counted"
    );
}
