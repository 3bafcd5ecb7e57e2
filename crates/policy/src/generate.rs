//! Generation: a batch of policies stepped one sample at a time. [`rollout`] feeds back
//! each policy's own positions (the paper's autoregressive evaluation); [`Stepper`]
//! takes measured positions from a robot and returns position commands.

use std::ops::Deref;

use candle_core::Tensor;
use tvsyn_decoder::{StreamingDecoder, SynergyDecoder};

use crate::fused::LstmStep;
use crate::{Error, Model, ModelKind, Result};

/// B policies' recurrent state, decoders and position commands (model units), with the
/// model: borrowed (`&Model`) or shared (`Arc<Model>`, for a stepper that outlives the
/// caller's borrow).
struct Batch<M: Deref<Target = Model>> {
    model: M,
    tasks: Vec<Vec<f64>>,
    /// Each layer's packed parameters, step op and state (2, B, H).
    packed: Vec<Tensor>,
    steps: Vec<LstmStep>,
    state: Vec<Tensor>,
    decoders: Vec<StreamingDecoder>,
    /// Each policy's command, M values.
    commands: Vec<Vec<f64>>,
    output: Vec<Vec<f64>>,
}

impl<M: Deref<Target = Model>> Batch<M> {
    /// Resets every policy: initial LSTM state, empty activity history, command = start.
    fn new(shared: M, starts: &[Vec<f64>], tasks: &[Vec<f64>]) -> Result<Self> {
        let model: &Model = &shared;
        if starts.len() != tasks.len() || starts.is_empty() {
            return Err(Error::StartsAndTasks { starts: starts.len(), tasks: tasks.len() });
        }
        check_channels(model, starts)?;
        if let Some(t) = tasks.iter().find(|t| t.len() != model.config.task) {
            return Err(Error::TaskSignal { expected: model.config.task, got: t.len() });
        }
        let b = starts.len();
        let scale = model.config.position_scale;
        let commands: Vec<Vec<f64>> = starts.iter().map(|p| p.iter().map(|v| v * scale).collect()).collect();
        let packed = model.layers.iter().map(|l| l.packed()).collect::<Result<_>>()?;
        let state = model
            .layers
            .iter()
            .map(|l| l.initial_state_stacked(b, model.dtype, &model.device))
            .collect::<Result<_>>()?;
        let decoders = match (model.config.kind, model.synergies()) {
            (ModelKind::Proposed, Some(s)) => {
                let decoder = SynergyDecoder::new(s.clone())?;
                commands.iter().map(|p| StreamingDecoder::new(decoder.clone(), p)).collect()
            }
            _ => Vec::new(),
        };
        let steps = model.layers.iter().map(|_| LstmStep::new()).collect();
        Ok(Batch {
            model: shared,
            tasks: tasks.to_vec(),
            packed,
            steps,
            state,
            decoders,
            commands,
            output: vec![Vec::new(); b],
        })
    }

    /// One step from observed positions (model units): updates and returns the commands.
    fn advance(&mut self, observed: &[Vec<f64>]) -> Result<&[Vec<f64>]> {
        let model: &Model = &self.model;
        check_channels(model, observed)?;
        let b = observed.len();
        let input: Vec<f64> = observed
            .iter()
            .zip(&self.tasks)
            .flat_map(|(p, z)| p.iter().chain(z).copied().collect::<Vec<_>>())
            .collect();
        let mut x = Tensor::from_vec(input, (b, model.config.input_size()), &model.device)?.to_dtype(model.dtype)?;
        for (((layer, packed), op), state) in
            model.layers.iter().zip(&self.packed).zip(&self.steps).zip(self.state.iter_mut())
        {
            *state = layer.step(op, packed, &x, state)?;
            x = state.get(0)?;
        }
        let head = model.head_rows(&x)?;
        let rows: Vec<Vec<f64>> = head.to_dtype(candle_core::DType::F64)?.to_vec2()?;
        for (i, row) in rows.into_iter().enumerate() {
            if model.config.kind == ModelKind::Proposed {
                self.commands[i] = self.decoders[i].step(&row).to_vec();
            } else {
                for (c, d) in self.commands[i].iter_mut().zip(&row) {
                    *c += d;
                }
            }
            self.output[i] = row;
        }
        Ok(&self.commands)
    }
}

/// Refuses positions of another number of channels than the model's M.
fn check_channels(model: &Model, positions: &[Vec<f64>]) -> Result<()> {
    match positions.iter().find(|p| p.len() != model.config.m) {
        Some(p) => Err(Error::PositionChannels { expected: model.config.m, got: p.len(), values: p.len() }),
        None => Ok(()),
    }
}

/// Autoregressive generation from each start point (M values; metres for a pen) with its
/// task signal for `steps` steps, all in one batch. Returns each trajectory's
/// `steps + 1` positions, rows of M values, the start first.
pub fn rollout(model: &Model, starts: &[Vec<f64>], tasks: &[Vec<f64>], steps: usize) -> Result<Vec<Vec<f64>>> {
    let scale = model.config.position_scale;
    let mut batch = Batch::new(model, starts, tasks)?;
    let mut trajectories: Vec<Vec<f64>> = starts.to_vec();
    let mut current = batch.commands.clone();
    for _ in 0..steps {
        current = batch.advance(&current)?.to_vec();
        for (trajectory, p) in trajectories.iter_mut().zip(&current) {
            trajectory.extend(p.iter().map(|v| v / scale));
        }
    }
    Ok(trajectories)
}

/// One policy for a control loop: observe the measured pen position, get the next
/// position command; the current synergy activity is exposed for logging.
/// `M` is how it holds the model: `&Model`, or `Arc<Model>` where the stepper must own
/// its share (a Python object).
pub struct Stepper<M: Deref<Target = Model>> {
    batch: Batch<M>,
}

impl<M: Deref<Target = Model>> Stepper<M> {
    /// A policy writing the word of `task`, starting at `start` (M values; metres for a pen).
    pub fn new(model: M, start: &[f64], task: Vec<f64>) -> Result<Self> {
        Ok(Stepper { batch: Batch::new(model, &[start.to_vec()], &[task])? })
    }

    /// Takes the measured position and returns the next command (M values each).
    pub fn step(&mut self, measured: &[f64]) -> Result<Vec<f64>> {
        let scale = self.batch.model.config.position_scale;
        let command = &self.batch.advance(&[measured.iter().map(|v| v * scale).collect()])?[0];
        Ok(command.iter().map(|v| v / scale).collect())
    }

    /// The last activities (proposed) or displacements in model units (baselines).
    pub fn output(&self) -> &[f64] {
        &self.batch.output[0]
    }
}
