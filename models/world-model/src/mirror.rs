//! The burn modules and `dropj-kernels` are one network, read off the modules mechanically:
//! the kernels' specs come from the burn layers themselves ([`vae_spec`], [`mdn_spec`]: kernel
//! sizes, strides, paddings, channel counts and the VAE's KL floor as the built `Vae` carries
//! it), and the flat parameter table is burn's own list of parameters, found by visiting the
//! module ([`param_table`], a `burn::module::ModuleVisitor`; names are the module paths,
//! `encoder.0.weight`). Copying weights and gradients either way checks that the kernels' slots
//! are exactly that table (same names, shapes and order), so a layer added to one side and not
//! the other is an error naming the tensor, never a silent mis-copy.
//!
//! The parity tests (`services/world-model/tests/parity.rs`) compare losses and gradients of both sides for every
//! preset's topology.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::{Conv2d, ConvTranspose2d};
use burn::prelude::*;
use dropj_kernels::Slot;
use dropj_kernels::mdn::MdnSpec;
use dropj_kernels::vae::{ConvLayer, VaeSpec};

use crate::mdn::MdnRnn;
use crate::model::read_vec_n;
use crate::vae::Vae;

/// The kernels and a burn module do not describe the same network.
#[derive(Debug, thiserror::Error)]
pub enum MirrorError {
    /// A parameter is missing, extra, or has another shape; or a layer has a setting the
    /// kernels do not implement.
    #[error("parameter {0}")]
    Param(String),
    /// Reading a tensor back to the host failed.
    #[error("reading {name}: {why}")]
    Read {
        /// The parameter.
        name: String,
        /// The cause.
        why: String,
    },
}

fn refuse(what: String) -> MirrorError {
    MirrorError::Param(format!(
        "{what}; train this architecture with --engine burn"
    ))
}

fn square(what: &str, [a, b]: [usize; 2]) -> Result<usize, String> {
    if a == b {
        Ok(a)
    } else {
        Err(format!("{what} {a}×{b} is not square"))
    }
}

fn conv_layer(i: usize, c: &Conv2d) -> Result<ConvLayer, MirrorError> {
    let name = format!("encoder.{i}");
    let padding = match c.padding {
        PaddingConfig2d::Valid => 0,
        PaddingConfig2d::Explicit(t, l, b, r) if t == l && l == b && b == r => t,
        ref p => return Err(refuse(format!("{name}: padding {p:?} is not one number"))),
    };
    if c.dilation != [1, 1] || c.groups != 1 {
        return Err(refuse(format!(
            "{name}: dilation {:?} / groups {}",
            c.dilation, c.groups
        )));
    }
    Ok(ConvLayer {
        out_channels: c.weight.lazy_shape()[0],
        kernel: square("kernel", c.kernel_size).map_err(|e| refuse(format!("{name}: {e}")))?,
        stride: square("stride", c.stride).map_err(|e| refuse(format!("{name}: {e}")))?,
        padding,
    })
}

fn deconv_layer(i: usize, c: &ConvTranspose2d) -> Result<ConvLayer, MirrorError> {
    let name = format!("decoder.{i}");
    if c.dilation != [1, 1] || c.groups != 1 || c.padding_out != [0, 0] {
        return Err(refuse(format!(
            "{name}: dilation {:?} / groups {} / output padding {:?}",
            c.dilation, c.groups, c.padding_out
        )));
    }
    let sq = |what, v| square(what, v).map_err(|e| refuse(format!("{name}: {e}")));
    Ok(ConvLayer {
        out_channels: c.weight.lazy_shape()[1],
        kernel: sq("kernel", c.kernel_size)?,
        stride: sq("stride", c.stride)?,
        padding: sq("padding", c.padding)?,
    })
}

/// `layer` of every element of `layers` with its index, or the first refusal.
fn each<T>(
    layers: &[T],
    layer: fn(usize, &T) -> Result<ConvLayer, MirrorError>,
) -> Result<Vec<ConvLayer>, MirrorError> {
    layers
        .iter()
        .enumerate()
        .map(|(i, l)| layer(i, l))
        .collect()
}

/// The kernels' VAE for `vae`: its layers as built (not the config they came from) and its
/// KL floor, the one `Vae::new` computed.
pub fn vae_spec(vae: &Vae) -> Result<VaeSpec, MirrorError> {
    Ok(VaeSpec {
        input_size_px: vae.size_px,
        z_dim: vae.fc_mu.weight.lazy_shape()[1],
        encoder: each(&vae.encoder, conv_layer)?,
        decoder_input_chw: vae.dec_chw,
        decoder: each(&vae.decoder, deconv_layer)?,
        kl_floor_nats: vae.kl_floor_nats,
        pixel_weight: vae.pixel_weight.clone(),
        detail: vae.detail,
    })
}

/// The kernels' MDN-RNN for `mdn` (the action size is the LSTM input's width less d).
pub fn mdn_spec(mdn: &MdnRnn) -> Result<MdnSpec, MirrorError> {
    let input = mdn.lstm_ih.weight.lazy_shape()[0];
    let action_dim = input.checked_sub(mdn.z_dim).ok_or_else(|| {
        MirrorError::Param(format!(
            "lstm_ih.weight: {input} inputs, fewer than d = {}",
            mdn.z_dim
        ))
    })?;
    Ok(MdnSpec {
        z_dim: mdn.z_dim,
        action_dim,
        hidden: mdn.hidden,
        mixtures: mdn.mixtures,
        residual: mdn.residual,
    })
}

/// Where [`read_with`] takes each parameter's values from: the parameters themselves
/// ([`Values`]), or, in the trainer, their gradients in a backward pass's set.
pub trait ParamSource {
    /// The tensor to read for `param` (named `name`), `None` to record its shape only, or why
    /// it has none.
    fn take<const D: usize>(
        &self,
        name: &str,
        param: &Param<Tensor<D>>,
    ) -> Result<Option<Tensor<D>>, MirrorError>;
}

/// Only the table: no tensor is read, a lazy parameter stays uninitialised.
struct Shapes;

impl ParamSource for Shapes {
    fn take<const D: usize>(
        &self,
        _name: &str,
        _param: &Param<Tensor<D>>,
    ) -> Result<Option<Tensor<D>>, MirrorError> {
        Ok(None)
    }
}

/// The parameters' values.
pub struct Values;

impl ParamSource for Values {
    fn take<const D: usize>(
        &self,
        _name: &str,
        param: &Param<Tensor<D>>,
    ) -> Result<Option<Tensor<D>>, MirrorError> {
        Ok(Some(param.val()))
    }
}

/// Visits every float parameter in burn's order, recording its path and shape and, as its
/// source says, its values.
struct Flatten<'s, S> {
    source: &'s S,
    path: Vec<String>,
    table: Vec<Slot>,
    len: usize,
    values: Vec<f32>,
    error: Option<MirrorError>,
}

impl<S: ParamSource> ModuleVisitor for Flatten<'_, S> {
    fn enter_module(&mut self, name: &str, _container: &str) {
        self.path.push(name.to_string());
    }

    fn exit_module(&mut self, _name: &str, _container: &str) {
        self.path.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let name = self.path.join(".");
        let shape = param.lazy_shape().to_vec();
        let slot = Slot {
            name,
            offset: self.len,
            shape,
        };
        self.len += slot.len();
        let tensor = match self.source.take(&slot.name, param) {
            Ok(t) => t,
            Err(e) => {
                self.error.get_or_insert(e);
                None
            }
        };
        if let Some(t) = tensor {
            match read_vec_n(t) {
                Ok(v) => self.values.extend(v),
                Err(e) => {
                    self.error.get_or_insert(MirrorError::Read {
                        name: slot.name.clone(),
                        why: e.to_string(),
                    });
                }
            }
        }
        self.table.push(slot);
    }
}

fn flatten<M: Module, S: ParamSource>(
    module: &M,
    source: &S,
) -> Result<(Vec<Slot>, Vec<f32>), MirrorError> {
    let mut v = Flatten {
        source,
        path: Vec::new(),
        table: Vec::new(),
        len: 0,
        values: Vec::new(),
        error: None,
    };
    module.visit(&mut v);
    match v.error {
        Some(e) => Err(e),
        None => Ok((v.table, v.values)),
    }
}

/// burn's float parameters of `module`, in its visiting order, laid out one after the other:
/// the table the kernels' flat vector must follow.
pub fn param_table<M: Module>(module: &M) -> Vec<Slot> {
    // Shapes only: nothing is read, so nothing can fail.
    flatten(module, &Shapes).map_or_else(|_| Vec::new(), |(t, _)| t)
}

/// Refuses unless `kernels` is [`param_table`] of `module`: the same tensors, shapes and order.
pub fn check_mirror<M: Module>(module: &M, kernels: &[Slot]) -> Result<(), MirrorError> {
    let burn = param_table(module);
    for (i, k) in kernels.iter().enumerate() {
        match burn.get(i) {
            Some(b) if b == k => {}
            Some(b) => {
                return Err(MirrorError::Param(format!(
                    "{}: burn has {} {:?} at position {i}, the kernels expect {} {:?}",
                    k.name, b.name, b.shape, k.name, k.shape
                )));
            }
            None => {
                return Err(MirrorError::Param(format!(
                    "{}: not in the burn module (it has {} parameters)",
                    k.name,
                    burn.len()
                )));
            }
        }
    }
    match burn.get(kernels.len()) {
        Some(extra) => Err(MirrorError::Param(format!(
            "{}: burn has it, the kernels do not",
            extra.name
        ))),
        None => Ok(()),
    }
}

/// The weights of `module` as the kernels' flat vector (after [`check_mirror`]).
pub fn read_params<M: Module>(module: &M, kernels: &[Slot]) -> Result<Vec<f32>, MirrorError> {
    read_with(module, kernels, &Values)
}

/// What `source` gives for each of `module`'s weights, as the kernels' flat vector (after
/// [`check_mirror`]).
pub fn read_with<M: Module, S: ParamSource>(
    module: &M,
    kernels: &[Slot],
    source: &S,
) -> Result<Vec<f32>, MirrorError> {
    check_mirror(module, kernels)?;
    flatten(module, source).map(|(_, v)| v)
}

/// Replaces every float parameter's value with the next slice of a flat vector (keeping the
/// parameter ids, so burn's optimiser state still applies).
struct Unflatten<'f> {
    flat: &'f [f32],
    at: usize,
}

impl ModuleMapper for Unflatten<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let at = self.at;
        let flat = self.flat;
        let param = param.map(|t| {
            let (shape, device) = (t.shape(), t.device());
            let n = shape.num_elements();
            Tensor::from_data(TensorData::new(flat[at..at + n].to_vec(), shape), &device)
        });
        self.at += param.lazy_shape().num_elements();
        param
    }
}

/// Writes the kernels' flat vector into `module`'s weights (after [`check_mirror`]).
pub fn write_params<M: Module>(
    module: &mut M,
    kernels: &[Slot],
    flat: &[f32],
) -> Result<(), MirrorError> {
    check_mirror(module, kernels)?;
    let want: usize = kernels.iter().map(Slot::len).sum();
    if flat.len() != want {
        return Err(MirrorError::Param(format!(
            "flat vector has {} values, the table {want}",
            flat.len()
        )));
    }
    *module = module.clone().map(&mut Unflatten { flat, at: 0 });
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ArchConfig;
    use dropj_kernels::mdn::MdnNet;
    use dropj_kernels::vae::VaeNet;

    /// The table is the modules' own, for every preset at full size (shapes only: lazy
    /// parameters are never initialised, so the 30 M-parameter `ocr` costs nothing).
    #[test]
    fn every_preset_s_kernels_lay_out_burn_s_parameter_table() {
        let dev = Device::flex();
        for name in ArchConfig::PRESETS {
            let arch = ArchConfig::preset(name).expect("preset");
            let vae = Vae::new(&arch.vae, &dev).expect("vae");
            let net = VaeNet::new(vae_spec(&vae).expect("spec")).expect("net");
            assert_eq!(param_table(&vae), net.slots(), "{name} VAE");
            assert_eq!(
                net.spec().kl_floor_nats,
                arch.vae.kl_tolerance * arch.vae.z_dim as f32,
                "{name}"
            );
            let mdn = MdnRnn::new(&arch.mdn, &dev);
            let mnet = MdnNet::new(mdn_spec(&mdn).expect("spec")).expect("net");
            assert_eq!(param_table(&mdn), mnet.slots(), "{name} MDN-RNN");
            assert_eq!(param_table(&vae)[0].name, "encoder.0.weight");
        }
    }

    #[test]
    fn a_table_that_differs_is_refused_naming_the_tensor() {
        let dev = Device::flex();
        let arch = ArchConfig::quick();
        let mdn = MdnRnn::new(&arch.mdn, &dev);
        let mut slots = MdnNet::new(mdn_spec(&mdn).expect("spec"))
            .expect("net")
            .slots()
            .to_vec();
        let e = read_params(&mdn, &slots[..5]).expect_err("one short");
        assert!(e.to_string().contains("head.bias"), "{e}");
        slots[2].shape = vec![1, 1];
        let e = read_params(&mdn, &slots).expect_err("other shape");
        assert!(e.to_string().contains("lstm_hh.weight"), "{e}");
    }

    /// Writes a recognisable vector into `module` and reads the same back.
    fn round_trip<M: Module>(module: &mut M, slots: &[Slot], modulus: usize) {
        let n: usize = slots.iter().map(Slot::len).sum();
        let p: Vec<f32> = (0..n).map(|i| (i % modulus) as f32 * 1e-3).collect();
        write_params(module, slots, &p).expect("set");
        assert_eq!(read_params(module, slots).expect("get"), p);
        let e = write_params(module, slots, &p[1..]).expect_err("short");
        assert!(e.to_string().contains("values"), "{e}");
    }

    #[test]
    fn weights_round_trip_between_burn_and_the_kernels() {
        let dev = Device::flex();
        let arch = ArchConfig::quick();
        let mut vae = Vae::new(&arch.vae, &dev).expect("vae");
        let net = VaeNet::new(vae_spec(&vae).expect("spec")).expect("net");
        round_trip(&mut vae, net.slots(), 97);
        let mut mdn = MdnRnn::new(&arch.mdn, &dev);
        let mnet = MdnNet::new(mdn_spec(&mdn).expect("spec")).expect("net");
        round_trip(&mut mdn, mnet.slots(), 89);
    }
}
