//! The privileged terrain encoders' three kinds: PPL's MLP over the flattened scan (and the
//! variants that flatten another view into it), a PointNet over Cartesian points (the
//! paper's "w/o MLP", §IV-B), or a CNN over depth images (the paper's DIS).
//!
//! Only the ground and space encoders take another kind than the MLP (`network.terrain_encoder`); every
//! other network of [`super::PplLayout`] is an MLP.

use super::{
    CnnShape, CnnWorkspace, MlpShape, MlpWorkspace, PointNetShape, PointNetWorkspace, Scalar,
};
use rand::Rng;

/// The shape of one network of the layout: an MLP, or (a scan encoder only) a PointNet or a
/// CNN.
#[derive(Debug, Clone, PartialEq)]
pub enum EncoderShape {
    /// Dense layers with ELU over the flat input.
    Mlp(MlpShape),
    /// A shared per-point MLP, a max pool over the points and a head MLP.
    PointNet(PointNetShape),
    /// Convolutions shared by a sample's images and a head MLP.
    Cnn(CnnShape),
}

impl EncoderShape {
    /// The MLP, or `None` for a PointNet or a CNN.
    pub fn as_mlp(&self) -> Option<&MlpShape> {
        match self {
            Self::Mlp(shape) => Some(shape),
            Self::PointNet(_) | Self::Cnn(_) => None,
        }
    }

    /// The MLP that makes the output (an MLP itself, a PointNet's or a CNN's head) and where
    /// its parameters start in this network's flat vector.
    pub fn output_mlp(&self) -> (&MlpShape, usize) {
        match self {
            Self::Mlp(shape) => (shape, 0),
            Self::PointNet(shape) => (shape.head(), shape.point_mlp().parameter_count()),
            Self::Cnn(shape) => (shape.head(), shape.conv_parameter_count()),
        }
    }

    /// Input width of one sample.
    pub fn input_dim(&self) -> usize {
        match self {
            Self::Mlp(shape) => shape.input_dim(),
            Self::PointNet(shape) => shape.input_dim(),
            Self::Cnn(shape) => shape.input_dim(),
        }
    }

    /// Output width of one sample.
    pub fn output_dim(&self) -> usize {
        match self {
            Self::Mlp(shape) => shape.output_dim(),
            Self::PointNet(shape) => shape.output_dim(),
            Self::Cnn(shape) => shape.output_dim(),
        }
    }

    /// Number of parameters.
    pub fn parameter_count(&self) -> usize {
        match self {
            Self::Mlp(shape) => shape.parameter_count(),
            Self::PointNet(shape) => shape.parameter_count(),
            Self::Cnn(shape) => shape.parameter_count(),
        }
    }

    /// Multiply-accumulates of one sample's forward pass.
    pub fn forward_macs(&self) -> usize {
        match self {
            Self::Mlp(shape) => shape.forward_macs(),
            Self::PointNet(shape) => shape.forward_macs(),
            Self::Cnn(shape) => shape.forward_macs(),
        }
    }

    /// The widest layer (what a backward pass's scratch must hold per row).
    pub fn max_width(&self) -> usize {
        match self {
            Self::Mlp(shape) => shape.max_width(),
            Self::PointNet(shape) => shape.max_width(),
            Self::Cnn(shape) => shape.max_width(),
        }
    }

    /// Draws initial parameters (PyTorch's `nn.Linear` initialisation, layer by layer).
    pub fn initialize<T: Scalar, R: Rng + ?Sized>(&self, parameters: &mut [T], rng: &mut R) {
        match self {
            Self::Mlp(shape) => shape.initialize(parameters, rng),
            Self::PointNet(shape) => shape.initialize(parameters, rng),
            Self::Cnn(shape) => shape.initialize(parameters, rng),
        }
    }

    /// Forward pass over `batch` samples, keeping what back-propagation needs in
    /// `workspace`; returns the output `[batch, output_dim]`.
    ///
    /// # Panics
    /// If `parameters` or `input` have the wrong length (a programming error).
    pub fn forward<'w, T: Scalar>(
        &self,
        parameters: &[T],
        input: &[T],
        batch: usize,
        workspace: &'w mut EncoderWorkspace<T>,
    ) -> &'w [T] {
        match self {
            Self::Mlp(shape) => shape.forward(parameters, input, batch, &mut workspace.mlp),
            Self::PointNet(shape) => {
                shape.forward(parameters, input, batch, &mut workspace.point_net)
            }
            Self::Cnn(shape) => shape.forward(parameters, input, batch, &mut workspace.cnn),
        }
    }
}

/// Caller-owned buffers of one encoder's forward pass; only the part of the encoder's kind
/// is used.
#[derive(Debug, Clone, Default)]
pub struct EncoderWorkspace<T> {
    mlp: MlpWorkspace<T>,
    point_net: PointNetWorkspace<T>,
    cnn: CnnWorkspace<T>,
}

impl<T: Scalar> EncoderWorkspace<T> {
    /// Buffers for batches of up to `batch` samples through `shape` (a PointNet's and a
    /// CNN's grow on first use).
    pub fn new(shape: &EncoderShape, batch: usize) -> Self {
        Self {
            mlp: match shape {
                EncoderShape::Mlp(mlp) => MlpWorkspace::new(mlp, batch),
                EncoderShape::PointNet(_) | EncoderShape::Cnn(_) => MlpWorkspace::default(),
            },
            point_net: PointNetWorkspace::default(),
            cnn: CnnWorkspace::default(),
        }
    }

    /// The MLP's caches of the last batch.
    pub fn mlp(&self) -> &MlpWorkspace<T> {
        &self.mlp
    }

    /// The MLP's buffers, for a caller that knows the network is an MLP and runs
    /// [`MlpShape::forward`] itself.
    pub fn mlp_mut(&mut self) -> &mut MlpWorkspace<T> {
        &mut self.mlp
    }

    /// The PointNet's caches of the last batch.
    pub fn point_net(&self) -> &PointNetWorkspace<T> {
        &self.point_net
    }

    /// The CNN's caches of the last batch.
    pub fn cnn(&self) -> &CnnWorkspace<T> {
        &self.cnn
    }
}
