//! Weights on disk and on the wire: safetensors files named like a PyTorch `state_dict`.
//!
//! Each MLP is stored as the `nn.Sequential(Linear, ELU, …, Linear)` it would be in PyTorch,
//! so dense layer `l` of network `actor` is `actor.{2l}.weight` `[out, in]` and
//! `actor.{2l}.bias` `[out]` (the ELUs hold the odd indices). A PointNet scan encoder ("w/o
//! MLP", `network.terrain_encoder = "point_net"`) is two such stacks, its per-point MLP
//! `ground_encoder.point_mlp.{2l}.*` and its head `ground_encoder.head.{2l}.*` (the max pool
//! between them has no parameters). A CNN scan encoder (DIS, `network.terrain_encoder =
//! "cnn"`) is the `nn.Sequential(Conv2d, ELU, …)` shared by the images,
//! `ground_encoder.conv.{2l}.weight` `[out, in, 3, 3]` and `.bias` `[out]`, and its head
//! `ground_encoder.head.{2l}.*`. The actor's log σ is `log_std`
//! `[12]`; the optional normaliser is `proprio_normalizer.mean` and
//! `proprio_normalizer.variance` `[42]`. All tensors are f32, little-endian.
//!
//! The `__metadata__` header carries:
//! - `format` = `ppl-rs`, `format_version` = [`WEIGHTS_FORMAT_VERSION`];
//! - `contents` = `ppl_networks` (all seven networks) or `policy` (estimator, actor, log σ);
//! - `network` = the hidden widths as JSON (a [`NetworkConfig`]);
//! - `scan_dims` on a `ppl_networks` file: the ground and space encoders' input widths,
//!   `"ground,space"` (the run's privileged view: `720,720` polar, `2160,2160` Cartesian,
//!   `187,0` elevation map, `512,512` depth images); absent means `720,720`, what files
//!   before it always held;
//! - `crc32` = CRC-32 (hex) over every tensor's name, shape and bytes, in name order;
//! - `proprio_normalizer_count` when a normaliser is stored;
//! - `mirror` on a canonicalized policy (`network.mirror_canonicalization`): the mirror
//!   tables of its inputs and outputs ([`MIRROR_METADATA_KEY`]); rows whose command has
//!   v_y < 0 go through the networks mirrored and come out mirrored back;
//! - `training_curriculum` on the learner's weights messages: the run's curriculum levels
//!   ([`CurriculumLevels`] as JSON), where joining workers start;
//! - whatever the caller adds (the learner's checkpoints add optimiser state this way).
//!
//! Loading in PyTorch (the names match `nn.Sequential` stacks built from the metadata):
//!
//! ```python
//! import json, torch
//! from safetensors import safe_open
//! from safetensors.torch import load_file
//!
//! path = "policy.safetensors"
//! with safe_open(path, framework="pt") as f:
//!     hidden = json.loads(f.metadata()["network"])
//!
//! def mlp(sizes):
//!     layers = []
//!     for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
//!         layers.append(torch.nn.Linear(a, b))
//!         if i < len(sizes) - 2:
//!             layers.append(torch.nn.ELU())
//!     return torch.nn.Sequential(*layers)
//!
//! policy = torch.nn.Module()
//! policy.estimator = mlp([210, *hidden["proprio_encoder_hidden"], 29])
//! policy.actor = mlp([74, *hidden["actor_hidden"], 12])
//! policy.log_std = torch.nn.Parameter(torch.zeros(12))
//! # A full `ppl_networks` file also holds decoder [29 → 42], ground_encoder [G → 187],
//! # space_encoder [S → 90], feature_encoder [277 → 20] and critic [350 → 1], with G, S
//! # from its `scan_dims` (720, 720 for PPL).
//! state = {k: v for k, v in load_file(path).items() if not k.startswith("proprio_normalizer")}
//! policy.load_state_dict(state, strict=True)  # a `policy` file; a full file needs all seven
//! ```
//!
//! `tests/tests/torch_load.rs` runs this (`ops/check_torch_load.py`) on the shipped policies
//! where torch is installed and compares PyTorch's outputs with the project's.
//!
//! Writing from PyTorch works the same way in reverse (`safetensors.torch.save_file(state,
//! path, metadata)`), with the checksum computed as [`tensor_checksum`] does.

use super::conv::Conv2dShape;
use super::encoder::EncoderShape;
use super::mlp::MlpShape;
use super::networks::{
    cnn_fits, point_net_fits, Network, PolicyNetworks, PplLayout, PplNetworks, POINT_DIM,
};
use super::normalizer::ProprioNormalizer;
use crate::config::{NetworkConfig, TerrainEncoder};
use crate::layout::{DEPTH_HALF_DIM, NUM_JOINTS, PROPRIO_DIM};
use crate::wire::CurriculumLevels;
use std::collections::BTreeMap;

/// Metadata key of a canonicalized policy's mirror tables (`network.mirror_canonicalization`):
/// JSON `{"history"|"proprio"|"command"|"actions"|"estimate": {"source": [...], "sign":
/// [...]}}`, each row mirrored as `out[i] = sign[i] · in[source[i]]`, so that a consumer
/// (PyTorch, ONNX tooling) runs the policy without the Go2's tables of its own.
pub const MIRROR_METADATA_KEY: &str = "mirror";

/// The [`MIRROR_METADATA_KEY`] value: the Go2's mirror tables of the policy's inputs and
/// outputs ([`crate::symmetry::Mirror`]).
pub fn mirror_tables_json() -> String {
    let mirror = crate::symmetry::Mirror::go2();
    let table = |permutation: &crate::symmetry::SignedPermutation| {
        let (source, sign): (Vec<usize>, Vec<f32>) =
            (0..permutation.len()).map(|i| permutation.entry(i)).unzip();
        serde_json::json!({ "source": source, "sign": sign })
    };
    serde_json::json!({
        "history": table(&mirror.history),
        "proprio": table(&mirror.proprio),
        "command": table(&mirror.command),
        "actions": table(&mirror.actions),
        "estimate": table(&mirror.estimate),
    })
    .to_string()
}

/// Value of the `format` metadata key.
pub const WEIGHTS_FORMAT: &str = "ppl-rs";
/// Version of the layout described in this module; bumped on any incompatible change.
pub const WEIGHTS_FORMAT_VERSION: u32 = 1;
/// `contents` of a file with all seven networks.
pub const CONTENTS_PPL_NETWORKS: &str = "ppl_networks";
/// `contents` of a file with the acting networks only.
pub const CONTENTS_POLICY: &str = "policy";
/// Name of the actor's log σ tensor.
pub const LOG_STD_TENSOR: &str = "log_std";
/// Metadata key of a `ppl_networks` file's encoder input widths, `"ground,space"`.
pub const SCAN_DIMS_METADATA_KEY: &str = "scan_dims";
/// Metadata key of the curriculum a weights message carries (JSON of a
/// [`CurriculumLevels`]): the run's level distribution, which a joining worker starts from.
pub const CURRICULUM_METADATA_KEY: &str = "training_curriculum";

/// Metadata key of the learner's incarnation on its weights messages: a random id drawn at
/// every start of `learner train`, so that a worker tells a resumed learner's weights from
/// the crashed one's at the same policy version (decimal u64).
pub const INCARNATION_METADATA_KEY: &str = "learner_incarnation";

/// Why a weights file was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum WeightsError {
    /// The bytes are not a readable safetensors file (truncated, bad header, bad offsets).
    #[error("not a readable safetensors file: {0}")]
    Malformed(String),
    /// The file is safetensors but not one of ours.
    #[error("not a ppl-rs weights file (format {found:?})")]
    ForeignFormat {
        /// The `format` metadata found, if any.
        found: Option<String>,
    },
    /// The file's format version is not the one this build reads.
    #[error("weights format version {found} is not supported (this build reads {supported})")]
    UnsupportedVersion {
        /// The version in the file.
        found: String,
        /// The version this build reads.
        supported: u32,
    },
    /// A required metadata key is absent.
    #[error("metadata key `{0}` is missing")]
    MissingMetadata(&'static str),
    /// A metadata value does not parse.
    #[error("metadata key `{key}` is invalid: {message}")]
    InvalidMetadata {
        /// The key.
        key: String,
        /// What is wrong.
        message: String,
    },
    /// The stored checksum does not match the tensors.
    #[error("checksum mismatch: file says {stored}, tensors give {computed}")]
    ChecksumMismatch {
        /// Checksum in the metadata.
        stored: String,
        /// Checksum of the tensors as read.
        computed: String,
    },
    /// A tensor the networks need is absent.
    #[error("tensor `{0}` is missing")]
    MissingTensor(String),
    /// A tensor has the wrong shape for the layout.
    #[error("tensor `{name}` has shape {found:?}, expected {expected:?}")]
    WrongShape {
        /// Tensor name.
        name: String,
        /// Shape the layout needs.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor is not f32.
    #[error("tensor `{name}` has dtype {found}, expected F32")]
    WrongDtype {
        /// Tensor name.
        name: String,
        /// Dtype in the file.
        found: String,
    },
    /// The file's network layout differs from the one expected.
    #[error("network layout mismatch: expected {expected}, file has {found}")]
    LayoutMismatch {
        /// Expected hidden widths (JSON).
        expected: String,
        /// Hidden widths in the file (JSON).
        found: String,
    },
    /// A tensor could not be written (a shape that does not match its data).
    #[error("cannot serialise tensors: {0}")]
    Serialize(String),
}

/// One f32 tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct Tensor {
    /// Shape, outermost first (PyTorch order).
    pub shape: Vec<usize>,
    /// Values, row-major.
    pub data: Vec<f32>,
}

/// A decoded safetensors file: its tensors and its metadata (including `format`,
/// `format_version` and `crc32`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TensorFile {
    /// Metadata key → value.
    pub metadata: BTreeMap<String, String>,
    /// Tensor name → tensor.
    pub tensors: BTreeMap<String, Tensor>,
}

/// CRC-32 (hex, 8 digits) over each tensor's name, shape (u64 LE) and data (f32 LE), in
/// name order.
pub fn tensor_checksum(tensors: &BTreeMap<String, Tensor>) -> String {
    let mut hasher = crc32fast::Hasher::new();
    for (name, tensor) in tensors {
        hasher.update(name.as_bytes());
        for &dim in &tensor.shape {
            hasher.update(&(dim as u64).to_le_bytes());
        }
        for &value in &tensor.data {
            hasher.update(&value.to_le_bytes());
        }
    }
    format!("{:08x}", hasher.finalize())
}

impl TensorFile {
    /// Adds a tensor.
    pub fn insert(&mut self, name: impl Into<String>, shape: Vec<usize>, data: Vec<f32>) {
        self.tensors.insert(name.into(), Tensor { shape, data });
    }

    /// Serialises to safetensors bytes, adding `format`, `format_version` and `crc32`.
    ///
    /// # Errors
    /// [`WeightsError::Serialize`] if a tensor's data does not fill its shape.
    pub fn to_bytes(&self) -> Result<Vec<u8>, WeightsError> {
        let mut metadata: std::collections::HashMap<String, String> = self
            .metadata
            .iter()
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        metadata.insert("format".into(), WEIGHTS_FORMAT.into());
        metadata.insert("format_version".into(), WEIGHTS_FORMAT_VERSION.to_string());
        metadata.insert("crc32".into(), tensor_checksum(&self.tensors));
        let bytes: Vec<(String, Vec<u8>)> = self
            .tensors
            .iter()
            .map(|(name, tensor)| {
                (
                    name.clone(),
                    tensor.data.iter().flat_map(|v| v.to_le_bytes()).collect(),
                )
            })
            .collect();
        let mut views = Vec::with_capacity(bytes.len());
        for ((name, data), tensor) in bytes.iter().zip(self.tensors.values()) {
            let view = safetensors::tensor::TensorView::new(
                safetensors::Dtype::F32,
                tensor.shape.clone(),
                data,
            )
            .map_err(|e| WeightsError::Serialize(format!("{name}: {e}")))?;
            views.push((name.as_str(), view));
        }
        safetensors::serialize(views, Some(metadata))
            .map_err(|e| WeightsError::Serialize(e.to_string()))
    }

    /// Parses safetensors bytes and checks format, version and checksum.
    ///
    /// # Errors
    /// [`WeightsError::Malformed`] for unreadable bytes (a truncated file, for one);
    /// [`WeightsError::ForeignFormat`], [`WeightsError::UnsupportedVersion`],
    /// [`WeightsError::WrongDtype`], [`WeightsError::ChecksumMismatch`] as named.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, WeightsError> {
        let parsed = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| WeightsError::Malformed(e.to_string()))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| WeightsError::Malformed(e.to_string()))?;
        let metadata: BTreeMap<String, String> = header
            .metadata()
            .as_ref()
            .map(|m| m.iter().map(|(k, v)| (k.clone(), v.clone())).collect())
            .unwrap_or_default();
        match metadata.get("format") {
            Some(format) if format == WEIGHTS_FORMAT => {}
            other => {
                return Err(WeightsError::ForeignFormat {
                    found: other.cloned(),
                })
            }
        }
        let version = metadata
            .get("format_version")
            .ok_or(WeightsError::MissingMetadata("format_version"))?;
        if version != &WEIGHTS_FORMAT_VERSION.to_string() {
            return Err(WeightsError::UnsupportedVersion {
                found: version.clone(),
                supported: WEIGHTS_FORMAT_VERSION,
            });
        }
        let mut tensors = BTreeMap::new();
        for (name, view) in parsed.tensors() {
            if view.dtype() != safetensors::Dtype::F32 {
                return Err(WeightsError::WrongDtype {
                    name,
                    found: format!("{:?}", view.dtype()),
                });
            }
            let data = view
                .data()
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            tensors.insert(
                name,
                Tensor {
                    shape: view.shape().to_vec(),
                    data,
                },
            );
        }
        let stored = metadata
            .get("crc32")
            .ok_or(WeightsError::MissingMetadata("crc32"))?;
        let computed = tensor_checksum(&tensors);
        if stored != &computed {
            return Err(WeightsError::ChecksumMismatch {
                stored: stored.clone(),
                computed,
            });
        }
        Ok(Self { metadata, tensors })
    }

    /// Removes and returns tensor `name`, checking its shape.
    ///
    /// # Errors
    /// [`WeightsError::MissingTensor`] or [`WeightsError::WrongShape`].
    pub fn take(&mut self, name: &str, shape: &[usize]) -> Result<Vec<f32>, WeightsError> {
        self.check(name, shape)?;
        self.tensors
            .remove(name)
            .map(|tensor| tensor.data)
            .ok_or_else(|| WeightsError::MissingTensor(name.to_owned()))
    }

    /// The ground and space encoders' input widths stored in the `scan_dims` metadata;
    /// PPL's polar 720 + 720 where the key is absent (files written before it).
    ///
    /// # Errors
    /// [`WeightsError::InvalidMetadata`] for a value that is not two counts `"ground,space"`.
    pub fn scan_dims(&self) -> Result<(usize, usize), WeightsError> {
        let Some(text) = self.metadata.get(SCAN_DIMS_METADATA_KEY) else {
            return Ok(super::POLAR_SCAN_DIMS);
        };
        let invalid = || WeightsError::InvalidMetadata {
            key: SCAN_DIMS_METADATA_KEY.into(),
            message: format!("{text:?} is not two counts \"ground,space\""),
        };
        let (ground, space) = text.split_once(',').ok_or_else(invalid)?;
        Ok((
            ground.trim().parse().map_err(|_| invalid())?,
            space.trim().parse().map_err(|_| invalid())?,
        ))
    }

    /// The network layout stored in the `network` metadata.
    ///
    /// # Errors
    /// [`WeightsError::MissingMetadata`] or [`WeightsError::InvalidMetadata`].
    pub fn network_config(&self) -> Result<NetworkConfig, WeightsError> {
        let text = self
            .metadata
            .get("network")
            .ok_or(WeightsError::MissingMetadata("network"))?;
        let config: NetworkConfig =
            serde_json::from_str(text).map_err(|e| WeightsError::InvalidMetadata {
                key: "network".into(),
                message: e.to_string(),
            })?;
        config
            .validate()
            .map_err(|e| WeightsError::InvalidMetadata {
                key: "network".into(),
                message: e.to_string(),
            })?;
        Ok(config)
    }

    /// Checks that the tensor `name` is present with `shape`, without taking it.
    fn check(&self, name: &str, shape: &[usize]) -> Result<(), WeightsError> {
        let tensor = self
            .tensors
            .get(name)
            .ok_or_else(|| WeightsError::MissingTensor(name.to_owned()))?;
        if tensor.shape != shape {
            return Err(WeightsError::WrongShape {
                name: name.to_owned(),
                expected: shape.to_vec(),
                found: tensor.shape.clone(),
            });
        }
        Ok(())
    }

    /// Checks that every layer of the MLP `prefix` of `shape` is in the file, so that the
    /// parameters are allocated only for a layout the file really holds (the layout comes
    /// from the file's own metadata).
    fn check_mlp(&self, prefix: &str, shape: &MlpShape) -> Result<(), WeightsError> {
        for layer in 0..shape.num_layers() {
            let (input, output) = shape.layer_dims(layer);
            let index = MlpShape::sequential_index(layer);
            self.check(&format!("{prefix}.{index}.weight"), &[output, input])?;
            self.check(&format!("{prefix}.{index}.bias"), &[output])?;
        }
        Ok(())
    }

    fn put_mlp(&mut self, prefix: &str, shape: &MlpShape, parameters: &[f32]) {
        for layer in 0..shape.num_layers() {
            let (input, output) = shape.layer_dims(layer);
            let index = MlpShape::sequential_index(layer);
            self.insert(
                format!("{prefix}.{index}.weight"),
                vec![output, input],
                parameters[shape.weight_range(layer)].to_vec(),
            );
            self.insert(
                format!("{prefix}.{index}.bias"),
                vec![output],
                parameters[shape.bias_range(layer)].to_vec(),
            );
        }
    }

    fn take_mlp(
        &mut self,
        prefix: &str,
        shape: &MlpShape,
        out: &mut [f32],
    ) -> Result<(), WeightsError> {
        for layer in 0..shape.num_layers() {
            let (input, output) = shape.layer_dims(layer);
            let index = MlpShape::sequential_index(layer);
            out[shape.weight_range(layer)].copy_from_slice(
                &self.take(&format!("{prefix}.{index}.weight"), &[output, input])?,
            );
            out[shape.bias_range(layer)]
                .copy_from_slice(&self.take(&format!("{prefix}.{index}.bias"), &[output])?);
        }
        Ok(())
    }

    /// [`Self::check_mlp`] for a network of any kind: a PointNet's two MLPs are
    /// `prefix.point_mlp` and `prefix.head`, a CNN's convolutions `prefix.conv` and its head
    /// `prefix.head`.
    fn check_encoder(&self, prefix: &str, shape: &EncoderShape) -> Result<(), WeightsError> {
        match shape {
            EncoderShape::Mlp(mlp) => self.check_mlp(prefix, mlp),
            EncoderShape::PointNet(point_net) => {
                self.check_mlp(&format!("{prefix}.point_mlp"), point_net.point_mlp())?;
                self.check_mlp(&format!("{prefix}.head"), point_net.head())
            }
            EncoderShape::Cnn(cnn) => {
                for (l, layer) in cnn.layers().iter().enumerate() {
                    let [weight, bias] = conv_tensor_names(prefix, l);
                    self.check(&weight, &conv_weight_shape(layer))?;
                    self.check(&bias, &[layer.out_channels])?;
                }
                self.check_mlp(&format!("{prefix}.head"), cnn.head())
            }
        }
    }

    /// [`Self::put_mlp`] for a network of any kind, named as [`Self::check_encoder`].
    fn put_encoder(&mut self, prefix: &str, shape: &EncoderShape, parameters: &[f32]) {
        match shape {
            EncoderShape::Mlp(mlp) => self.put_mlp(prefix, mlp, parameters),
            EncoderShape::PointNet(point_net) => {
                let (point, head) = parameters.split_at(point_net.point_mlp().parameter_count());
                self.put_mlp(&format!("{prefix}.point_mlp"), point_net.point_mlp(), point);
                self.put_mlp(&format!("{prefix}.head"), point_net.head(), head);
            }
            EncoderShape::Cnn(cnn) => {
                for (l, (layer, weight_range, bias_range)) in
                    cnn.conv_parameter_ranges().enumerate()
                {
                    let [weight, bias] = conv_tensor_names(prefix, l);
                    self.insert(
                        weight,
                        conv_weight_shape(layer).to_vec(),
                        parameters[weight_range].to_vec(),
                    );
                    self.insert(
                        bias,
                        vec![layer.out_channels],
                        parameters[bias_range].to_vec(),
                    );
                }
                let head = cnn.conv_parameter_count();
                self.put_mlp(&format!("{prefix}.head"), cnn.head(), &parameters[head..]);
            }
        }
    }

    /// [`Self::take_mlp`] for a network of any kind, named as [`Self::check_encoder`].
    fn take_encoder(
        &mut self,
        prefix: &str,
        shape: &EncoderShape,
        out: &mut [f32],
    ) -> Result<(), WeightsError> {
        match shape {
            EncoderShape::Mlp(mlp) => self.take_mlp(prefix, mlp, out),
            EncoderShape::PointNet(point_net) => {
                let (point, head) = out.split_at_mut(point_net.point_mlp().parameter_count());
                self.take_mlp(&format!("{prefix}.point_mlp"), point_net.point_mlp(), point)?;
                self.take_mlp(&format!("{prefix}.head"), point_net.head(), head)
            }
            EncoderShape::Cnn(cnn) => {
                for (l, (layer, weight_range, bias_range)) in
                    cnn.conv_parameter_ranges().enumerate()
                {
                    let [weight, bias] = conv_tensor_names(prefix, l);
                    out[weight_range]
                        .copy_from_slice(&self.take(&weight, &conv_weight_shape(layer))?);
                    out[bias_range].copy_from_slice(&self.take(&bias, &[layer.out_channels])?);
                }
                let head = cnn.conv_parameter_count();
                self.take_mlp(&format!("{prefix}.head"), cnn.head(), &mut out[head..])
            }
        }
    }

    fn put_common(
        &mut self,
        contents: &str,
        config: &NetworkConfig,
        log_std: &[f32],
        normalizer: Option<&ProprioNormalizer>,
    ) {
        self.metadata.insert("contents".into(), contents.into());
        self.metadata.insert(
            "network".into(),
            serde_json::to_string(config).unwrap_or_default(),
        );
        if config.mirror_canonicalization {
            self.metadata
                .insert(MIRROR_METADATA_KEY.into(), mirror_tables_json());
        }
        self.insert(LOG_STD_TENSOR, vec![NUM_JOINTS], log_std.to_vec());
        if let Some(normalizer) = normalizer {
            self.insert(
                "proprio_normalizer.mean",
                vec![PROPRIO_DIM],
                normalizer.mean.clone(),
            );
            self.insert(
                "proprio_normalizer.variance",
                vec![PROPRIO_DIM],
                normalizer.variance.clone(),
            );
            self.metadata.insert(
                "proprio_normalizer_count".into(),
                normalizer.count.to_string(),
            );
        }
    }

    fn take_normalizer(&mut self) -> Result<Option<ProprioNormalizer>, WeightsError> {
        let Some(count) = self.metadata.get("proprio_normalizer_count").cloned() else {
            return Ok(None);
        };
        let count =
            count
                .parse()
                .map_err(|e: std::num::ParseIntError| WeightsError::InvalidMetadata {
                    key: "proprio_normalizer_count".into(),
                    message: e.to_string(),
                })?;
        Ok(Some(ProprioNormalizer {
            mean: self.take("proprio_normalizer.mean", &[PROPRIO_DIM])?,
            variance: self.take("proprio_normalizer.variance", &[PROPRIO_DIM])?,
            count,
        }))
    }
}

impl PplNetworks<f32> {
    /// All networks (and the normaliser, if any) as a [`TensorFile`] with `contents` =
    /// `ppl_networks`; callers may add tensors and metadata before writing it.
    pub fn to_tensor_file(&self, normalizer: Option<&ProprioNormalizer>) -> TensorFile {
        let mut file = TensorFile::default();
        let layout = self.layout();
        for network in Network::ALL {
            file.put_encoder(
                network.name(),
                layout.encoder(network),
                self.network(network),
            );
        }
        file.put_common(
            CONTENTS_PPL_NETWORKS,
            layout.config(),
            self.log_std(),
            normalizer,
        );
        let (ground, space) = layout.scan_dims();
        file.metadata
            .insert(SCAN_DIMS_METADATA_KEY.into(), format!("{ground},{space}"));
        file
    }

    /// Safetensors bytes of all networks, see the module docs.
    ///
    /// # Errors
    /// Never for a consistent layout; see [`TensorFile::to_bytes`].
    pub fn to_safetensors(
        &self,
        normalizer: Option<&ProprioNormalizer>,
    ) -> Result<Vec<u8>, WeightsError> {
        self.to_tensor_file(normalizer).to_bytes()
    }

    /// Networks and normaliser from a [`TensorFile`], taking out the tensors it uses (what
    /// remains is the caller's, e.g. optimiser state).
    ///
    /// # Errors
    /// A missing or misshapen tensor, missing or invalid metadata.
    pub fn from_tensor_file(
        file: &mut TensorFile,
    ) -> Result<(Self, Option<ProprioNormalizer>), WeightsError> {
        let config = file.network_config()?;
        let scan_dims = file.scan_dims()?;
        if config.terrain_encoder == TerrainEncoder::PointNet
            && !(point_net_fits(scan_dims.0) && point_net_fits(scan_dims.1))
        {
            return Err(WeightsError::InvalidMetadata {
                key: SCAN_DIMS_METADATA_KEY.into(),
                message: format!(
                    "PointNet encoders take points of {POINT_DIM} coordinates; \
                     {},{} values are not",
                    scan_dims.0, scan_dims.1
                ),
            });
        }
        if config.terrain_encoder == TerrainEncoder::Cnn
            && !(cnn_fits(&config, scan_dims.0) && cnn_fits(&config, scan_dims.1))
        {
            return Err(WeightsError::InvalidMetadata {
                key: SCAN_DIMS_METADATA_KEY.into(),
                message: format!(
                    "CNN encoders of channels {:?} at strides {:?} take depth images of \
                     {DEPTH_HALF_DIM} values a half; {},{} values are not",
                    config.cnn_channels, config.cnn_strides, scan_dims.0, scan_dims.1
                ),
            });
        }
        let layout = PplLayout::with_scan_dims(&config, scan_dims);
        for network in Network::ALL {
            file.check_encoder(network.name(), layout.encoder(network))?;
        }
        let mut parameters = vec![0.0_f32; layout.parameter_count()];
        for network in Network::ALL {
            file.take_encoder(
                network.name(),
                layout.encoder(network),
                &mut parameters[layout.range(network)],
            )?;
        }
        parameters[layout.log_std_range()]
            .copy_from_slice(&file.take(LOG_STD_TENSOR, &[NUM_JOINTS])?);
        let normalizer = file.take_normalizer()?;
        let networks = PplNetworks::from_layout_parameters(layout, parameters)
            .ok_or_else(|| WeightsError::Serialize("layout size".into()))?;
        Ok((networks, normalizer))
    }

    /// Networks and normaliser from safetensors bytes.
    ///
    /// # Errors
    /// As [`TensorFile::from_bytes`] and [`PplNetworks::from_tensor_file`].
    pub fn from_safetensors(
        bytes: &[u8],
    ) -> Result<(Self, Option<ProprioNormalizer>), WeightsError> {
        Self::from_tensor_file(&mut TensorFile::from_bytes(bytes)?)
    }
}

/// The value of metadata `key` of a weights file; `None` when absent.
fn metadata_value(bytes: &[u8], key: &str) -> Result<Option<String>, WeightsError> {
    let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
        .map_err(|e| WeightsError::Malformed(e.to_string()))?;
    Ok(header.metadata().as_ref().and_then(|m| m.get(key)).cloned())
}

/// The curriculum a weights file carries in its [`CURRICULUM_METADATA_KEY`] metadata;
/// `None` when it carries none.
///
/// # Errors
/// [`WeightsError::Malformed`] for unreadable bytes; [`WeightsError::InvalidMetadata`] when
/// the value is not a curriculum.
pub fn curriculum_in_weights(bytes: &[u8]) -> Result<Option<CurriculumLevels>, WeightsError> {
    let Some(json) = metadata_value(bytes, CURRICULUM_METADATA_KEY)? else {
        return Ok(None);
    };
    serde_json::from_str(&json)
        .map(Some)
        .map_err(|e| WeightsError::InvalidMetadata {
            key: CURRICULUM_METADATA_KEY.to_owned(),
            message: e.to_string(),
        })
}

/// The learner incarnation a weights file carries ([`INCARNATION_METADATA_KEY`]); 0 when it
/// carries none (an exported policy, a bench).
///
/// # Errors
/// [`WeightsError::Malformed`] for unreadable bytes; [`WeightsError::InvalidMetadata`] when
/// the value is not a decimal u64.
pub fn incarnation_in_weights(bytes: &[u8]) -> Result<u64, WeightsError> {
    let Some(text) = metadata_value(bytes, INCARNATION_METADATA_KEY)? else {
        return Ok(0);
    };
    text.parse()
        .map_err(|e: std::num::ParseIntError| WeightsError::InvalidMetadata {
            key: INCARNATION_METADATA_KEY.to_owned(),
            message: e.to_string(),
        })
}

impl PolicyNetworks {
    /// Safetensors bytes of the acting networks (`contents` = `policy`): the weights message.
    ///
    /// # Errors
    /// Never for a consistent layout; see [`TensorFile::to_bytes`].
    pub fn to_safetensors(&self) -> Result<Vec<u8>, WeightsError> {
        self.to_safetensors_for_run(None, None)
    }

    /// As [`PolicyNetworks::to_safetensors`], with the run's curriculum in the
    /// [`CURRICULUM_METADATA_KEY`] metadata and the learner's incarnation in the
    /// [`INCARNATION_METADATA_KEY`] metadata when given (the learner's weights messages).
    ///
    /// # Errors
    /// Never for a consistent layout; see [`TensorFile::to_bytes`].
    pub fn to_safetensors_for_run(
        &self,
        curriculum: Option<&CurriculumLevels>,
        learner_incarnation: Option<u64>,
    ) -> Result<Vec<u8>, WeightsError> {
        let mut metadata = BTreeMap::new();
        if let Some(curriculum) = curriculum {
            let json = serde_json::to_string(curriculum)
                .map_err(|e| WeightsError::Serialize(e.to_string()))?;
            metadata.insert(CURRICULUM_METADATA_KEY.into(), json);
        }
        if let Some(incarnation) = learner_incarnation {
            metadata.insert(INCARNATION_METADATA_KEY.into(), incarnation.to_string());
        }
        self.to_safetensors_with_metadata(metadata)
    }

    /// As [`PolicyNetworks::to_safetensors`], with `metadata` added (an exported policy's
    /// [`super::PolicyContract`] and [`super::PolicyProvenance`], for one).
    ///
    /// # Errors
    /// Never for a consistent layout; see [`TensorFile::to_bytes`].
    pub fn to_safetensors_with_metadata(
        &self,
        metadata: BTreeMap<String, String>,
    ) -> Result<Vec<u8>, WeightsError> {
        let mut file = TensorFile {
            metadata,
            ..TensorFile::default()
        };
        file.put_mlp(
            Network::Estimator.name(),
            self.estimator.shape(),
            self.estimator.parameters(),
        );
        file.put_mlp(
            Network::Actor.name(),
            self.actor.shape(),
            self.actor.parameters(),
        );
        file.put_common(
            CONTENTS_POLICY,
            &self.config,
            &self.log_std,
            self.normalizer.as_ref(),
        );
        file.to_bytes()
    }

    /// The acting networks from a `policy` or a full `ppl_networks` file.
    ///
    /// # Errors
    /// As [`TensorFile::from_bytes`]; a missing or misshapen tensor; missing metadata.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, WeightsError> {
        Self::from_safetensors_with_metadata(bytes).map(|(networks, _)| networks)
    }

    /// As [`PolicyNetworks::from_safetensors`], with the file's metadata (an exported
    /// policy's [`super::PolicyContract`] and [`super::PolicyProvenance`] are in it), from
    /// one parse of the file.
    ///
    /// # Errors
    /// As [`PolicyNetworks::from_safetensors`].
    pub fn from_safetensors_with_metadata(
        bytes: &[u8],
    ) -> Result<(Self, BTreeMap<String, String>), WeightsError> {
        let mut file = TensorFile::from_bytes(bytes)?;
        let config = file.network_config()?;
        let mut mlp = |network: Network| -> Result<_, WeightsError> {
            // The acting networks do not depend on the privileged view.
            let shape = network.shape(&config, super::POLAR_SCAN_DIMS);
            file.check_mlp(network.name(), &shape)?;
            let mut parameters = vec![0.0; shape.parameter_count()];
            file.take_mlp(network.name(), &shape, &mut parameters)?;
            super::mlp::Mlp::from_parameters(shape, parameters)
                .ok_or_else(|| WeightsError::Serialize("layout size".into()))
        };
        let estimator = mlp(Network::Estimator)?;
        let actor = mlp(Network::Actor)?;
        let log_std = file.take(LOG_STD_TENSOR, &[NUM_JOINTS])?;
        let normalizer = file.take_normalizer()?;
        Ok((
            Self {
                config,
                estimator,
                actor,
                log_std,
                normalizer,
            },
            file.metadata,
        ))
    }

    /// Checks that these networks have the `expected` hidden widths. Whether they are
    /// canonicalized (`network.mirror_canonicalization`) is the weights' own: a worker acts
    /// as the learner trained.
    ///
    /// # Errors
    /// [`WeightsError::LayoutMismatch`] naming both layouts.
    pub fn ensure_layout(&self, expected: &NetworkConfig) -> Result<(), WeightsError> {
        if self.config.same_widths(expected) {
            return Ok(());
        }
        Err(WeightsError::LayoutMismatch {
            expected: serde_json::to_string(expected).unwrap_or_default(),
            found: serde_json::to_string(&self.config).unwrap_or_default(),
        })
    }
}

/// The `state_dict` names of convolution `layer` of the CNN encoder `prefix`: weight and
/// bias of `prefix.conv.{2 · layer}` (the ELUs hold the odd indices).
fn conv_tensor_names(prefix: &str, layer: usize) -> [String; 2] {
    let index = MlpShape::sequential_index(layer);
    [
        format!("{prefix}.conv.{index}.weight"),
        format!("{prefix}.conv.{index}.bias"),
    ]
}

/// PyTorch's `Conv2d` weight shape `[out, in, kernel, kernel]`, whose row-major order is the
/// learner's `[out_channels, field_len]`.
fn conv_weight_shape(layer: &Conv2dShape) -> [usize; 4] {
    [
        layer.out_channels,
        layer.in_channels,
        layer.kernel,
        layer.kernel,
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn small_config() -> NetworkConfig {
        NetworkConfig {
            proprio_encoder_hidden: vec![16, 8],
            proprio_decoder_hidden: vec![8],
            ground_encoder_hidden: vec![8],
            space_encoder_hidden: vec![8],
            feature_encoder_hidden: vec![8],
            actor_hidden: vec![16, 8],
            critic_hidden: vec![8],
            ..NetworkConfig::default()
        }
    }

    fn networks() -> PplNetworks<f32> {
        PplNetworks::new(&small_config(), 1.0, &mut ChaCha8Rng::seed_from_u64(5))
    }

    #[test]
    fn weights_messages_carry_the_run_curriculum_and_the_learner_incarnation() {
        let policy = networks().to_policy_networks(None);
        let plain = policy.to_safetensors().expect("policy bytes");
        assert_eq!(curriculum_in_weights(&plain), Ok(None));
        assert_eq!(incarnation_in_weights(&plain), Ok(0));
        let mut levels = CurriculumLevels::default();
        levels.add("flat_tunnel", 4);
        let message = policy
            .to_safetensors_for_run(Some(&levels), Some(u64::MAX - 3))
            .expect("message bytes");
        assert_eq!(curriculum_in_weights(&message), Ok(Some(levels)));
        assert_eq!(incarnation_in_weights(&message), Ok(u64::MAX - 3));
        assert_eq!(
            PolicyNetworks::from_safetensors(&message).expect("policy"),
            policy
        );
        // A value that is not a u64 is refused with its key named.
        let mut file = TensorFile::from_bytes(&plain).expect("parse");
        file.metadata
            .insert(INCARNATION_METADATA_KEY.into(), "-1".to_owned());
        let forged = file.to_bytes().expect("bytes");
        assert!(matches!(
            incarnation_in_weights(&forged),
            Err(WeightsError::InvalidMetadata { key, .. }) if key == INCARNATION_METADATA_KEY
        ));
    }

    #[test]
    fn full_file_round_trips_exactly_with_pytorch_names() {
        let networks = networks();
        let mut normalizer = ProprioNormalizer::default();
        normalizer.update(&[0.5; PROPRIO_DIM * 3]);
        let bytes = networks
            .to_safetensors(Some(&normalizer))
            .expect("serialise");
        let file = TensorFile::from_bytes(&bytes).expect("parse");
        assert_eq!(file.tensors["actor.0.weight"].shape, vec![16, 74]);
        assert_eq!(file.tensors["actor.4.bias"].shape, vec![12]);
        assert_eq!(file.tensors["critic.2.weight"].shape, vec![1, 8]);
        assert_eq!(file.tensors["log_std"].shape, vec![12]);
        assert!(
            !file.tensors.contains_key("actor.1.weight"),
            "ELU has no parameters"
        );
        let (loaded, loaded_normalizer) = PplNetworks::from_safetensors(&bytes).expect("load");
        assert_eq!(loaded, networks);
        assert_eq!(loaded_normalizer, Some(normalizer.clone()));
        let policy = networks.to_policy_networks(Some(normalizer));
        assert_eq!(
            PolicyNetworks::from_safetensors(&bytes).expect("policy from full"),
            policy
        );
        let policy_bytes = policy.to_safetensors().expect("policy bytes");
        assert_eq!(
            PolicyNetworks::from_safetensors(&policy_bytes).expect("policy"),
            policy
        );
        assert!(matches!(
            PplNetworks::from_safetensors(&policy_bytes),
            Err(WeightsError::MissingTensor(name)) if name.starts_with("estimator") || name.starts_with("decoder")
        ));
    }

    /// w/o MLP's PointNet encoders: each is two stacks, `point_mlp` and `head`, and the file
    /// loads back exactly; a file that pairs PointNet encoders with scans that are not points
    /// is refused, not a panic.
    #[test]
    fn point_net_encoders_round_trip_and_need_points() {
        let config = NetworkConfig {
            terrain_encoder: TerrainEncoder::PointNet,
            point_mlp_hidden: vec![4],
            point_feature_dim: 6,
            ..small_config()
        };
        let layout = PplLayout::with_scan_dims(&config, (2160, 2160));
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let networks: PplNetworks<f32> = PplNetworks::with_layout(layout, 1.0, &mut rng);
        let bytes = networks.to_safetensors(None).expect("serialise");
        let file = TensorFile::from_bytes(&bytes).expect("parse");
        assert_eq!(
            file.tensors["ground_encoder.point_mlp.0.weight"].shape,
            vec![4, 3]
        );
        assert_eq!(
            file.tensors["space_encoder.point_mlp.2.weight"].shape,
            vec![6, 4]
        );
        assert_eq!(
            file.tensors["ground_encoder.head.0.weight"].shape[1], 6,
            "the head takes the pooled features"
        );
        assert!(!file.tensors.contains_key("ground_encoder.0.weight"));
        let (loaded, _) = PplNetworks::from_safetensors(&bytes).expect("load");
        assert_eq!(loaded, networks);

        let mut file = TensorFile::from_bytes(&bytes).expect("parse");
        file.metadata
            .insert(SCAN_DIMS_METADATA_KEY.into(), "187,0".into());
        let error = PplNetworks::from_safetensors(&file.to_bytes().expect("bytes"))
            .expect_err("no points in the space half");
        assert!(
            matches!(&error, WeightsError::InvalidMetadata { key, message } if key == SCAN_DIMS_METADATA_KEY && message.contains("187,0")),
            "{error}"
        );
    }

    /// DIS's CNN encoders: the convolutions are PyTorch `Conv2d` tensors `[out, in, 3, 3]`
    /// under `conv`, the head under `head`, and the file loads back exactly; a file that
    /// pairs CNN encoders with scans that are not depth images is refused, naming the key.
    #[test]
    fn cnn_encoders_round_trip_and_need_depth_images() {
        let config = NetworkConfig {
            terrain_encoder: TerrainEncoder::Cnn,
            cnn_channels: vec![2, 3],
            cnn_strides: vec![1, 2],
            ..small_config()
        };
        let layout = PplLayout::with_scan_dims(&config, (512, 512));
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let networks: PplNetworks<f32> = PplNetworks::with_layout(layout, 1.0, &mut rng);
        let bytes = networks.to_safetensors(None).expect("serialise");
        let file = TensorFile::from_bytes(&bytes).expect("parse");
        assert_eq!(
            file.tensors["ground_encoder.conv.0.weight"].shape,
            vec![2, 1, 3, 3]
        );
        assert_eq!(
            file.tensors["space_encoder.conv.2.weight"].shape,
            vec![3, 2, 3, 3]
        );
        assert_eq!(file.tensors["space_encoder.conv.2.bias"].shape, vec![3]);
        assert_eq!(
            file.tensors["ground_encoder.head.0.weight"].shape[1],
            4 * 3 * 2 * 6,
            "the head takes four cameras' 3 channels at 2 × 6 positions"
        );
        let (loaded, _) = PplNetworks::from_safetensors(&bytes).expect("load");
        assert_eq!(loaded, networks);

        for dims in ["720,720", "187,0"] {
            let mut file = TensorFile::from_bytes(&bytes).expect("parse");
            file.metadata
                .insert(SCAN_DIMS_METADATA_KEY.into(), dims.into());
            let error = PplNetworks::from_safetensors(&file.to_bytes().expect("bytes"))
                .expect_err("no depth images");
            assert!(
                matches!(&error, WeightsError::InvalidMetadata { key, message } if key == SCAN_DIMS_METADATA_KEY && message.contains(dims)),
                "{error}"
            );
        }
    }

    #[test]
    fn a_layout_the_file_cannot_fill_is_refused_before_allocating() {
        let policy = networks().to_policy_networks(None);
        let bytes = policy.to_safetensors().expect("bytes");
        let huge = |widths: &str| {
            let mut file = TensorFile::from_bytes(&bytes).expect("parse");
            let mut config = small_config();
            config.actor_hidden = serde_json::from_str(widths).expect("widths");
            file.metadata.insert(
                "network".into(),
                serde_json::to_string(&config).expect("json"),
            );
            PolicyNetworks::from_safetensors(&file.to_bytes().expect("bytes"))
        };
        // Widths past the bound: refused by the metadata check.
        let error = huge("[1000000000, 1000000000]").expect_err("absurd widths");
        assert!(
            matches!(&error, WeightsError::InvalidMetadata { key, message } if key == "network" && message.contains("network.actor_hidden")),
            "{error}"
        );
        // Allowed widths whose parameters the file does not hold: refused by the first
        // layer's shape before the 8192² × 8 allocation.
        let error = huge("[8192, 8192, 8192, 8192, 8192, 8192, 8192, 8192]").expect_err("big");
        assert!(
            matches!(&error, WeightsError::WrongShape { name, .. } if name == "actor.0.weight"),
            "{error}"
        );
    }

    #[test]
    fn every_damage_is_a_clear_error() {
        let bytes = networks().to_safetensors(None).expect("serialise");
        // Truncated.
        let err = PplNetworks::from_safetensors(&bytes[..bytes.len() - 10]).expect_err("truncated");
        assert!(matches!(err, WeightsError::Malformed(_)), "{err}");
        assert!(matches!(
            PplNetworks::from_safetensors(&bytes[..5]),
            Err(WeightsError::Malformed(_))
        ));
        // A flipped data byte fails the checksum.
        let mut flipped = bytes.clone();
        let last = flipped.len() - 1;
        flipped[last] ^= 0x40;
        let err = PplNetworks::from_safetensors(&flipped).expect_err("flipped");
        assert!(
            matches!(err, WeightsError::ChecksumMismatch { .. }),
            "{err}"
        );
        // A missing tensor, a wrong shape, a foreign file, a future version.
        let mut file = TensorFile::from_bytes(&bytes).expect("parse");
        file.tensors.remove("critic.0.bias");
        let err =
            PplNetworks::from_safetensors(&file.to_bytes().expect("bytes")).expect_err("missing");
        assert_eq!(err, WeightsError::MissingTensor("critic.0.bias".into()));
        let mut file = TensorFile::from_bytes(&bytes).expect("parse");
        file.insert("actor.0.weight", vec![74, 16], vec![0.0; 74 * 16]);
        let err =
            PplNetworks::from_safetensors(&file.to_bytes().expect("bytes")).expect_err("shape");
        assert!(
            matches!(err, WeightsError::WrongShape { ref name, .. } if name == "actor.0.weight"),
            "{err}"
        );
        assert!(err.to_string().contains("[74, 16]"));
        let foreign = safetensors::serialize(
            [(
                "x",
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![1], &[0u8; 4])
                    .expect("view"),
            )],
            None,
        )
        .expect("foreign");
        assert_eq!(
            PplNetworks::from_safetensors(&foreign).expect_err("foreign"),
            WeightsError::ForeignFormat { found: None }
        );
        let needle = b"\"format_version\":\"1\"";
        let at = bytes
            .windows(needle.len())
            .position(|w| w == needle)
            .expect("version in header");
        let mut future = bytes.clone();
        future[at + needle.len() - 2] = b'9';
        assert!(matches!(
            PplNetworks::from_safetensors(&future),
            Err(WeightsError::UnsupportedVersion { found, .. }) if found == "9"
        ));
        let policy = networks().to_policy_networks(None);
        assert!(policy.ensure_layout(&small_config()).is_ok());
        assert!(matches!(
            policy.ensure_layout(&NetworkConfig::default()),
            Err(WeightsError::LayoutMismatch { .. })
        ));
    }
}
