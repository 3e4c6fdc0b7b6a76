//! burn's gradients as the kernels' flat vector: the trainer's side of the model crate's
//! [`mirror`](dropj_model_wm::mirror), which needs burn's autodiff and so lives here, not in
//! the model crate.

use burn::module::{Module, Param};
use burn::prelude::*;
use burn::tensor::Gradients;
use dropj_kernels::Slot;
use dropj_model_wm::mirror::{MirrorError, ParamSource, read_with};

/// Each parameter's gradient in one backward pass's set.
struct Grads<'g>(&'g Gradients);

impl ParamSource for Grads<'_> {
    fn take<const D: usize>(
        &self,
        name: &str,
        param: &Param<Tensor<D>>,
    ) -> Result<Option<Tensor<D>>, MirrorError> {
        match param.val().grad(self.0) {
            Some(g) => Ok(Some(g)),
            None => Err(MirrorError::Param(format!(
                "{name}: burn has no gradient for it"
            ))),
        }
    }
}

/// burn's gradients of `module`'s weights in `grads`, as the kernels' flat vector.
pub fn read_grads<M: Module>(
    module: &M,
    grads: &Gradients,
    kernels: &[Slot],
) -> Result<Vec<f32>, MirrorError> {
    read_with(module, kernels, &Grads(grads))
}
