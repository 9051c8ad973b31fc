//! Advantages: generalized advantage estimation (Schulman et al. 2016) per
//! segment, bootstrapped from the value of each segment's final
//! observation unless its episode terminated; whitening.

use irl_core::nets::ValueNet;
use tch::{Kind, Tensor};

use super::batch::{Batch, to_vec};

/// Generalized advantage estimation over one segment.
/// `bootstrap` is V(s_T) after the last step (0 if the episode terminated).
/// Returns (advantages, value targets = advantages + values).
pub(crate) fn gae(rewards: &[f32], values: &[f32], bootstrap: f32, gamma: f64, lambda: f64) -> (Vec<f32>, Vec<f32>) {
    let n = rewards.len();
    let mut advantages = vec![0f32; n];
    let mut running = 0f64;
    let mut next_value = bootstrap as f64;
    for t in (0..n).rev() {
        let delta = rewards[t] as f64 + gamma * next_value - values[t] as f64;
        running = delta + gamma * lambda * running;
        advantages[t] = running as f32;
        next_value = values[t] as f64;
    }
    let returns = advantages.iter().zip(values).map(|(a, v)| a + v).collect();
    (advantages, returns)
}

/// GAE over every segment of `batch`: bootstraps from V(final observation)
/// unless the episode terminated. With λ = 1 the value targets are the
/// discounted returns (REINFORCE's). Returns (advantages, value targets).
pub(crate) fn batch_advantages(value: &ValueNet, batch: &Batch, rewards: &[f32], gamma: f64, lambda: f64) -> (Tensor, Tensor) {
    let (values, bootstrap) = tch::no_grad(|| (to_vec(&value.forward(&batch.obs)), to_vec(&value.forward(&batch.final_obs))));
    let mut advantages = Vec::with_capacity(batch.len());
    let mut returns = Vec::with_capacity(batch.len());
    for (i, span) in batch.spans.iter().enumerate() {
        let range = span.start..span.start + span.len;
        let boot = if span.terminated { 0.0 } else { bootstrap[i] };
        let (a, r) = gae(&rewards[range.clone()], &values[range], boot, gamma, lambda);
        advantages.extend(a);
        returns.extend(r);
    }
    let device = batch.obs.device();
    (Tensor::from_slice(&advantages).to_device(device), Tensor::from_slice(&returns).to_device(device))
}

/// Zero mean, unit variance (left alone for a single element).
pub(crate) fn whiten(x: &Tensor) -> Tensor {
    if x.numel() < 2 {
        return x.shallow_clone();
    }
    (x - x.mean(Kind::Float)) / (x.std(true) + 1e-8)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gae_on_a_three_step_trajectory() {
        // r = (1, 2, 3), V = (0.5, 1.0, 1.5), bootstrap V(s_3) = 2, γ = 0.9, λ = 0.8.
        // δ2 = 3 + 0.9*2 - 1.5 = 3.3
        // δ1 = 2 + 0.9*1.5 - 1.0 = 2.35
        // δ0 = 1 + 0.9*1.0 - 0.5 = 1.4
        // A2 = 3.3; A1 = 2.35 + 0.72*3.3 = 4.726; A0 = 1.4 + 0.72*4.726 = 4.80272
        let (a, r) = gae(&[1.0, 2.0, 3.0], &[0.5, 1.0, 1.5], 2.0, 0.9, 0.8);
        for (got, want) in a.iter().zip([4.80272f32, 4.726, 3.3]) {
            assert!((got - want).abs() < 1e-5, "{a:?}");
        }
        for (got, want) in r.iter().zip([5.30272f32, 5.726, 4.8]) {
            assert!((got - want).abs() < 1e-5, "{r:?}");
        }
        // Terminated: no bootstrap, and λ = 1 gives discounted return minus V.
        let (a, _) = gae(&[1.0, 1.0], &[0.0, 0.0], 0.0, 0.5, 1.0);
        assert_eq!(a, vec![1.5, 1.0]);
    }
}
