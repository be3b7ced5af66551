//! Seeded randomness the trainer owns (slot noise): PCG so the state serialises into checkpoints
//! and runs are identical across machines and thread counts. Box–Muller by hand because `rand_distr`
//! is not a workspace dependency and two lines do not justify one.
use rand::Rng;
use tch::Tensor;

/// PCG32: its state is two u64s, so it serialises to JSON (Pcg64's u128 state does not).
pub type Pcg = rand_pcg::Pcg32;

/// One standard-normal draw.
pub fn normal(rng: &mut impl Rng) -> f64 {
    let u1: f64 = 1.0 - rng.random::<f64>(); // (0, 1]: ln is finite
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// A (dims…) CPU f32 tensor of standard-normal draws.
pub fn normal_tensor(rng: &mut impl Rng, dims: &[i64]) -> Tensor {
    let n: i64 = dims.iter().product();
    let v: Vec<f32> = (0..n).map(|_| normal(rng) as f32).collect();
    Tensor::from_slice(&v).view(dims)
}
