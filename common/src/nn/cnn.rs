//! The depth-image encoder of the paper's DIS variant (§IV-B): a small CNN shared by the four
//! cameras' images, then a head MLP over the four cameras' features.
//!
//! A sample's input is `images` single-channel images, image after image; every image runs
//! through the same convolution stack ([`Conv2dShape`] layers with ELU), and the head maps
//! the concatenated features of a sample's images to the latent. Reading the `[batch,
//! images · pixels]` input as `[batch · images, pixels]` makes the shared stack one batch of
//! images, and its `[batch · images, features]` output is the head's `[batch, images ·
//! features]` input as it lies in memory: no copies between the parts. The learner adds the
//! backward pass.

use super::conv::{conv2d_forward, Conv2dShape, ConvWorkspace};
use super::{MlpShape, MlpWorkspace, Scalar};
use rand::Rng;
use std::ops::Range;

/// Side of every convolution kernel (pixels).
pub const CNN_KERNEL: usize = 3;

/// Widths of a CNN encoder. Its parameters are each convolution's weight `[out_channels,
/// in_channels · kernel²]` and bias, layer after layer, then the head's in [`MlpShape`]'s
/// flat layout.
#[derive(Debug, Clone, PartialEq)]
pub struct CnnShape {
    images: usize,
    layers: Vec<Conv2dShape>,
    head: MlpShape,
}

impl CnnShape {
    /// `images` images of `height × width` pixels per sample; convolutions of
    /// [`CNN_KERNEL`]² with `channels[l]` filters at `strides[l]`; the head `images · features
    /// → head_hidden → output_dim` (ELU on its hidden layers, its output linear).
    ///
    /// # Panics
    /// With no images, strides that do not pair with the channels, or a layer whose kernel
    /// does not fit its input (a programming error: [`Self::fits`] says it first).
    pub fn new(
        images: usize,
        (height, width): (usize, usize),
        (channels, strides): (&[usize], &[usize]),
        head_hidden: &[usize],
        output_dim: usize,
    ) -> Self {
        assert!(
            Self::fits(images, (height, width), (channels, strides)),
            "a CNN of channels {channels:?} at strides {strides:?} does not fit {images} \
             images of {height} × {width}"
        );
        let mut layers = Vec::with_capacity(channels.len());
        let (mut in_channels, mut height, mut width) = (1, height, width);
        for (&out_channels, &stride) in channels.iter().zip(strides) {
            let layer = Conv2dShape {
                in_channels,
                out_channels,
                height,
                width,
                kernel: CNN_KERNEL,
                stride,
            };
            (in_channels, height, width) = (out_channels, layer.out_height(), layer.out_width());
            layers.push(layer);
        }
        let features = images * in_channels * height * width;
        Self {
            images,
            layers,
            head: MlpShape::new(features, head_hidden, output_dim),
        }
    }

    /// Whether [`Self::new`] can build this CNN: at least one image and one convolution, a
    /// stride per convolution, and every kernel within its layer's input.
    pub fn fits(
        images: usize,
        (height, width): (usize, usize),
        (channels, strides): (&[usize], &[usize]),
    ) -> bool {
        if images == 0 || channels.is_empty() || channels.len() != strides.len() {
            return false;
        }
        let (mut height, mut width) = (height, width);
        for (&out_channels, &stride) in channels.iter().zip(strides) {
            let layer = Conv2dShape {
                in_channels: 1,
                out_channels,
                height,
                width,
                kernel: CNN_KERNEL,
                stride,
            };
            if out_channels == 0 || !layer.fits() {
                return false;
            }
            (height, width) = (layer.out_height(), layer.out_width());
        }
        true
    }

    /// Images per sample.
    pub fn images(&self) -> usize {
        self.images
    }

    /// The convolutions, first to last (their batch is samples × images).
    pub fn layers(&self) -> &[Conv2dShape] {
        &self.layers
    }

    /// The MLP on the concatenated image features.
    pub fn head(&self) -> &MlpShape {
        &self.head
    }

    /// Where each convolution's weight and bias lie in the parameter vector, first layer
    /// first: `(layer, weight range, bias range)` (the head's parameters follow the last).
    pub fn conv_parameter_ranges(
        &self,
    ) -> impl DoubleEndedIterator<Item = (&Conv2dShape, Range<usize>, Range<usize>)>
           + ExactSizeIterator
           + '_ {
        self.layers.iter().enumerate().map(|(l, layer)| {
            let offset: usize = self.layers[..l]
                .iter()
                .map(Conv2dShape::parameter_count)
                .sum();
            let split = offset + layer.weight_len();
            (
                layer,
                offset..split,
                split..offset + layer.parameter_count(),
            )
        })
    }

    /// Parameters of the convolutions (those before the head's).
    pub fn conv_parameter_count(&self) -> usize {
        self.layers.iter().map(Conv2dShape::parameter_count).sum()
    }

    /// Input width of one sample: images × pixels.
    pub fn input_dim(&self) -> usize {
        self.images * self.layers[0].input_dim()
    }

    /// Output width (the latent).
    pub fn output_dim(&self) -> usize {
        self.head.output_dim()
    }

    /// Number of parameters: the convolutions' and the head's.
    pub fn parameter_count(&self) -> usize {
        self.conv_parameter_count() + self.head.parameter_count()
    }

    /// The widest layer of the head (what a backward pass's scratch must hold per row).
    pub fn max_width(&self) -> usize {
        self.head.max_width()
    }

    /// Multiply-accumulates of one sample's forward pass (each convolution once per image).
    pub fn forward_macs(&self) -> usize {
        self.images
            * self
                .layers
                .iter()
                .map(Conv2dShape::forward_macs)
                .sum::<usize>()
            + self.head.forward_macs()
    }

    /// Draws initial parameters as PyTorch does for `Conv2d` and `Linear` alike: weights and
    /// biases uniform in ±1/√fan_in, fan_in = in_channels · kernel² (a convolution) or the
    /// input width (a dense layer).
    pub fn initialize<T: Scalar, R: Rng + ?Sized>(&self, parameters: &mut [T], rng: &mut R) {
        assert_eq!(parameters.len(), self.parameter_count());
        let (mut conv, head) = parameters.split_at_mut(self.conv_parameter_count());
        for layer in &self.layers {
            let (own, rest) = conv.split_at_mut(layer.parameter_count());
            let bound = 1.0 / (layer.field_len() as f64).sqrt();
            for value in own {
                *value = T::from_f64(rng.random_range(-bound..bound));
            }
            conv = rest;
        }
        self.head.initialize(head, rng);
    }

    /// Forward pass over `batch` samples, keeping every layer's output in `workspace` for a
    /// backward pass; returns the output `[batch, output_dim]`.
    ///
    /// # Panics
    /// If `parameters` or `input` have the wrong length (a programming error).
    pub fn forward<'w, T: Scalar>(
        &self,
        parameters: &[T],
        input: &[T],
        batch: usize,
        workspace: &'w mut CnnWorkspace<T>,
    ) -> &'w [T] {
        assert_eq!(
            parameters.len(),
            self.parameter_count(),
            "parameter slice length"
        );
        assert_eq!(input.len(), batch * self.input_dim(), "input length");
        let images = batch * self.images;
        workspace
            .activations
            .resize_with(self.layers.len(), Vec::new);
        for (l, (layer, weight, bias)) in self.conv_parameter_ranges().enumerate() {
            let (weight, bias) = (&parameters[weight], &parameters[bias]);
            let (done, rest) = workspace.activations.split_at_mut(l);
            let layer_input = done.last().map_or(input, Vec::as_slice);
            let output = &mut rest[0];
            output.clear();
            output.resize(images * layer.output_dim(), T::ZERO);
            conv2d_forward(
                layer,
                weight,
                bias,
                layer_input,
                output,
                images,
                &mut workspace.conv,
            );
        }
        workspace.batch = batch;
        let features = workspace.activations.last().map_or(input, Vec::as_slice);
        self.head.forward(
            &parameters[self.conv_parameter_count()..],
            features,
            batch,
            &mut workspace.head,
        )
    }
}

/// Caller-owned buffers of a CNN encoder's forward pass: each convolution's output `[batch ·
/// images, output_dim]` (the backward pass reads them) and the head's caches. Grows on
/// demand.
#[derive(Debug, Clone, Default)]
pub struct CnnWorkspace<T> {
    activations: Vec<Vec<T>>,
    conv: ConvWorkspace<T>,
    head: MlpWorkspace<T>,
    batch: usize,
}

impl<T: Scalar> CnnWorkspace<T> {
    /// Output of convolution `layer` over the last batch, `[batch · images, output_dim]`.
    ///
    /// # Panics
    /// If no forward pass has run that many layers (a programming error).
    pub fn layer_output(&self, layer: usize) -> &[T] {
        &self.activations[layer]
    }

    /// The head's caches of the last batch.
    pub fn head(&self) -> &MlpWorkspace<T> {
        &self.head
    }

    /// Samples of the last forward pass.
    pub fn batch(&self) -> usize {
        self.batch
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn shape() -> CnnShape {
        CnnShape::new(4, (8, 16), (&[3, 5], &[1, 2]), &[7], 6)
    }

    #[test]
    fn widths_follow_the_layers() {
        let shape = shape();
        let [first, second] = shape.layers() else {
            panic!("two layers")
        };
        assert_eq!((first.out_height(), first.out_width()), (6, 14));
        assert_eq!((second.out_height(), second.out_width()), (2, 6));
        assert_eq!(second.in_channels, 3);
        assert_eq!(shape.input_dim(), 4 * 8 * 16);
        assert_eq!(shape.head().input_dim(), 4 * 5 * 2 * 6);
        assert_eq!(shape.conv_parameter_count(), (3 * 9 + 3) + (5 * 3 * 9 + 5));
        assert!(!CnnShape::fits(4, (8, 16), (&[3, 5, 5], &[1, 2, 2])));
        assert!(!CnnShape::fits(4, (8, 16), (&[3], &[1, 2])));
        assert!(!CnnShape::fits(0, (8, 16), (&[3], &[1])));
        assert!(!CnnShape::fits(4, (8, 16), (&[], &[])));
        assert!(CnnShape::fits(4, (8, 16), (&[1], &[4])));
    }

    /// A batch gives each sample what the sample alone gives, and a sample's images share
    /// the stack: swapping two images of a sample changes only the head's input order.
    #[test]
    fn a_batch_is_its_samples_and_images_share_the_stack() {
        let shape = shape();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let mut parameters = vec![0.0f64; shape.parameter_count()];
        shape.initialize(&mut parameters, &mut rng);
        let batch = 3;
        let input: Vec<f64> = (0..batch * shape.input_dim())
            .map(|_| rng.random_range(0.0..1.0))
            .collect();
        let mut workspace = CnnWorkspace::default();
        let output = shape
            .forward(&parameters, &input, batch, &mut workspace)
            .to_vec();
        let features = workspace.layer_output(1).to_vec();
        let per_image = features.len() / (batch * 4);
        for sample in 0..batch {
            let one = &input[sample * shape.input_dim()..(sample + 1) * shape.input_dim()];
            let mut alone = CnnWorkspace::default();
            let single = shape.forward(&parameters, one, 1, &mut alone).to_vec();
            for (a, b) in single.iter().zip(&output[sample * 6..(sample + 1) * 6]) {
                assert!((a - b).abs() < 1e-12, "{a} vs {b}");
            }
            let own = alone.layer_output(1).to_vec();
            for (a, b) in own
                .iter()
                .zip(&features[sample * 4 * per_image..(sample + 1) * 4 * per_image])
            {
                assert!((a - b).abs() < 1e-12, "{a} vs {b}");
            }
            // Images 0 and 2 swapped: their features swap, and nothing else changes.
            let pixels = shape.input_dim() / 4;
            let mut swapped = one.to_vec();
            for p in 0..pixels {
                swapped.swap(p, 2 * pixels + p);
            }
            shape.forward(&parameters, &swapped, 1, &mut alone);
            let swapped_features = alone.layer_output(1);
            for (image, from) in [(0, 2), (1, 1), (2, 0), (3, 3)] {
                assert_eq!(
                    &swapped_features[image * per_image..(image + 1) * per_image],
                    &own[from * per_image..(from + 1) * per_image]
                );
            }
        }
    }
}
