//! Training the learned pedestrian predictor: walkers' features to a few
//! futures with their probabilities, by the winner-takes-all loss of
//! multiple-hypothesis prediction (Rupprecht et al., "Learning in an
//! Uncertain World: Representing Ambiguity Through Multiple Hypotheses",
//! ICCV 2017; as in Cui et al., "Multimodal Trajectory Predictions for
//! Autonomous Driving using Deep Convolutional Networks", ICRA 2019):
//!
//! ```text
//! d_m   = mean over the points of |future_m(t) - truth(t)|   (ADE of future m)
//! m*    = argmin_m d_m
//! loss  = d_m* + ce_weight * CE(logits, m*) + spread_weight * mean_m d_m
//! ```
//!
//! so each future specialises on a share of the walkers, the logits learn
//! which share a walker belongs to, and the small `spread_weight` term
//! keeps every future near the data (else one never wins and stays where
//! it started). Targets are the true future's offsets in the walker's
//! frame, the features `planner_proc::predict::features`'s (this crate
//! takes them as numbers; `launch predictor-train` makes them).

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use common::nets::{PredictorNet, materialize, seeded_init, tensor2};

/// How the predictor is trained.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Settings {
    pub hidden: usize,
    /// Futures per walker.
    pub modes: usize,
    pub epochs: usize,
    pub batch: usize,
    pub lr: f64,
    /// The weight of the cross-entropy of the logits against the winner.
    pub ce_weight: f32,
    /// The weight of every future's error beside the winner's.
    pub spread_weight: f32,
    /// Initialisation and shuffling.
    pub seed: u64,
}

impl Default for Settings {
    fn default() -> Self {
        Self {
            hidden: 128,
            modes: 6,
            epochs: 30,
            batch: 256,
            lr: 1e-3,
            ce_weight: 0.5,
            spread_weight: 0.05,
            seed: 1,
        }
    }
}

/// A data set: `rows` walkers, each `inputs` features and `points`
/// target points (x, y in the walker's frame).
#[derive(Debug, Clone, Copy)]
pub struct Data<'a> {
    pub x: &'a [f32],
    pub y: &'a [f32],
    pub rows: usize,
    pub inputs: usize,
    pub points: usize,
}

impl Data<'_> {
    fn check(&self) {
        assert_eq!(self.x.len(), self.rows * self.inputs, "feature length");
        assert_eq!(self.y.len(), self.rows * 2 * self.points, "target length");
    }
}

/// The loss of `net` on a batch (`x`: `[B, inputs]`, `y`: `[B, 2 *
/// points]`), and its winner-takes-all error (metres, the winner's ADE).
fn loss(
    net: &PredictorNet,
    x: Tensor<2>,
    y: Tensor<2>,
    modes: usize,
    points: usize,
    settings: &Settings,
) -> (Tensor<1>, Tensor<1>) {
    let [b, _] = x.dims();
    let out = net.forward(x);
    let futures = out
        .clone()
        .narrow(1, 0, 2 * modes * points)
        .reshape([b, modes, points, 2]);
    let logits = out.narrow(1, 2 * modes * points, modes);
    let truth = y.reshape([b, 1, points, 2]);
    // Each future's ADE: [B, modes].
    let ade: Tensor<2> = (futures - truth)
        .square()
        .sum_dim(3)
        .add_scalar(1e-6)
        .sqrt()
        .mean_dim(2)
        .reshape([b, modes]);
    let best: Tensor<2, Int> = ade.clone().detach().argmin(1);
    let wta = ade.clone().gather(1, best.clone()).mean();
    let ce = log_softmax(logits, 1).gather(1, best).mean().neg();
    let total = wta.clone()
        + ce.mul_scalar(settings.ce_weight)
        + ade.mean().mul_scalar(settings.spread_weight);
    (total, wta)
}

/// Progress after each epoch: the epoch (from 1) and the mean
/// winner-takes-all error over it, m.
pub type Progress<'a> = &'a mut dyn FnMut(usize, f32);

/// Trains a predictor on `data`; returns it on the plain device.
pub fn train(data: &Data, settings: &Settings, progress: Progress) -> PredictorNet {
    data.check();
    let (modes, points) = (settings.modes, data.points);
    let outputs = modes * (2 * points + 1);
    let device = Device::flex().autodiff();
    let mut net = seeded_init(&device, Some(settings.seed), || {
        materialize(PredictorNet::new(
            data.inputs,
            settings.hidden,
            outputs,
            &device,
        ))
    });
    let mut optim = AdamConfig::new().init();
    let mut order: Vec<usize> = (0..data.rows).collect();
    let mut state = settings.seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
    let mut next = move || {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        state
    };
    let batch = settings.batch.max(1);
    let (mut xb, mut yb) = (Vec::new(), Vec::new());
    for epoch in 1..=settings.epochs {
        // Fisher-Yates, from the seed.
        for i in (1..order.len()).rev() {
            let j = (next() % (i as u64 + 1)) as usize;
            order.swap(i, j);
        }
        let (mut sum, mut count) = (0.0f64, 0usize);
        for chunk in order.chunks(batch) {
            xb.clear();
            yb.clear();
            for &r in chunk {
                xb.extend_from_slice(&data.x[r * data.inputs..(r + 1) * data.inputs]);
                yb.extend_from_slice(&data.y[r * 2 * points..(r + 1) * 2 * points]);
            }
            let n = chunk.len();
            let x = tensor2(&xb, n, data.inputs, &device);
            let y = tensor2(&yb, n, 2 * points, &device);
            let (total, wta) = loss(&net, x, y, modes, points, settings);
            sum += wta.into_scalar::<f32>() as f64 * n as f64;
            count += n;
            let grads = GradientsParams::from_grads(total.backward(), &net);
            net = optim.step(settings.lr, net, grads);
        }
        progress(epoch, (sum / count.max(1) as f64) as f32);
    }
    net.valid()
}

/// The mean winner-takes-all error of `net` on `data`, m.
pub fn error(net: &PredictorNet, data: &Data, settings: &Settings) -> f32 {
    data.check();
    if data.rows == 0 {
        return f32::NAN;
    }
    let device = Device::flex();
    let x = Tensor::from_data(
        TensorData::new(data.x.to_vec(), [data.rows, data.inputs]),
        &device,
    );
    let y = Tensor::from_data(
        TensorData::new(data.y.to_vec(), [data.rows, 2 * data.points]),
        &device,
    );
    loss(net, x, y, settings.modes, data.points, settings)
        .1
        .into_scalar()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Walkers that go one of two ways, left or right, at random (from
    /// the same features): one future cannot fit both, two can, and the
    /// probabilities split the difference.
    #[test]
    fn two_futures_learn_a_fork_that_one_cannot() {
        let (rows, points, inputs) = (512, 4, 3);
        let mut x = Vec::new();
        let mut y = Vec::new();
        for r in 0..rows {
            x.extend([1.0, 0.5, -0.5]);
            let side = if (r * 7919) % 13 < 6 { 1.0 } else { -1.0 };
            for k in 1..=points {
                y.extend([0.3 * k as f32, side * 0.2 * k as f32]);
            }
        }
        let data = Data {
            x: &x,
            y: &y,
            rows,
            inputs,
            points,
        };
        let fit = |modes: usize| {
            let settings = Settings {
                hidden: 16,
                modes,
                epochs: 60,
                batch: 64,
                lr: 5e-3,
                ..Settings::default()
            };
            let mut last = f32::NAN;
            let net = train(&data, &settings, &mut |_, e| last = e);
            let e = error(&net, &data, &settings);
            assert!((e - last).abs() < 0.1, "{e} {last}");
            (net, e)
        };
        let (_, one) = fit(1);
        let (two_net, two) = fit(2);
        // One future sits between the branches: about 0.5 m off on
        // average; two follow them.
        assert!(one > 0.3, "{one}");
        assert!(two < 0.1, "{two}");
        // Each branch's probability is near its share (6 of 13).
        let out = common::nets::to_vec(two_net.forward(tensor2(
            &[1.0, 0.5, -0.5],
            1,
            3,
            &Device::flex(),
        )));
        let logits = &out[2 * 2 * points..];
        let p = 1.0 / (1.0 + (logits[1] - logits[0]).exp());
        assert!((0.25..0.75).contains(&p), "{p}");
    }
}
