fn main() {
    let s = world_state::Scenario::load(std::path::Path::new(&std::env::var("SCEN").unwrap_or("scenarios/square.toml".into()))).unwrap();
    let n: u64 = std::env::args().nth(1).and_then(|a| a.parse().ok()).unwrap_or(20);
    let mut conv = 0;
    let mut asm = 0;
    for seed in 0..n {
        let e = deploy::run_episode(&s, seed, deploy::RunOptions::default()).unwrap();
        if e.converged() { conv += 1; }
        if e.assembled { asm += 1; } else {
            let last = e.records.last().unwrap();
            println!("seed {seed}: final {:.4} placed {} steps {} arms {:?}", e.final_loss(), last.placed, last.step, last.arms.iter().map(|a| (a.sub_goal, a.phase)).collect::<Vec<_>>());
        }
        if seed < 3 { println!("seed {seed} steps {} planner {:?} sim {:?} maxpen {:.4}", e.records.len(), e.planner_time, e.sim_time, e.records.iter().map(|r| r.max_penetration).fold(0.0, f64::max)); }
    }
    println!("converged {conv}/{n} assembled {asm}/{n}");
}
