//! Quick kernel timing while developing: `cargo run --release -p sectio-core --example kernel_speed -- 100 20`.
use std::time::Instant;

fn main() {
    let args: Vec<usize> = std::env::args()
        .skip(1)
        .filter_map(|a| a.parse().ok())
        .collect();
    let n = args.first().copied().unwrap_or(64);
    let steps = args.get(1).copied().unwrap_or(20);
    let (lattice, params, mut state) = sectio_core::bench::peer_setup(n, 1);
    let mut stepper = sectio_core::Stepper::new();
    for _ in 0..3 {
        stepper
            .step(&lattice, &params, &mut state, &[])
            .expect("finite");
    }
    let t = Instant::now();
    for _ in 0..steps {
        stepper
            .step(&lattice, &params, &mut state, &[])
            .expect("finite");
    }
    let s = t.elapsed().as_secs_f64();
    println!(
        "{n}^3: {:.1} M particle-steps/s",
        (lattice.len() * steps) as f64 / s / 1e6
    );
}
