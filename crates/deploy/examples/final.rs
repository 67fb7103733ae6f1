use world_state::*;
fn main() {
    let s = Scenario::load(std::path::Path::new(&std::env::var("SCEN").unwrap_or("scenarios/square.toml".into()))).unwrap();
    let seed: u64 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(0);
    let at: usize = std::env::args().nth(2).and_then(|a| a.parse().ok()).unwrap_or(600);
    let e = deploy::run_episode(&s, seed, deploy::RunOptions::default()).unwrap();
    let r = &e.records[at.min(e.records.len()-1)];
    for (c, p) in s.components.iter().zip(&r.poses) {
        let f = pose_feature(p);
        println!("{} {:.3} {:.3} {:.3} yaw {:.1} g={:.4} held {:?}", c.name, f[0], f[1], f[2], yaw_of(p).to_degrees(), goal_loss(&f, &c.goal_feature()), r.held_by[c.id.0 as usize]);
    }
    for (a, h) in s.arms.iter().zip(&r.hands) { let f = pose_feature(h); println!("hand {} {:.3} {:.3} {:.3} yaw {:.1}", a.name, f[0], f[1], f[2], yaw_of(h).to_degrees()); }
}
