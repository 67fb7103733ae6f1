fn main() {
    let s = world_state::Scenario::load(std::path::Path::new("scenarios/square.toml")).unwrap();
    let seed: u64 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(4);
    let from: usize = std::env::args().nth(2).and_then(|a| a.parse().ok()).unwrap_or(580);
    let e = deploy::run_episode(&s, seed, deploy::RunOptions::default()).unwrap();
    let every: usize = std::env::args().nth(3).and_then(|a| a.parse().ok()).unwrap_or(1);
    for r in e.records.iter().skip(from).step_by(every).take(40) {
        println!("{} loss {:.4} placed {} held {:?} | {} {}", r.step, r.total_loss, r.placed, r.held_by, r.poses.iter().zip(&r.held_by).enumerate().filter(|(i,_)| std::env::var("COMPS").unwrap_or("2,6".into()).split(",").any(|x| x.parse::<usize>().ok()==Some(*i))).map(|(i,(p,_))| { let f=world_state::pose_feature(p); format!("c{i}=({:.3},{:.3},{:.3},{:.0}) ", f[0],f[1],f[2], world_state::yaw_of(p).to_degrees()) }).collect::<String>(), r.arms.iter().map(|a| format!("{:?}/{:?} e={:.4} g={} h={:?}", a.sub_goal.map(|c| c.0), a.phase, a.energy, a.gripper_closed, a.holding.map(|c| c.0))).collect::<Vec<_>>().join(" | "));
    }
}
