use seqattack::nets::{QNet, QNetConfig};
use std::time::Instant;
use tch::{Device, Kind, Tensor, nn, nn::Module};
fn main() {
    tch::set_num_threads(2);
    for dueling in [true, false] {
        let vs = nn::VarStore::new(Device::Cpu);
        let q = QNet::new(
            &vs.root(),
            &QNetConfig {
                hidden: 512,
                dueling,
            },
            6,
        );
        let vt = nn::VarStore::new(Device::Cpu);
        let qt = QNet::new(
            &vt.root(),
            &QNetConfig {
                hidden: 512,
                dueling,
            },
            6,
        );
        let params = vs.trainable_variables();
        let mut opt = seqattack::dqn::adam::Adam::new(&params, 1e-4, 1e-8);
        let x = Tensor::rand([32, 4, 84, 84], (Kind::Float, Device::Cpu));
        let xn = Tensor::rand([32, 4, 84, 84], (Kind::Float, Device::Cpu));
        let a = Tensor::zeros([32, 1], (Kind::Int64, Device::Cpu));
        let mut tt = [0f64; 5];
        for it in 0..23 {
            let t0 = Instant::now();
            let y = tch::no_grad(|| {
                let n1 = qt.forward(&xn);
                let n2 = q.forward(&xn);
                n1.gather(1, &n2.argmax(1, true), false).squeeze_dim(1)
            });
            let t1 = Instant::now();
            let qv = q.forward(&x).gather(1, &a, false).squeeze_dim(1);
            let loss = (&qv - &y).square().mean(Kind::Float);
            let t2 = Instant::now();
            for p in &params {
                let mut g = p.grad();
                if g.defined() {
                    let _ = g.zero_();
                }
            }
            loss.backward();
            let t3 = Instant::now();
            seqattack::dqn::adam::clip_grad_norm_per_variable(&params, 10.0);
            let t4 = Instant::now();
            opt.step(&params);
            let t5 = Instant::now();
            if it >= 3 {
                for (k, d) in [t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4]
                    .iter()
                    .enumerate()
                {
                    tt[k] += d.as_secs_f64() * 1e3 / 20.0;
                }
            }
        }
        println!(
            "dueling {dueling}: targets {:.1} fwd {:.1} bwd {:.1} clip {:.1} adam {:.1} total {:.1} ms",
            tt[0],
            tt[1],
            tt[2],
            tt[3],
            tt[4],
            tt.iter().sum::<f64>()
        );
    }
}
