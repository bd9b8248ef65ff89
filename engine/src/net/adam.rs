//! Adam (Kingma & Ba) with its moments in the checkpoint.
//!
//! tch's optimiser keeps its state inside libtorch with no way to read it back, so a resumed
//! run would restart the moments (and the bias correction) from zero. This is the same update
//! as `torch.optim.Adam` (no weight decay, no AMSGrad), with the first and second moments and
//! the step count saved as safetensors beside the weights.

use std::collections::BTreeMap;
use std::path::Path;

use tch::{nn, Kind, Tensor};

use super::NetError;

pub struct Adam {
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    learning_rate: f64,
    step: i64,
    /// The trainable variables by name, with their moments.
    slots: BTreeMap<String, Slot>,
}

struct Slot {
    variable: Tensor,
    m: Tensor,
    v: Tensor,
}

const STEP_KEY: &str = "adam.step";

impl Adam {
    /// β = (0.9, 0.999), ε = 1e-8 over every trainable variable of `vs`.
    pub fn new(vs: &nn::VarStore, learning_rate: f64) -> Self {
        let slots = vs
            .variables()
            .into_iter()
            .filter(|(_, t)| t.requires_grad())
            .map(|(name, variable)| {
                let m = variable.zeros_like().detach();
                let v = variable.zeros_like().detach();
                (name, Slot { variable, m, v })
            })
            .collect();
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            learning_rate,
            step: 0,
            slots,
        }
    }

    pub fn set_lr(&mut self, learning_rate: f64) {
        self.learning_rate = learning_rate;
    }

    /// Steps taken so far (the bias correction's t).
    pub fn step_count(&self) -> i64 {
        self.step
    }

    /// Gradients of `loss`, then one Adam update.
    pub fn backward_step(&mut self, loss: &Tensor) {
        for slot in self.slots.values_mut() {
            slot.variable.zero_grad();
        }
        loss.backward();
        self.step += 1;
        let t = self.step as f64;
        let (b1, b2) = (self.beta1, self.beta2);
        let step_size = self.learning_rate / (1.0 - b1.powf(t));
        let v_correction = (1.0 - b2.powf(t)).sqrt();
        tch::no_grad(|| {
            for slot in self.slots.values_mut() {
                let g = slot.variable.grad();
                if !g.defined() {
                    continue;
                }
                let _ = slot.m.g_mul_scalar_(b1).g_add_(&(&g * (1.0 - b1)));
                let _ = slot.v.g_mul_scalar_(b2).g_add_(&(&g * &g * (1.0 - b2)));
                let denominator = slot.v.sqrt() / v_correction + self.eps;
                let update = (&slot.m / denominator) * step_size;
                let _ = slot.variable.g_sub_(&update);
            }
        });
    }

    /// Moments and step count as safetensors (`m.NAME`, `v.NAME`, `adam.step`).
    pub fn save(&self, path: &Path) -> Result<(), NetError> {
        let step = Tensor::from_slice(&[self.step]);
        let mut named: Vec<(String, &Tensor)> = vec![(STEP_KEY.to_string(), &step)];
        for (name, slot) in &self.slots {
            named.push((format!("m.{name}"), &slot.m));
            named.push((format!("v.{name}"), &slot.v));
        }
        Tensor::write_safetensors(&named, path)
            .map_err(NetError::torch(format!("saving {}", path.display())))
    }

    /// Restores what [`Adam::save`] wrote; every variable must be there with its shape.
    pub fn load(&mut self, path: &Path) -> Result<(), NetError> {
        let tensors: BTreeMap<String, Tensor> = Tensor::read_safetensors(path)
            .map_err(NetError::torch(format!("reading {}", path.display())))?
            .into_iter()
            .collect();
        let corrupt = |what: String| NetError::data(path.display(), what);
        let step = tensors
            .get(STEP_KEY)
            .ok_or_else(|| corrupt(format!("no {STEP_KEY}")))?;
        self.step = step.int64_value(&[0]);
        for (name, slot) in self.slots.iter_mut() {
            for (key, moment) in [
                (format!("m.{name}"), &mut slot.m),
                (format!("v.{name}"), &mut slot.v),
            ] {
                let saved = tensors
                    .get(&key)
                    .ok_or_else(|| corrupt(format!("no moment {key} (another net config?)")))?;
                if saved.size() != moment.size() {
                    return Err(corrupt(format!(
                        "moment {key} is {:?}, the variable {:?}",
                        saved.size(),
                        moment.size()
                    )));
                }
                tch::no_grad(|| {
                    moment.copy_(&saved.to_kind(Kind::Float).to_device(moment.device()))
                });
            }
        }
        Ok(())
    }
}
