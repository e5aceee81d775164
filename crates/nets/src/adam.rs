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
        let step_size = self.lr / bc1;
        let inv_bc2_sqrt = 1.0 / bc2.sqrt();
        no_grad(|| {
            for ((p, m), v) in params.iter().zip(&mut self.m).zip(&mut self.v) {
                let g = p.grad();
                if !g.defined() {
                    continue;
                }
                let k = AdamStep {
                    beta1: self.beta1,
                    beta2: self.beta2,
                    eps: self.eps,
                    step_size,
                    inv_bc2_sqrt,
                };
                if !fused_cpu_step(p, &g, m, v, &k) {
                    tensor_step(p, &g, m, v, &k);
                }
            }
        });
    }
}

struct AdamStep {
    beta1: f64,
    beta2: f64,
    eps: f64,
    step_size: f64,
    inv_bc2_sqrt: f64,
}

/// The update in one pass over contiguous f32 CPU buffers (memory-bound: one pass instead of
/// the seven of the tensor version). Returns false when the tensors do not qualify.
fn fused_cpu_step(p: &Tensor, g: &Tensor, m: &Tensor, v: &Tensor, k: &AdamStep) -> bool {
    let ok = [p, g, m, v].iter().all(|t| {
        t.device() == tch::Device::Cpu && t.kind() == tch::Kind::Float && t.is_contiguous()
    });
    if !ok {
        return false;
    }
    let n = p.numel();
    // SAFETY: four distinct, contiguous f32 buffers of n elements (a parameter, its gradient
    // and the two moment tensors allocated for it); nothing else touches them during the step.
    let (ps, gs, ms, vs) = unsafe {
        (
            std::slice::from_raw_parts_mut(p.data_ptr() as *mut f32, n),
            std::slice::from_raw_parts(g.data_ptr() as *const f32, n),
            std::slice::from_raw_parts_mut(m.data_ptr() as *mut f32, n),
            std::slice::from_raw_parts_mut(v.data_ptr() as *mut f32, n),
        )
    };
    let (b1, b2, eps) = (k.beta1 as f32, k.beta2 as f32, k.eps as f32);
    let (step, inv) = (k.step_size as f32, k.inv_bc2_sqrt as f32);
    for (((p, &g), m), v) in ps.iter_mut().zip(gs).zip(ms.iter_mut()).zip(vs.iter_mut()) {
        *m = b1 * *m + (1.0 - b1) * g;
        *v = b2 * *v + (1.0 - b2) * g * g;
        *p -= step * *m / (v.sqrt() * inv + eps);
    }
    true
}

/// The same update with tensor operations (any device), in place as `torch.optim.Adam`.
fn tensor_step(p: &Tensor, g: &Tensor, m: &mut Tensor, v: &mut Tensor, k: &AdamStep) {
    let _ = m.lerp_(g, 1.0 - k.beta1);
    let _ = v.g_mul_scalar_(k.beta2);
    let _ = v.addcmul_(&(g * (1.0 - k.beta2)), g);
    // p ← p − step · m / (√v / √bc2 + eps), as p + m / d with d = −(…)/step.
    let mut d = v.sqrt();
    let _ = d.g_mul_scalar_(k.inv_bc2_sqrt);
    let _ = d.g_add_scalar_(k.eps);
    let _ = d.g_mul_scalar_(-1.0 / k.step_size);
    let _ = p.shallow_clone().addcdiv_(m, &d);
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
        let mut p = Tensor::from_slice(&[1.0f32, -2.0]).set_requires_grad(true);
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
    fn fused_and_tensor_updates_agree() {
        let _rng = seqattack_core::testing::torch_rng(None);
        let p1 = Tensor::randn([1000], (Kind::Float, tch::Device::Cpu));
        let g = Tensor::randn([1000], (Kind::Float, tch::Device::Cpu));
        let (m1, v1) = (g.abs() * 0.1, g.abs() * 0.01);
        let (p2, mut m2, mut v2) = (p1.copy(), m1.copy(), v1.copy());
        let k = AdamStep {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            step_size: 1e-3,
            inv_bc2_sqrt: 3.0,
        };
        assert!(fused_cpu_step(&p1, &g, &m1, &v1, &k));
        tensor_step(&p2, &g, &mut m2, &mut v2, &k);
        for (a, b) in [(&p1, &p2), (&m1, &m2), (&v1, &v2)] {
            let d = (a - b).abs().max().double_value(&[]);
            assert!(d < 1e-6, "max difference {d}");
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
