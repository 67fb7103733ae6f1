use world_state::*;
fn main() {
    let s = Scenario::load(std::path::Path::new("scenarios/square.toml")).unwrap();
    let seed: u64 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(4);
    let init = sim::sample_initial_poses(&s, seed).unwrap();
    for (c, p) in s.components.iter().zip(&init) {
        let f = pose_feature(p);
        println!("{} start {:.3} {:.3} {:.3} yaw {:.1} g={:.3}", c.name, f[0], f[1], f[2], yaw_of(p).to_degrees(), goal_loss(&f, &c.goal_feature()));
    }
}
