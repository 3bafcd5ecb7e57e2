//! The three models: an LSTM stack and a linear head; the proposed one decodes
//! softplus activities through the fixed synergies, the baselines emit displacements.

use candle_core::{DType, Device, Tensor, Var};
use tvsyn_rng::Rng;
use tvsyn_synergy::Synergies;

use crate::fused::Order;
use crate::integral::CausalIntegral;
use crate::lstm::{uniform_var, LstmLayer};
use crate::product::ordered_matmul;
use crate::softplus::softplus;
use crate::{Error, ModelConfig, ModelKind, Result};

/// A model's parameters (and, for the proposed one, its fixed synergies).
pub struct Model {
    pub config: ModelConfig,
    pub layers: Vec<LstmLayer>,
    pub w_out: Var,
    pub b_out: Var,
    /// Head output -> positions relative to the anchor: the fixed synergy decoder and
    /// the integration (proposed), or the integration of displacements (baselines).
    integral: CausalIntegral,
    synergies: Option<Synergies>,
    pub dtype: DType,
    pub device: Device,
}

/// What a forward pass produces: positions p^[1..=T] (B, T, M) and the head's output
/// (activities for the proposed model, displacements for the baselines), both in model units.
pub struct Forward {
    pub positions: Tensor,
    pub output: Tensor,
}

impl Model {
    /// A new model with every parameter drawn from `seed` in a fixed order.
    pub fn new(
        config: ModelConfig,
        synergies: Option<Synergies>,
        seed: u64,
        dtype: DType,
        device: &Device,
    ) -> Result<Self> {
        config.validate()?;
        if config.kind == ModelKind::Proposed {
            let s = synergies.as_ref().ok_or(Error::NoSynergies)?;
            if s.channels() != 2 * config.m || s.n() != config.n || s.k() != config.k {
                return Err(Error::SynergyShape {
                    n: s.n(),
                    k: s.k(),
                    channels: s.channels(),
                    expected_n: config.n,
                    expected_k: config.k,
                    expected_channels: 2 * config.m,
                });
            }
        }
        let mut rng = Rng::new(seed);
        let mut layers = Vec::with_capacity(config.layers);
        for l in 0..config.layers {
            let input = if l == 0 { config.input_size() } else { config.hidden };
            layers.push(LstmLayer::new(&mut rng, input, config.hidden, config.learnable_state, dtype, device)?);
        }
        let bound = 1.0 / (config.hidden as f64).sqrt();
        let w_out = uniform_var(&mut rng, &[config.hidden, config.output_size()], bound, dtype, device)?;
        let b_out = uniform_var(&mut rng, &[config.output_size()], bound, dtype, device)?;
        let integral = match (&synergies, config.kind) {
            (Some(s), ModelKind::Proposed) => CausalIntegral::of_synergies(s),
            _ => CausalIntegral::running_sum(config.m),
        };
        let synergies = if config.kind == ModelKind::Proposed { synergies } else { None };
        Ok(Model { config, layers, w_out, b_out, integral, synergies, dtype, device: device.clone() })
    }

    pub fn synergies(&self) -> Option<&Synergies> {
        self.synergies.as_ref()
    }

    /// Every trainable variable with a stable name, in a fixed order.
    pub fn named_vars(&self) -> Vec<(String, &Var)> {
        let mut out = Vec::new();
        for (l, layer) in self.layers.iter().enumerate() {
            for (name, v) in layer.vars() {
                out.push((format!("lstm.{l}.{name}"), v));
            }
        }
        out.push(("head.weight".to_string(), &self.w_out));
        out.push(("head.bias".to_string(), &self.b_out));
        out
    }

    /// The trainable variables by their [`named_vars`](Self::named_vars) names, as a
    /// `candle_nn::VarMap`: the same variables, so an optimiser built from
    /// `var_map().all_vars()` trains this model. (A checkpoint holds them under
    /// `param.<name>`: `VarBuilder::from_buffered_safetensors(..).pp("param")` reads them.)
    pub fn var_map(&self) -> candle_nn::VarMap {
        let map = candle_nn::VarMap::new();
        map.data()
            .lock()
            .expect("a new map is not poisoned")
            .extend(self.named_vars().into_iter().map(|(name, var)| (name, var.clone())));
        map
    }

    pub fn parameter_count(&self) -> usize {
        self.named_vars().iter().map(|(_, v)| v.as_tensor().elem_count()).sum()
    }

    /// The head's output for LSTM features (B, T, H) -> (B, T, out): activities
    /// (softplus(. + offset)) or displacements.
    pub fn head(&self, features: &Tensor) -> Result<Tensor> {
        let (b, t, h) = features.dims3()?;
        let rows = self.head_rows(&features.contiguous()?.reshape((b * t, h))?)?;
        Ok(rows.reshape((b, t, self.config.output_size()))?)
    }

    /// The head on rows of features (R, H) -> (R, out), the product in a fixed order.
    pub(crate) fn head_rows(&self, features: &Tensor) -> Result<Tensor> {
        let y = ordered_matmul(features, self.w_out.as_tensor())?.broadcast_add(self.b_out.as_tensor())?;
        Ok(match self.config.kind {
            ModelKind::Proposed => softplus(&(y + self.config.offset)?)?,
            _ => y,
        })
    }

    /// Positions relative to the anchor (B, T, M) of head outputs (B, T, out): activities
    /// convolved with the synergies, phi^-1 and summed; or displacements summed.
    pub fn integrate(&self, output: &Tensor) -> Result<Tensor> {
        Ok(self.integral.apply(output)?)
    }

    /// Teacher-forced forward: `inputs` (B, T, I) in model units, `p0` (B, M) the
    /// positions the predictions are anchored at.
    pub fn forward(&self, inputs: &Tensor, p0: &Tensor) -> Result<Forward> {
        // The layers work time-major (each step's rows are then contiguous); the last
        // writes its outputs batch by batch, as the head takes them.
        let mut features = inputs.transpose(0, 1)?.contiguous()?;
        for (l, layer) in self.layers.iter().enumerate() {
            let order = if l + 1 == self.layers.len() { Order::BatchMajor } else { Order::TimeMajor };
            features = layer.forward_sequence(&features, l > 0, order)?;
        }
        self.finish(&features, p0)
    }

    /// The same through the plain per-step LSTM (the oracle of the fused one).
    #[cfg(test)]
    pub fn forward_plain(&self, inputs: &Tensor, p0: &Tensor) -> Result<Forward> {
        let steps = inputs.dims3()?.1;
        let mut features: Vec<Tensor> =
            (0..steps).map(|t| inputs.narrow(1, t, 1)?.squeeze(1)).collect::<candle_core::Result<_>>()?;
        for layer in &self.layers {
            features = layer.forward_steps(&features)?;
        }
        self.finish(&Tensor::stack(&features, 1)?, p0)
    }

    /// The head, the decoder (or the displacements) and the integration from p0, for
    /// features (B, T, H) from the last LSTM layer.
    pub fn finish(&self, features: &Tensor, p0: &Tensor) -> Result<Forward> {
        let output = self.head(features)?;
        let positions = self.integrate(&output)?.broadcast_add(&p0.unsqueeze(1)?)?;
        Ok(Forward { positions, output })
    }

    /// Loss = mean squared position error + alpha * mean activity, over the entries
    /// `mask` (B, T) marks (all when `None`).
    pub fn loss(&self, forward: &Forward, targets: &Tensor, mask: Option<&Tensor>) -> Result<Tensor> {
        let sq = (&forward.positions - targets)?.sqr()?;
        let m = self.config.m as f64;
        let mse = match mask {
            None => sq.mean_all()?,
            Some(mask) => {
                let weighted = sq.broadcast_mul(&mask.unsqueeze(2)?)?.sum_all()?;
                (weighted / (mask.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()? * m))?
            }
        };
        if self.config.kind != ModelKind::Proposed || self.config.alpha == 0.0 {
            return Ok(mse);
        }
        let activity = match mask {
            None => forward.output.mean_all()?,
            Some(mask) => {
                let n = self.config.n as f64;
                let total = forward.output.broadcast_mul(&mask.unsqueeze(2)?)?.sum_all()?;
                (total / (mask.sum_all()?.to_dtype(DType::F64)?.to_scalar::<f64>()? * n))?
            }
        };
        Ok((mse + (activity * self.config.alpha)?)?)
    }
}

/// candle's `Module`: the teacher-forced positions (B, T, M) for inputs (B, T, I) in model
/// units, anchored at each sequence's first input position, as a [`TrainingSet`](crate::TrainingSet)
/// anchors them ([`Model::forward`] takes the anchors apart).
impl candle_nn::Module for Model {
    fn forward(&self, inputs: &Tensor) -> candle_core::Result<Tensor> {
        let p0 = inputs.narrow(1, 0, 1)?.squeeze(1)?.narrow(1, 0, self.config.m)?;
        Model::forward(self, inputs, &p0).map(|f| f.positions).map_err(candle_core::Error::wrap)
    }
}
