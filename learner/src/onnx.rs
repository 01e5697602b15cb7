//! ONNX export of the deployed graph (issue 20): `learner export --format onnx`.
//!
//! The graph is what runs on the robot each control tick, PPL's deployed part (SPEC §4):
//!
//! ```text
//! history [N, 210] ─(normaliser)─ estimator MLP ─ estimate [N, 29] ─┐
//! proprio [N, 42] ─(normaliser)─┐                                   │ [v̂, sigmoid(ĉ), ẑ]
//! command [N, 3] ───────────────┴─ concat ──────────────────────────┴─ actor MLP ─ action_mean [N, 12]
//! joint_targets [N, 12] = default_joint_pos + 0.25 · clip(action_mean, ±ACTION_CLIP)   (eq. 2)
//! ```
//!
//! A canonicalized policy (`network.mirror_canonicalization`) adds `Gather`/`Mul`/`Where`
//! nodes around both MLPs: rows with command v_y < 0 go through the networks mirrored
//! (`common::symmetry`), and their action mean and estimate come out mirrored back.
//!
//! Dense layers are `Gemm` (transB = 1, the `nn.Linear` layout of the safetensors weights),
//! activations `Elu` (α = 1); opset 17, IR version 8. The model's `metadata_props` carry what
//! running it needs (layout version, action scale and clip, default pose, policy version,
//! run id). The protobuf messages are the subset of `onnx.proto` the graph uses, encoded by
//! `prost`; field numbers are `onnx.proto`'s.

use common::layout::{
    ACTION_SCALE, ACTOR_INPUT_DIM, COMMAND_DIM, ESTIMATE_COLLISION_LOGITS, ESTIMATE_DIM,
    ESTIMATE_LATENT, ESTIMATE_VELOCITY, HISTORY_DIM, HISTORY_LEN, NUM_JOINTS, PROPRIO_DIM,
};
use common::nn::{Mlp, PolicyNetworks, NORMALIZER_EPSILON};
use common::proprioception::ACTION_CLIP;
use common::symmetry::{Mirror, SignedPermutation};
use prost::Message;

/// ONNX IR version written (ONNX 1.13+ reads it; onnxruntime ≥ 1.14).
pub const IR_VERSION: i64 = 8;
/// The default-domain operator set the graph uses.
pub const OPSET_VERSION: i64 = 17;
/// `metadata_props` key of the observation layout's version: a consumer refuses a model whose
/// inputs it does not lay out the same way (the safetensors export's key too).
pub use common::nn::OBSERVATION_LAYOUT_KEY as LAYOUT_VERSION_KEY;
/// The observation layout this export's inputs follow (SPEC §3: o_p 42, five frames oldest
/// first, command 3), as the safetensors export declares it.
pub use common::nn::OBSERVATION_LAYOUT_VERSION as LAYOUT_VERSION;

/// `onnx.ModelProto` (the fields written).
#[derive(Clone, PartialEq, Message)]
pub struct ModelProto {
    /// IR version.
    #[prost(int64, tag = "1")]
    pub ir_version: i64,
    /// Producer's name.
    #[prost(string, tag = "2")]
    pub producer_name: String,
    /// Producer's version.
    #[prost(string, tag = "3")]
    pub producer_version: String,
    /// Model version (the policy version).
    #[prost(int64, tag = "5")]
    pub model_version: i64,
    /// Free text.
    #[prost(string, tag = "6")]
    pub doc_string: String,
    /// The graph.
    #[prost(message, optional, tag = "7")]
    pub graph: Option<GraphProto>,
    /// Operator sets.
    #[prost(message, repeated, tag = "8")]
    pub opset_import: Vec<OperatorSetIdProto>,
    /// Key–value metadata.
    #[prost(message, repeated, tag = "14")]
    pub metadata_props: Vec<StringStringEntryProto>,
}

/// `onnx.OperatorSetIdProto`.
#[derive(Clone, PartialEq, Message)]
pub struct OperatorSetIdProto {
    /// Domain ("" is the default ONNX domain).
    #[prost(string, tag = "1")]
    pub domain: String,
    /// Version.
    #[prost(int64, tag = "2")]
    pub version: i64,
}

/// `onnx.StringStringEntryProto`.
#[derive(Clone, PartialEq, Message)]
pub struct StringStringEntryProto {
    /// Key.
    #[prost(string, tag = "1")]
    pub key: String,
    /// Value.
    #[prost(string, tag = "2")]
    pub value: String,
}

/// `onnx.GraphProto`.
#[derive(Clone, PartialEq, Message)]
pub struct GraphProto {
    /// Nodes in topological order.
    #[prost(message, repeated, tag = "1")]
    pub node: Vec<NodeProto>,
    /// Name.
    #[prost(string, tag = "2")]
    pub name: String,
    /// Constant tensors (weights).
    #[prost(message, repeated, tag = "5")]
    pub initializer: Vec<TensorProto>,
    /// Free text.
    #[prost(string, tag = "10")]
    pub doc_string: String,
    /// Graph inputs.
    #[prost(message, repeated, tag = "11")]
    pub input: Vec<ValueInfoProto>,
    /// Graph outputs.
    #[prost(message, repeated, tag = "12")]
    pub output: Vec<ValueInfoProto>,
}

/// `onnx.NodeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct NodeProto {
    /// Input value names.
    #[prost(string, repeated, tag = "1")]
    pub input: Vec<String>,
    /// Output value names.
    #[prost(string, repeated, tag = "2")]
    pub output: Vec<String>,
    /// Node name.
    #[prost(string, tag = "3")]
    pub name: String,
    /// Operator.
    #[prost(string, tag = "4")]
    pub op_type: String,
    /// Attributes.
    #[prost(message, repeated, tag = "5")]
    pub attribute: Vec<AttributeProto>,
}

/// `onnx.AttributeProto` (float and int attributes).
#[derive(Clone, PartialEq, Message)]
pub struct AttributeProto {
    /// Name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// Float value.
    #[prost(float, tag = "2")]
    pub f: f32,
    /// Integer value.
    #[prost(int64, tag = "3")]
    pub i: i64,
    /// Which value is set: 1 FLOAT, 2 INT.
    #[prost(int32, tag = "20")]
    pub r#type: i32,
}

/// `onnx.TensorProto` (f32 and i64 tensors, data in `raw_data`, little-endian).
#[derive(Clone, PartialEq, Message)]
pub struct TensorProto {
    /// Shape.
    #[prost(int64, repeated, tag = "1")]
    pub dims: Vec<i64>,
    /// Element type: 1 FLOAT, 7 INT64.
    #[prost(int32, tag = "2")]
    pub data_type: i32,
    /// Name.
    #[prost(string, tag = "8")]
    pub name: String,
    /// Little-endian element bytes.
    #[prost(bytes = "vec", tag = "9")]
    pub raw_data: Vec<u8>,
}

/// `onnx.ValueInfoProto`.
#[derive(Clone, PartialEq, Message)]
pub struct ValueInfoProto {
    /// Name.
    #[prost(string, tag = "1")]
    pub name: String,
    /// Type.
    #[prost(message, optional, tag = "2")]
    pub r#type: Option<TypeProto>,
}

/// `onnx.TypeProto` (tensor types only).
#[derive(Clone, PartialEq, Message)]
pub struct TypeProto {
    /// A tensor type.
    #[prost(message, optional, tag = "1")]
    pub tensor_type: Option<TensorTypeProto>,
}

/// `onnx.TypeProto.Tensor`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorTypeProto {
    /// Element type (1 FLOAT).
    #[prost(int32, tag = "1")]
    pub elem_type: i32,
    /// Shape.
    #[prost(message, optional, tag = "2")]
    pub shape: Option<TensorShapeProto>,
}

/// `onnx.TensorShapeProto`.
#[derive(Clone, PartialEq, Message)]
pub struct TensorShapeProto {
    /// Dimensions.
    #[prost(message, repeated, tag = "1")]
    pub dim: Vec<DimensionProto>,
}

/// `onnx.TensorShapeProto.Dimension`: a fixed size or a named (batch) one.
#[derive(Clone, PartialEq, Message)]
pub struct DimensionProto {
    /// Fixed size.
    #[prost(int64, optional, tag = "1")]
    pub dim_value: Option<i64>,
    /// Symbolic name.
    #[prost(string, optional, tag = "2")]
    pub dim_param: Option<String>,
}

const FLOAT: i32 = 1;
const INT64: i32 = 7;
const ATTRIBUTE_FLOAT: i32 = 1;
const ATTRIBUTE_INT: i32 = 2;

/// What the exported model's metadata records beside the networks.
#[derive(Debug, Clone, PartialEq)]
pub struct OnnxExportInfo {
    /// Default joint positions (rad, Unitree order): eq. 2's offset.
    pub default_joint_pos_rad: [f32; NUM_JOINTS],
    /// The policy version the weights are (learner iteration).
    pub policy_version: u64,
    /// The run id of the learner that trained them.
    pub run_id: String,
}

/// The graph under construction: nodes, weights, fresh value names.
#[derive(Default)]
struct Builder {
    nodes: Vec<NodeProto>,
    initializers: Vec<TensorProto>,
}

impl Builder {
    fn node(
        &mut self,
        op_type: &str,
        inputs: &[&str],
        output: &str,
        attributes: Vec<AttributeProto>,
    ) {
        self.nodes.push(NodeProto {
            input: inputs.iter().map(|s| (*s).to_owned()).collect(),
            output: vec![output.to_owned()],
            name: format!("{op_type}_{}", self.nodes.len()),
            op_type: op_type.to_owned(),
            attribute: attributes,
        });
    }

    fn float_tensor(&mut self, name: &str, dims: &[usize], values: &[f32]) {
        debug_assert_eq!(dims.iter().product::<usize>(), values.len());
        self.initializers.push(TensorProto {
            dims: dims.iter().map(|&d| d as i64).collect(),
            data_type: FLOAT,
            name: name.to_owned(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
    }

    fn int_tensor(&mut self, name: &str, values: &[i64]) {
        self.initializers.push(TensorProto {
            dims: vec![values.len() as i64],
            data_type: INT64,
            name: name.to_owned(),
            raw_data: values.iter().flat_map(|v| v.to_le_bytes()).collect(),
        });
    }

    /// An MLP (`Gemm` + `Elu` per hidden layer, `Gemm` last) from `input`; returns the name
    /// of its output. Weight names are the safetensors' (`actor.0.weight`, …).
    fn mlp(&mut self, prefix: &str, mlp: &Mlp<f32>, input: &str) -> String {
        let shape = mlp.shape();
        let mut current = input.to_owned();
        for layer in 0..shape.num_layers() {
            let (input_dim, output_dim) = shape.layer_dims(layer);
            let index = common::nn::MlpShape::sequential_index(layer);
            let weight = format!("{prefix}.{index}.weight");
            let bias = format!("{prefix}.{index}.bias");
            self.float_tensor(
                &weight,
                &[output_dim, input_dim],
                &mlp.parameters()[shape.weight_range(layer)],
            );
            self.float_tensor(
                &bias,
                &[output_dim],
                &mlp.parameters()[shape.bias_range(layer)],
            );
            let linear = format!("{prefix}.{index}.out");
            self.node(
                "Gemm",
                &[&current, &weight, &bias],
                &linear,
                vec![int_attribute("transB", 1)],
            );
            current = linear;
            if layer + 1 < shape.num_layers() {
                let activated = format!("{prefix}.{}.out", index + 1);
                self.node(
                    "Elu",
                    &[&current],
                    &activated,
                    vec![float_attribute("alpha", 1.0)],
                );
                current = activated;
            }
        }
        current
    }

    /// `output = where(condition, M input, input)` for a signed permutation M along axis 1:
    /// `Gather` by M's sources, `Mul` by its signs, `Where` on the `[batch, 1]` condition.
    fn mirrored_where(
        &mut self,
        input: &str,
        mirror: &SignedPermutation,
        condition: &str,
        output: &str,
    ) {
        let (sources, signs): (Vec<i64>, Vec<f32>) = (0..mirror.len())
            .map(|i| {
                let (source, sign) = mirror.entry(i);
                (source as i64, sign)
            })
            .unzip();
        let indices = format!("{output}.mirror_sources");
        let sign = format!("{output}.mirror_signs");
        let gathered = format!("{output}.gathered");
        let image = format!("{output}.mirror_image");
        self.int_tensor(&indices, &sources);
        self.float_tensor(&sign, &[signs.len()], &signs);
        self.node(
            "Gather",
            &[input, &indices],
            &gathered,
            vec![int_attribute("axis", 1)],
        );
        self.node("Mul", &[&gathered, &sign], &image, Vec::new());
        self.node("Where", &[condition, &image, input], output, Vec::new());
    }

    /// `input[:, start..end]` (axis 1).
    fn slice(&mut self, input: &str, start: usize, end: usize, output: &str) {
        let starts = format!("{output}.starts");
        let ends = format!("{output}.ends");
        let axes = format!("{output}.axes");
        self.int_tensor(&starts, &[start as i64]);
        self.int_tensor(&ends, &[end as i64]);
        self.int_tensor(&axes, &[1]);
        self.node("Slice", &[input, &starts, &ends, &axes], output, Vec::new());
    }
}

fn int_attribute(name: &str, value: i64) -> AttributeProto {
    AttributeProto {
        name: name.to_owned(),
        i: value,
        r#type: ATTRIBUTE_INT,
        ..AttributeProto::default()
    }
}

fn float_attribute(name: &str, value: f32) -> AttributeProto {
    AttributeProto {
        name: name.to_owned(),
        f: value,
        r#type: ATTRIBUTE_FLOAT,
        ..AttributeProto::default()
    }
}

/// A float tensor value `[batch, width]` with a symbolic batch dimension.
fn batch_value(name: &str, width: usize) -> ValueInfoProto {
    ValueInfoProto {
        name: name.to_owned(),
        r#type: Some(TypeProto {
            tensor_type: Some(TensorTypeProto {
                elem_type: FLOAT,
                shape: Some(TensorShapeProto {
                    dim: vec![
                        DimensionProto {
                            dim_value: None,
                            dim_param: Some("batch".to_owned()),
                        },
                        DimensionProto {
                            dim_value: Some(width as i64),
                            dim_param: None,
                        },
                    ],
                }),
            }),
        }),
    }
}

/// The deployed graph of `policy` as ONNX model bytes: inputs `history [batch, 210]`,
/// `proprio [batch, 42]`, `command [batch, 3]` (the same tensors as
/// [`PolicyNetworks::forward`]); outputs `action_mean [batch, 12]`, `estimate [batch, 29]`
/// (raw: v̂, collision logits ĉ, ẑ) and `joint_targets [batch, 12]` (rad, eq. 2).
pub fn policy_to_onnx(policy: &PolicyNetworks, info: &OnnxExportInfo) -> Vec<u8> {
    let mut graph = Builder::default();
    // A canonicalized policy (`network.mirror_canonicalization`) runs its networks on the
    // mirror image of every row commanded to the right (v_y < 0) and mirrors the outputs
    // back, as `PolicyNetworks::forward` does.
    let canonical = policy.config().mirror_canonicalization;
    let mirror = Mirror::go2();
    let (history_in, proprio_in, command_in) = if canonical {
        graph.slice("command", 1, 2, "command.lateral");
        graph.float_tensor("zero", &[], &[0.0]);
        graph.node(
            "Less",
            &["command.lateral", "zero"],
            "right_half",
            Vec::new(),
        );
        graph.mirrored_where(
            "history",
            &mirror.history,
            "right_half",
            "history.canonical",
        );
        graph.mirrored_where(
            "proprio",
            &mirror.proprio,
            "right_half",
            "proprio.canonical",
        );
        graph.mirrored_where(
            "command",
            &mirror.command,
            "right_half",
            "command.canonical",
        );
        (
            "history.canonical",
            "proprio.canonical",
            "command.canonical",
        )
    } else {
        ("history", "proprio", "command")
    };
    // The normaliser (rsl_rl's EmpiricalNormalization): (x − μ) / (σ + ε) per o_p element,
    // the same statistics for each history frame and the actor's o_p.
    let (history, proprio) = match policy.normalizer() {
        Some(normalizer) => {
            let scale: Vec<f32> = normalizer
                .variance
                .iter()
                .map(|v| 1.0 / (v.sqrt() + NORMALIZER_EPSILON))
                .collect();
            let repeat = |values: &[f32]| -> Vec<f32> {
                (0..HISTORY_LEN)
                    .flat_map(|_| values.iter().copied())
                    .collect()
            };
            graph.float_tensor("normalizer.mean", &[PROPRIO_DIM], &normalizer.mean);
            graph.float_tensor("normalizer.inverse_std", &[PROPRIO_DIM], &scale);
            graph.float_tensor(
                "normalizer.history_mean",
                &[HISTORY_DIM],
                &repeat(&normalizer.mean),
            );
            graph.float_tensor(
                "normalizer.history_inverse_std",
                &[HISTORY_DIM],
                &repeat(&scale),
            );
            graph.node(
                "Sub",
                &[history_in, "normalizer.history_mean"],
                "history.centred",
                Vec::new(),
            );
            graph.node(
                "Mul",
                &["history.centred", "normalizer.history_inverse_std"],
                "history.normalized",
                Vec::new(),
            );
            graph.node(
                "Sub",
                &[proprio_in, "normalizer.mean"],
                "proprio.centred",
                Vec::new(),
            );
            graph.node(
                "Mul",
                &["proprio.centred", "normalizer.inverse_std"],
                "proprio.normalized",
                Vec::new(),
            );
            ("history.normalized", "proprio.normalized")
        }
        None => (history_in, proprio_in),
    };
    let estimate_out = graph.mlp("estimator", policy.estimator(), history);
    graph.slice(
        &estimate_out,
        ESTIMATE_VELOCITY.start,
        ESTIMATE_VELOCITY.end,
        "velocity",
    );
    graph.slice(
        &estimate_out,
        ESTIMATE_COLLISION_LOGITS.start,
        ESTIMATE_COLLISION_LOGITS.end,
        "collision_logits",
    );
    graph.slice(
        &estimate_out,
        ESTIMATE_LATENT.start,
        ESTIMATE_LATENT.end,
        "latent",
    );
    graph.node(
        "Sigmoid",
        &["collision_logits"],
        "collision_probabilities",
        Vec::new(),
    );
    graph.node(
        "Concat",
        &[
            proprio,
            command_in,
            "velocity",
            "collision_probabilities",
            "latent",
        ],
        "actor_input",
        vec![int_attribute("axis", 1)],
    );
    let mean_out = graph.mlp("actor", policy.actor(), "actor_input");
    if canonical {
        graph.mirrored_where(&estimate_out, &mirror.estimate, "right_half", "estimate");
        graph.mirrored_where(&mean_out, &mirror.actions, "right_half", "action_mean");
    } else {
        graph.node("Identity", &[&estimate_out], "estimate", Vec::new());
        graph.node("Identity", &[&mean_out], "action_mean", Vec::new());
    }
    // Eq. 2: q* = q_default + scale · clip(a).
    graph.float_tensor("action_clip_low", &[], &[-ACTION_CLIP]);
    graph.float_tensor("action_clip_high", &[], &[ACTION_CLIP]);
    graph.float_tensor("action_scale", &[], &[ACTION_SCALE]);
    graph.float_tensor(
        "default_joint_pos",
        &[NUM_JOINTS],
        &info.default_joint_pos_rad,
    );
    graph.node(
        "Clip",
        &["action_mean", "action_clip_low", "action_clip_high"],
        "action_clipped",
        Vec::new(),
    );
    graph.node(
        "Mul",
        &["action_clipped", "action_scale"],
        "action_offset",
        Vec::new(),
    );
    graph.node(
        "Add",
        &["action_offset", "default_joint_pos"],
        "joint_targets",
        Vec::new(),
    );

    let metadata = [
        (LAYOUT_VERSION_KEY, LAYOUT_VERSION.to_owned()),
        ("policy_version", info.policy_version.to_string()),
        ("run_id", info.run_id.clone()),
        ("action_scale", ACTION_SCALE.to_string()),
        ("action_clip", ACTION_CLIP.to_string()),
        (
            "default_joint_pos_rad",
            serde_json::to_string(&info.default_joint_pos_rad.to_vec()).unwrap_or_default(),
        ),
        (
            "network",
            serde_json::to_string(policy.config()).unwrap_or_default(),
        ),
        (
            "inputs",
            format!(
                "history [batch, {HISTORY_DIM}] (five o_p frames, oldest first), proprio [batch, \
                 {PROPRIO_DIM}] (o_t), command [batch, {COMMAND_DIM}] (scaled)"
            ),
        ),
    ];
    let model = ModelProto {
        ir_version: IR_VERSION,
        producer_name: "ppl-rs".to_owned(),
        producer_version: env!("CARGO_PKG_VERSION").to_owned(),
        model_version: i64::try_from(info.policy_version).unwrap_or(i64::MAX),
        doc_string: "PPL deployed policy: estimator + actor, history in, joint targets out"
            .to_owned(),
        graph: Some(GraphProto {
            node: graph.nodes,
            name: "ppl_policy".to_owned(),
            initializer: graph.initializers,
            doc_string: String::new(),
            input: vec![
                batch_value("history", HISTORY_DIM),
                batch_value("proprio", PROPRIO_DIM),
                batch_value("command", COMMAND_DIM),
            ],
            output: vec![
                batch_value("action_mean", NUM_JOINTS),
                batch_value("estimate", ESTIMATE_DIM),
                batch_value("joint_targets", NUM_JOINTS),
            ],
        }),
        opset_import: vec![OperatorSetIdProto {
            domain: String::new(),
            version: OPSET_VERSION,
        }],
        metadata_props: metadata
            .into_iter()
            .map(|(key, value)| StringStringEntryProto {
                key: key.to_owned(),
                value,
            })
            .collect(),
    };
    debug_assert_eq!(ACTOR_INPUT_DIM, PROPRIO_DIM + COMMAND_DIM + ESTIMATE_DIM);
    model.encode_to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::NetworkConfig;
    use common::nn::PplNetworks;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn policy() -> PolicyNetworks {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let networks: PplNetworks<f32> = PplNetworks::new(&NetworkConfig::default(), 0.8, &mut rng);
        networks.to_policy_networks(None)
    }

    #[test]
    fn the_model_decodes_back_with_every_weight_and_the_metadata() {
        let policy = policy();
        let info = OnnxExportInfo {
            default_joint_pos_rad: [0.1; NUM_JOINTS],
            policy_version: 42,
            run_id: "run-1".to_owned(),
        };
        let bytes = policy_to_onnx(&policy, &info);
        let model = ModelProto::decode(bytes.as_slice()).expect("decodes");
        assert_eq!(model.ir_version, IR_VERSION);
        assert_eq!(model.model_version, 42);
        let graph = model.graph.expect("graph");
        let weights: usize = graph
            .initializer
            .iter()
            .filter(|t| t.name.starts_with("estimator.") || t.name.starts_with("actor."))
            .map(|t| t.raw_data.len() / 4)
            .sum();
        assert_eq!(
            weights,
            policy.estimator().parameters().len() + policy.actor().parameters().len()
        );
        let names: Vec<&str> = graph.output.iter().map(|o| o.name.as_str()).collect();
        assert_eq!(names, ["action_mean", "estimate", "joint_targets"]);
        let layout = model
            .metadata_props
            .iter()
            .find(|entry| entry.key == LAYOUT_VERSION_KEY)
            .expect("layout version");
        assert_eq!(layout.value, LAYOUT_VERSION);
        // Every node's inputs are graph inputs, weights or earlier outputs.
        let mut known: Vec<String> = graph.input.iter().map(|i| i.name.clone()).collect();
        known.extend(graph.initializer.iter().map(|t| t.name.clone()));
        for node in &graph.node {
            for input in &node.input {
                assert!(
                    known.contains(input),
                    "{} reads {input} before it exists",
                    node.name
                );
            }
            known.extend(node.output.iter().cloned());
        }
    }
}
