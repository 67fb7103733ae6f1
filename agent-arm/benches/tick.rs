//! One planner tick of one hand for 8, 32 and 128 components, in each
//! situation a tick meets: approaching, carrying, releasing, and carrying a
//! part toward the set's edge for a handover. The planner is the one the
//! agents run ([`Planner::for_scenario`]: goal supports, occupied goals,
//! grasps along beams), with the arm's own commitment and work memory
//! ([`Fixture`]).
//! `cargo bench -p agent-arm --bench tick`

use agent_arm::fixture::{Fixture, Situation};
use agent_arm::Planner;
use criterion::{criterion_group, criterion_main, BenchmarkId, Criterion, Throughput};

fn tick(c: &mut Criterion) {
    for situation in Situation::ALL {
        let mut group = c.benchmark_group(format!("planner_tick/{}", situation.name()));
        for n in [8u16, 32, 128] {
            let f = Fixture::with(n, situation);
            let planner = Planner::for_scenario(&f.arm, &f.scenario);
            group.throughput(Throughput::Elements(u64::from(n)));
            group.bench_with_input(BenchmarkId::from_parameter(n), &f, |b, f| {
                b.iter(|| planner.tick(std::hint::black_box(&f.input())));
            });
        }
        group.finish();
    }
}

criterion_group!(benches, tick);
criterion_main!(benches);
