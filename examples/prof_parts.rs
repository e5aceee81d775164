use rand::SeedableRng;
use seqattack::dqn::adam::*;
use seqattack::replay::*;
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn, nn::Module};
fn main() {
    tch::set_num_threads(2);
    let mut rb = ReplayBuffer::new(
        100_000,
        ReplayKind::Prioritized {
            alpha: 0.6,
            eps: 1e-6,
        },
    );
    let f = vec![7u8; 84 * 84];
    for i in 0..20000 {
        rb.push(&f, i % 6, 0.0, i % 900 == 899, i % 900 == 0);
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut b = Batch::default();
    let t = Instant::now();
    for _ in 0..50 {
        rb.sample(32, 0.5, &mut rng, &mut b);
    }
    println!(
        "sample+gather {:.2} ms",
        t.elapsed().as_secs_f64() / 50.0 * 1e3
    );
    let t = Instant::now();
    for _ in 0..50 {
        let _ = seqattack::nets::obs_to_tensor(&b.obs, 32, Device::Cpu);
    }
    println!(
        "obs_to_tensor {:.2} ms",
        t.elapsed().as_secs_f64() / 50.0 * 1e3
    );
    let vs = nn::VarStore::new(Device::Cpu);
    let q = seqattack::nets::QNet::new(&vs.root(), &Default::default(), 6);
    let params: Vec<Tensor> = vs.trainable_variables();
    let x = Tensor::rand([32, 4, 84, 84], (Kind::Float, Device::Cpu));
    q.forward(&x).sum(Kind::Float).backward();
    let mut opt = Adam::new(&params, 1e-4, 1e-8);
    let t = Instant::now();
    for _ in 0..20 {
        opt.step(&params);
    }
    println!("adam {:.2} ms", t.elapsed().as_secs_f64() / 20.0 * 1e3);
    let t = Instant::now();
    for _ in 0..20 {
        clip_grad_norm_per_variable(&params, 10.0);
    }
    println!("clip {:.2} ms", t.elapsed().as_secs_f64() / 20.0 * 1e3);
    let t = Instant::now();
    for _ in 0..20 {
        for p in &params {
            let _ = p.grad().zero_();
        }
    }
    println!("zero {:.2} ms", t.elapsed().as_secs_f64() / 20.0 * 1e3);
    let t = Instant::now();
    for _ in 0..200 {
        let _ = tch::no_grad(|| {
            q.forward(&Tensor::rand([1, 4, 84, 84], (Kind::Float, Device::Cpu)))
                .argmax(1, false)
                .int64_value(&[0])
        });
    }
    println!("act b1 {:.2} ms", t.elapsed().as_secs_f64() / 200.0 * 1e3);
}
