//! Two zenoh sessions of one cell on loopback: a sample published by one is
//! received and decoded by the other, with the documented encoding.

use std::time::Duration;

use bus::{decode, encode, encoding_of, BusConfig, Keys, Phase, SubGoalMsg};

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
