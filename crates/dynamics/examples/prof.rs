//! Throwaway profiling loop.
use cppo_dynamics::*;
fn main() {
    let mode: Physics = std::env::args().nth(1).unwrap().parse().unwrap();
    let mut cfg = SimConfig::new(mode); if std::env::var("NOFLOOR").is_ok() { cfg.floor = None; } let mut world = World::new(DroneParams::cf2x(), cfg).unwrap();
    let start = DroneState::new([0.0, 0.0, 1.0], quat_from_rpy([0.02, -0.01, 0.3]), [0.1, 0.0, 0.0], [0.3, -0.2, 0.5]);
    world.add_drone(start);
    let rpm = [[HOVER_RPM * 1.001, HOVER_RPM * 0.999, HOVER_RPM, HOVER_RPM]];
    let t = std::time::Instant::now();
    let n = 3_000_000;
    let mut acc = 0.0;
    for i in 0..n {
        if i % 30 == 0 { world.set_drone(0, start); }
        world.step_control(std::hint::black_box(&rpm));
        acc += world.drone(0).pos[2];
    }
    let el = t.elapsed().as_secs_f64();
    println!("{mode}: {:.3} M ctrl/s ({acc})", n as f64 / el / 1e6);
}
