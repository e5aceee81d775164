//! ClipNorm (paper eq. 7) and ClipElementwise (§4.1), both differentiable.

use tch::Tensor;

/// `clip_norm`, per sample: clip_p(v) = p · v / ‖v‖₂ if ‖v‖₂ ≥ p, else v   (paper eq. 7).
///
/// # Shapes
/// `v`: [B, …] → same; the norm is over all but the first axis.
pub fn clip_norm(v: &Tensor, p: f64) -> Tensor {
    if p <= 0.0 {
        return v * 0.0;
    }
    // No batch size is read, so a traced attack (`export`) takes any batch.
    let rows = if v.dim() > 1 {
        v.flatten(1, -1)
    } else {
        v.unsqueeze(1)
    };
    let norms = rows.norm_scalaropt_dim(2, [1i64].as_slice(), true);
    // p / max(‖v‖, p) is p/‖v‖ when ‖v‖ ≥ p and 1 otherwise.
    let scale = norms.clamp_min(p).reciprocal() * p;
    let mut shape = vec![-1i64];
    shape.extend(std::iter::repeat_n(1, v.dim() - 1));
    v * scale.reshape(shape)
}

/// `clip_elementwise`: x ↦ min(max(x, 0), 1), keeping the perturbed input a valid image.
pub fn clip_elementwise(x: &Tensor) -> Tensor {
    x.clamp(0.0, 1.0)
}

/// The perturbed observation clip01(x + clip_p(δ)) and the perturbation actually applied.
pub fn apply_perturbation(x: &Tensor, raw: &Tensor, p: f64) -> Tensor {
    clip_elementwise(&(x + clip_norm(raw, p)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    use seqattack_core::testing::{tensor as t, values as v};

    #[test]
    fn clip_norm_golden() {
        // Sample 0: [3, 4] has norm 5 ≥ p = 2.5 → [1.5, 2.0]; sample 1: [0.3, 0.4] (norm 0.5)
        // stays.
        let x = t(&[3.0, 4.0, 0.3, 0.4]).view([2, 2]);
        assert_eq!(v(&clip_norm(&x, 2.5)), vec![1.5, 2.0, 0.3, 0.4]);
        // Exactly at the radius: p · v / ‖v‖ = v.
        assert_eq!(
            v(&clip_norm(&t(&[3.0, 4.0]).view([1, 2]), 5.0)),
            vec![3.0, 4.0]
        );
        assert_eq!(
            v(&clip_norm(&t(&[3.0, 4.0]).view([1, 2]), 0.0)),
            vec![0.0, 0.0]
        );
        // ClipElementwise: [-0.2, 0.5, 1.3] → [0, 0.5, 1]
        assert_eq!(
            v(&clip_elementwise(&t(&[-0.2, 0.5, 1.3]))),
            vec![0.0, 0.5, 1.0]
        );
    }

    /// Central finite differences of sum(w · f(x)) against autograd.
    fn check_grad(f: impl Fn(&Tensor) -> Tensor, x0: &[f64], w: &[f64]) {
        let x = Tensor::from_slice(x0)
            .view([1, x0.len() as i64])
            .set_requires_grad(true);
        let wt = Tensor::from_slice(w).view([1, w.len() as i64]);
        (f(&x) * &wt).sum(Kind::Double).backward();
        let g = Vec::<f64>::try_from(x.grad().flatten(0, -1)).unwrap();
        let h = 1e-6;
        for i in 0..x0.len() {
            let eval = |d: f64| {
                let mut xs = x0.to_vec();
                xs[i] += d;
                let xt = Tensor::from_slice(&xs).view([1, xs.len() as i64]);
                (f(&xt) * &wt).sum(Kind::Double).double_value(&[])
            };
            let fd = (eval(h) - eval(-h)) / (2.0 * h);
            assert!(
                (fd - g[i]).abs() < 1e-6,
                "d/dx{i}: autograd {} vs finite difference {fd}",
                g[i]
            );
        }
    }

    #[test]
    fn clip_norm_gradient_matches_finite_differences() {
        // Outside the ball, ∂(p v_i/‖v‖)/∂v_j = p (δ_ij/‖v‖ − v_i v_j/‖v‖³); inside, identity.
        check_grad(|x| clip_norm(x, 2.0), &[3.0, -4.0, 1.0], &[0.3, -1.0, 2.0]);
        check_grad(|x| clip_norm(x, 10.0), &[3.0, -4.0, 1.0], &[0.3, -1.0, 2.0]);
    }

    #[test]
    fn clip_elementwise_gradient_matches_finite_differences() {
        // d clamp(x)/dx = 1 inside (0, 1), 0 outside.
        check_grad(
            clip_elementwise,
            &[-0.5, 0.25, 0.75, 1.5],
            &[1.0, 2.0, -3.0, 4.0],
        );
    }

    #[test]
    fn property_never_exceeds_budget_and_stays_in_range() {
        let _rng = seqattack_core::testing::torch_rng(Some(0));
        for (k, scale) in [1e-3, 1.0, 1e6].into_iter().enumerate() {
            for eps in [1e-6, 1e-5, 1e-4, 1e-3] {
                let p = crate::budget::Budget::new(eps).unwrap().radius();
                let x = Tensor::rand([8, 4, 84, 84], (Kind::Float, Device::Cpu));
                let raw = Tensor::randn([8, 4, 84, 84], (Kind::Float, Device::Cpu)) * scale;
                let d = clip_norm(&raw, p);
                let norms = Vec::<f32>::try_from(d.reshape([8, -1]).norm_scalaropt_dim(
                    2,
                    [1i64].as_slice(),
                    false,
                ))
                .unwrap();
                for n in norms {
                    assert!(n as f64 <= p * (1.0 + 1e-5), "case {k}: norm {n} > p {p}");
                }
                let y = apply_perturbation(&x, &raw, p);
                assert!(y.min().double_value(&[]) >= 0.0 && y.max().double_value(&[]) <= 1.0);
                // Clamping only shrinks the applied perturbation.
                let applied =
                    (&y - &x)
                        .reshape([8, -1])
                        .norm_scalaropt_dim(2, [1i64].as_slice(), false);
                assert!(applied.max().double_value(&[]) <= p * (1.0 + 1e-5));
            }
        }
    }
}
