//! `bgbg bench bus`'s baseline against real echo processes (`bgbg bench
//! pong`): the figures it measures, not only that it prints them.

use std::process::{Child, Command, Stdio};
use std::time::Duration;

use bus::BusConfig;
use deploy::experiments::bench::bus::{ping_pong, ROUND_TIMEOUT};
use deploy::experiments::bench::Spread;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free port")
        .port()
}

fn pong(hub: &str, prefix: &str, name: &str) -> Child {
    Command::new(env!("CARGO_BIN_EXE_bgbg"))
        .args([
            "bench", "pong", "--hub", hub, "--prefix", prefix, "--name", name,
        ])
        // The echo ends when its stdin closes (when the child is dropped).
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("bgbg bench pong starts")
}

#[test]
fn the_bus_baseline_times_every_echo_in_every_round_within_the_round() {
    let hub = format!("tcp/127.0.0.1:{}", free_port());
    let prefix = format!("bench-test-{}", std::process::id());
    let rt = tokio::runtime::Runtime::new().expect("runtime");
    let (echoes, rounds) = (2usize, 15u32);
    let trips = rt.block_on(async {
        let session = zenoh::open(BusConfig::hub(&hub).to_zenoh().expect("config"))
            .await
            .expect("the hub listens");
        let mut pongs: Vec<Child> = ["left", "right"]
            .iter()
            .map(|name| pong(&hub, &prefix, name))
            .collect();
        let trips = ping_pong(&session, &prefix, echoes, rounds, Duration::from_millis(5)).await;
        for p in &mut pongs {
            drop(p.stdin.take());
            let _ = p.wait();
        }
        trips.expect("every echo answers")
    });
    // One round trip per echo and timed round (the warm-up rounds left out).
    assert_eq!(trips.len(), echoes * rounds as usize, "{trips:?}");
    let limit_us = ROUND_TIMEOUT.as_secs_f64() * 1e6;
    for t in &trips {
        assert!(t.is_finite() && *t > 0.0 && *t < limit_us, "{t} µs");
    }
    let s = Spread::of(&trips).expect("samples");
    assert!(
        s.median <= s.p90 && s.p90 <= s.p99 && s.p99 <= s.max,
        "{s:?}"
    );
    let largest = trips.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(s.max, largest);
}
