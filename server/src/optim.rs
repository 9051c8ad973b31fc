//! Adam (Kingma & Ba 2015) over a VarStore's trainable variables, as
//! libtorch's C++ `torch::optim::Adam` computes it (L2 weight decay added to
//! the gradient, bias corrections per parameter), with one difference: its
//! moments can be saved and restored, which checkpoints need and tch's
//! `nn::Optimizer` does not offer.
//!
//! The moments of all parameters live in one flat tensor each, so that a
//! step in which every parameter has a gradient and the same step count
//! (the usual case) is a dozen tensor operations over the whole network
//! instead of a dozen per parameter: at SAC's 64 x 64 sizes the
//! per-operation overhead, not the arithmetic, is what an update costs.

use tch::{Tensor, nn};

use crate::checkpoint::{CheckpointError, State};

/// Adam's constants; the defaults are PyTorch's.
#[derive(Clone, Copy, Debug)]
pub(crate) struct AdamConfig {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    /// L2 penalty added to each gradient (PyTorch's `weight_decay`).
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

struct Param {
    name: String,
    value: Tensor,
    /// Views into [`Adam::exp_avg`] and [`Adam::exp_avg_sq`].
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
    /// Steps taken on this parameter (it may have had no gradient in some).
    steps: i64,
}

pub(crate) struct Adam {
    params: Vec<Param>,
    /// Every parameter's first and second moments, flattened in order.
    exp_avg: Tensor,
    exp_avg_sq: Tensor,
    /// Each parameter's element count, in order.
    sizes: Vec<i64>,
    lr: f64,
    config: AdamConfig,
}

impl Adam {
    /// Adam with PyTorch's defaults.
    pub(crate) fn new(vs: &nn::VarStore, lr: f64) -> Self {
        Self::with_config(vs, lr, AdamConfig::default())
    }

    /// Over every trainable variable of `vs` at this moment, in name order
    /// (so saved moments find their parameter again).
    pub(crate) fn with_config(vs: &nn::VarStore, lr: f64, config: AdamConfig) -> Self {
        let mut named: Vec<(String, Tensor)> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let sizes: Vec<i64> = named.iter().map(|(_, t)| t.numel() as i64).collect();
        let flat = || Tensor::zeros([sizes.iter().sum::<i64>()], (tch::Kind::Float, vs.device()));
        let (exp_avg, exp_avg_sq) = (flat(), flat());
        let mut offset = 0;
        let params = named
            .into_iter()
            .map(|(name, value)| {
                let (len, shape) = (value.numel() as i64, value.size());
                let view = |flat: &Tensor| flat.narrow(0, offset, len).view(shape.as_slice());
                let param = Param { exp_avg: view(&exp_avg), exp_avg_sq: view(&exp_avg_sq), name, value, steps: 0 };
                offset += len;
                param
            })
            .collect();
        Self { params, exp_avg, exp_avg_sq, sizes, lr, config }
    }

    pub(crate) fn set_lr(&mut self, lr: f64) {
        self.lr = lr;
    }

    pub(crate) fn zero_grad(&mut self) {
        for p in &self.params {
            let mut grad = p.value.grad();
            if grad.defined() {
                let _ = grad.detach_();
                let _ = grad.zero_();
            }
        }
    }

    /// Scales all gradients together so their joint L2 norm is at most `max`.
    pub(crate) fn clip_grad_norm(&mut self, max: f64) {
        tch::no_grad(|| {
            let norms: Vec<Tensor> = self.params.iter().map(|p| p.value.grad()).filter(Tensor::defined).map(|g| g.norm()).collect();
            if norms.is_empty() {
                return;
            }
            let total = Tensor::stack(&norms, 0).norm().double_value(&[]);
            let coef = max / (total + 1e-6);
            if coef < 1.0 {
                for p in &self.params {
                    let mut grad = p.value.grad();
                    if grad.defined() {
                        let _ = grad.g_mul_scalar_(coef);
                    }
                }
            }
        })
    }

    /// zero_grad, backward, step.
    pub(crate) fn backward_step(&mut self, loss: &Tensor) {
        self.zero_grad();
        loss.backward();
        self.step();
    }

    pub(crate) fn step(&mut self) {
        let grads: Vec<Tensor> = self.params.iter().map(|p| p.value.grad()).collect();
        let in_step = |p: &Param| p.steps == self.params[0].steps;
        if self.config.weight_decay == 0.0 && grads.iter().all(Tensor::defined) && self.params.iter().all(in_step) {
            self.flat_step(&grads);
        } else {
            self.per_parameter_step(&grads);
        }
    }

    /// One step over the flat moments, every parameter having a gradient.
    fn flat_step(&mut self, grads: &[Tensor]) {
        if grads.is_empty() {
            return;
        }
        tch::no_grad(|| {
            let grad = Tensor::cat(&grads.iter().map(|g| g.reshape([-1])).collect::<Vec<_>>(), 0);
            let steps = self.params[0].steps + 1;
            self.params.iter_mut().for_each(|p| p.steps = steps);
            let step = self.moments_step(&self.exp_avg, &self.exp_avg_sq, &grad, steps);
            for (p, delta) in self.params.iter().zip(step.split_with_sizes(&self.sizes, 0)) {
                let _ = p.value.shallow_clone().g_add_(&delta.view(p.value.size().as_slice()));
            }
        })
    }

    /// One step parameter by parameter: those without a gradient are left
    /// as they are (their step counts too), and weight decay is added.
    fn per_parameter_step(&mut self, grads: &[Tensor]) {
        tch::no_grad(|| {
            for (i, grad) in grads.iter().enumerate() {
                if !grad.defined() {
                    continue;
                }
                let p = &self.params[i];
                let weight_decay = self.config.weight_decay;
                let grad = if weight_decay != 0.0 { grad + &p.value * weight_decay } else { grad.shallow_clone() };
                let steps = p.steps + 1;
                let step = self.moments_step(&p.exp_avg, &p.exp_avg_sq, &grad, steps);
                let _ = p.value.shallow_clone().g_add_(&step);
                self.params[i].steps = steps;
            }
        })
    }

    /// Adam's arithmetic, flat or for one parameter: updates the moments
    /// in place with `grad` and returns the change to add to the values at
    /// step `steps` (bias-corrected).
    fn moments_step(&self, exp_avg: &Tensor, exp_avg_sq: &Tensor, grad: &Tensor, steps: i64) -> Tensor {
        let AdamConfig { beta1, beta2, eps, .. } = self.config;
        let _ = exp_avg.shallow_clone().lerp_(grad, 1.0 - beta1);
        let _ = exp_avg_sq.shallow_clone().g_mul_scalar_(beta2).addcmul_(&(grad * (1.0 - beta2)), grad);
        let bias_correction1 = 1.0 - beta1.powf(steps as f64);
        let bias_correction2 = 1.0 - beta2.powf(steps as f64);
        let mut denom = exp_avg_sq.sqrt();
        let _ = denom.g_div_scalar_(bias_correction2.sqrt()).g_add_scalar_(eps);
        (exp_avg / denom) * (-self.lr / bias_correction1)
    }

    /// The moments and step counts, under `prefix`.
    pub(crate) fn save_state(&self, prefix: &str, state: &mut State) {
        for p in &self.params {
            state.put_tensor(format!("{prefix}{}.exp_avg", p.name), &p.exp_avg);
            state.put_tensor(format!("{prefix}{}.exp_avg_sq", p.name), &p.exp_avg_sq);
        }
        let steps: Vec<(&str, i64)> = self.params.iter().map(|p| (p.name.as_str(), p.steps)).collect();
        state.put(format!("{prefix}steps"), &steps);
        state.put(format!("{prefix}lr"), &self.lr);
    }

    pub(crate) fn load_state(&mut self, prefix: &str, state: &State) -> Result<(), CheckpointError> {
        let steps: Vec<(String, i64)> = state.get(&format!("{prefix}steps"))?;
        if steps.len() != self.params.len() || steps.iter().zip(&self.params).any(|((name, _), p)| *name != p.name) {
            return Err(CheckpointError::Payload(format!("{prefix}: the checkpoint's optimizer covers other parameters than the job's")));
        }
        for (p, (_, n)) in self.params.iter_mut().zip(steps) {
            state.copy_tensor(&format!("{prefix}{}.exp_avg", p.name), &p.exp_avg)?;
            state.copy_tensor(&format!("{prefix}{}.exp_avg_sq", p.name), &p.exp_avg_sq)?;
            p.steps = n;
        }
        self.lr = state.get(&format!("{prefix}lr"))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::nn::{Module, OptimizerConfig};
    use tch::{Device, Kind};

    /// A small regression net, identically initialized for both optimizers
    /// (from its own generator, as every network of the server is).
    fn net(seed: u64) -> (nn::VarStore, nn::Sequential) {
        use rand::SeedableRng;
        let vs = nn::VarStore::new(Device::Cpu);
        let mut rng = rand_pcg::Pcg64::seed_from_u64(seed);
        let net = irl_core::nets::mlp(&vs.root(), 3, &[8], 1, irl_core::nets::Activation::Tanh, 1.0, &mut rng);
        (vs, net)
    }

    fn loss(net: &nn::Sequential) -> Tensor {
        let x = Tensor::from_slice(&[0.5f32, -1.0, 2.0, 1.5, 0.0, -0.5]).view([2, 3]);
        let y = Tensor::from_slice(&[1.0f32, -2.0]).view([2, 1]);
        (net.forward(&x) - y).square().mean(Kind::Float)
    }

    fn flat(vs: &nn::VarStore) -> Vec<f32> {
        let mut vars: Vec<_> = vs.variables().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        vars.iter().flat_map(|(_, t)| Vec::<f32>::try_from(t.view([-1])).unwrap()).collect()
    }

    #[test]
    fn matches_libtorch_adam_with_weight_decay_and_clipping() {
        let (vs_ref, net_ref) = net(3);
        let (vs, net_ours) = net(3);
        let mut reference = nn::Adam { wd: 0.01, ..Default::default() }.build(&vs_ref, 0.01).unwrap();
        let mut ours = Adam::with_config(&vs, 0.01, AdamConfig { weight_decay: 0.01, ..Default::default() });
        for _ in 0..50 {
            reference.zero_grad();
            loss(&net_ref).backward();
            reference.clip_grad_norm(0.5);
            reference.step();
            ours.zero_grad();
            loss(&net_ours).backward();
            ours.clip_grad_norm(0.5);
            ours.step();
        }
        let worst = flat(&vs_ref).iter().zip(flat(&vs)).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-5, "largest difference {worst}");
        assert!(loss(&net_ours).double_value(&[]) < 0.05);
    }

    #[test]
    fn the_flat_step_matches_libtorch_adam() {
        let (vs_ref, net_ref) = net(4);
        let (vs, net_ours) = net(4);
        let mut reference = nn::Adam::default().build(&vs_ref, 0.01).unwrap();
        let mut ours = Adam::new(&vs, 0.01);
        for _ in 0..50 {
            reference.backward_step(&loss(&net_ref));
            ours.backward_step(&loss(&net_ours));
        }
        let worst = flat(&vs_ref).iter().zip(flat(&vs)).map(|(a, b)| (a - b).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-5, "largest difference {worst}");
    }

    #[test]
    fn a_parameter_without_a_gradient_keeps_its_own_step_count() {
        // The second layer is out of the loss for the first 5 steps: it
        // must then start its bias corrections at step 1, as libtorch's do.
        let vs = nn::VarStore::new(Device::Cpu);
        let vs_ref = nn::VarStore::new(Device::Cpu);
        let make = |vs: &nn::VarStore| {
            let a = vs.root().var("a", &[2], nn::Init::Const(1.0));
            let b = vs.root().var("b", &[2], nn::Init::Const(-1.0));
            (a, b)
        };
        let ((a, b), (a_ref, b_ref)) = (make(&vs), make(&vs_ref));
        let mut ours = Adam::new(&vs, 0.1);
        let mut reference = nn::Adam::default().build(&vs_ref, 0.1).unwrap();
        let loss = |a: &Tensor, b: &Tensor, both: bool| {
            let l = (a * 3.0).square().sum(Kind::Float);
            if both { l + (b * 2.0 - 1.0).square().sum(Kind::Float) } else { l }
        };
        for i in 0..10 {
            ours.backward_step(&loss(&a, &b, i >= 5));
            reference.backward_step(&loss(&a_ref, &b_ref, i >= 5));
        }
        let worst = flat(&vs_ref).iter().zip(flat(&vs)).map(|(x, y)| (x - y).abs()).fold(0f32, f32::max);
        assert!(worst < 1e-6, "largest difference {worst}");
    }

    #[test]
    fn restored_moments_continue_exactly() {
        let (vs_a, net_a) = net(5);
        let mut a = Adam::new(&vs_a, 0.01);
        for _ in 0..10 {
            a.backward_step(&loss(&net_a));
        }
        let mut state = State::new();
        state.put_vars("net.", &vs_a);
        a.save_state("adam.", &mut state);
        let state = State::from_bytes(&state.to_bytes()).unwrap();
        let (vs_b, net_b) = net(99);
        state.load_vars("net.", &vs_b).unwrap();
        let mut b = Adam::new(&vs_b, 0.5);
        b.load_state("adam.", &state).unwrap();
        for _ in 0..10 {
            a.backward_step(&loss(&net_a));
            b.backward_step(&loss(&net_b));
        }
        assert_eq!(flat(&vs_a), flat(&vs_b));
    }
}
