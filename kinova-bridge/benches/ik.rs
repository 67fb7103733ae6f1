//! Inverse kinematics per target, warm-started as the bridge solves it each
//! control cycle: the seed is the previous solution, the target the pose a
//! small joint motion away (0.01 rad per joint, about 1 cm at the tool).
//! `cargo bench -p kinova-bridge --bench ik`

use criterion::{criterion_group, Criterion};
use kinova_bridge::gen3::{ArmModel, Joints, HOME};
use kinova_bridge::ik::{solve, IkParams};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

type Case = (Joints, nalgebra::Isometry3<f64>);

/// Seeds and targets: a random configuration within the limits, and the
/// pose of a configuration 0.01 rad per joint away from it.
fn cases(model: &ArmModel, n: usize) -> Vec<Case> {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    (0..n)
        .map(|_| {
            let q = Joints::from_fn(|i, _| match model.joints[i].range {
                Some((lo, hi)) => rng.random_range(lo * 0.9..hi * 0.9),
                None => rng.random_range(-3.0..3.0),
            });
            let moved = model.clamp(&(q + Joints::from_fn(|_, _| rng.random_range(-0.01..0.01))));
            (q, model.fk(&moved))
        })
        .collect()
}

fn ik(c: &mut Criterion) {
    let Ok(model) = ArmModel::gen3() else {
        return;
    };
    let home = Joints::from(HOME);
    let cases = cases(&model, 256);
    let params = IkParams::default();
    let mut i = 0;
    c.bench_function("ik/warm_start", |b| {
        b.iter(|| {
            let (seed, target) = &cases[i % cases.len()];
            i += 1;
            solve(&model, std::hint::black_box(target), seed, &home, &params)
        });
    });
}

/// The spread criterion does not print: every solve timed on its own
/// (median, p99, max), and the share reached.
fn distribution() {
    let Ok(model) = ArmModel::gen3() else {
        return;
    };
    let home = Joints::from(HOME);
    let params = IkParams::default();
    let cases = cases(&model, 20_000);
    let mut times = Vec::with_capacity(cases.len());
    let mut reached = 0usize;
    for (seed, target) in &cases {
        let start = std::time::Instant::now();
        let s = solve(&model, std::hint::black_box(target), seed, &home, &params);
        times.push(start.elapsed().as_secs_f64() * 1e6);
        reached += usize::from(s.reached);
    }
    times.sort_by(f64::total_cmp);
    let at = |q: f64| times[((times.len() - 1) as f64 * q).round() as usize];
    println!(
        "ik/warm_start per solve: median {:.2} us, p99 {:.2} us, max {:.2} us; reached {reached}/{}",
        at(0.5),
        at(0.99),
        at(1.0),
        times.len()
    );
}

criterion_group!(benches, ik);

fn main() {
    benches();
    Criterion::default().configure_from_args().final_summary();
    distribution();
}
