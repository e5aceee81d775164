//! Adam (Kingma & Ba), written out so its moments are part of a checkpoint and a resumed run
//! continues bit for bit. Same update as `torch.optim.Adam`.

use tch::{Tensor, no_grad};

pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// Updates taken so far.
    pub step: i64,
    pub m: Vec<Tensor>,
    pub v: Vec<Tensor>,
}

impl Adam {
    pub fn new(params: &[Tensor], lr: f64, eps: f64) -> Self {
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps,
            step: 0,
            m: params.iter().map(|p| p.zeros_like()).collect(),
            v: params.iter().map(|p| p.zeros_like()).collect(),
        }
    }

    /// One update from the parameters' `.grad()`.
    pub fn step(&mut self, params: &[Tensor]) {
        self.step += 1;
        let bc1 = 1.0 - self.beta1.powi(self.step as i32);
        let bc2 = 1.0 - self.beta2.powi(self.step as i32);
        no_grad(|| {
            for ((p, m), v) in params.iter().zip(&mut self.m).zip(&mut self.v) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                *m = &*m * self.beta1 + &g * (1.0 - self.beta1);
                *v = &*v * self.beta2 + &g * &g * (1.0 - self.beta2);
                let denom = v.sqrt() / bc2.sqrt() + self.eps;
                let upd = &*m / denom * (self.lr / bc1);
                let _ = p.shallow_clone().g_sub_(&upd);
            }
        });
    }
}

/// baselines' gradient clipping: each variable's gradient scaled to norm ≤ `max_norm`
/// (`tf.clip_by_norm` per variable in `deepq/build_graph.py`).
pub fn clip_grad_norm_per_variable(params: &[Tensor], max_norm: f64) {
    no_grad(|| {
        for p in params {
            let g = p.grad();
            if !g.defined() {
                continue;
            }
            let n = g.norm().double_value(&[]);
            if n > max_norm {
                let _ = g.shallow_clone().g_mul_scalar_(max_norm / n);
            }
        }
    });
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Kind;

    #[test]
    fn first_steps_match_torch_adam() {
        // torch: p = tensor([1., -2.]); Adam([p], lr=0.1); loss = (p**2).sum() twice
        // step 1: g = [2, -4] -> p = [0.9, -1.9]
        // step 2: g = [1.8, -3.8], m = [0.36, -0.74], v = [0.007236, 0.030424]
        //         -> p = [0.80041223, -1.80016649]
        let p = Tensor::from_slice(&[1.0f32, -2.0]).set_requires_grad(true);
        let params = vec![p.shallow_clone()];
        let mut opt = Adam::new(&params, 0.1, 1e-8);
        for want in [[0.9f32, -1.9], [0.800_412_2, -1.800_166_5]] {
            p.zero_grad();
            (&p * &p).sum(Kind::Float).backward();
            opt.step(&params);
            let got = Vec::<f32>::try_from(&p).unwrap();
            for (a, b) in got.iter().zip(want) {
                assert!((a - b).abs() < 1e-5, "{got:?} vs {want:?}");
            }
        }
    }

    #[test]
    fn clipping_is_per_variable() {
        let a = Tensor::from_slice(&[3.0f32, 4.0]).set_requires_grad(true); // grad norm 10
        let b = Tensor::from_slice(&[0.1f32]).set_requires_grad(true);
        ((&a * &a).sum(Kind::Float) + (&b * 1.0).sum(Kind::Float)).backward();
        clip_grad_norm_per_variable(&[a.shallow_clone(), b.shallow_clone()], 5.0);
        let ga = Vec::<f32>::try_from(a.grad()).unwrap(); // [6, 8] norm 10 -> [3, 4]
        assert!(
            (ga[0] - 3.0).abs() < 1e-6 && (ga[1] - 4.0).abs() < 1e-6,
            "{ga:?}"
        );
        assert_eq!(Vec::<f32>::try_from(b.grad()).unwrap(), vec![1.0]);
    }
}
