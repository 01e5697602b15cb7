//! Network sizes (SPEC §4). Input and output widths are fixed by the layout
//! ([`crate::layout`]); the hidden widths are configurable.

use serde::{Deserialize, Serialize};

/// Hidden-layer widths of every network; all use ELU.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Proprioception encoder 210 → hidden → 29. Default [256, 128].
    pub proprio_encoder_hidden: Vec<usize>,
    /// Proprioception decoder 29 → hidden → 42. Default [64, 128].
    pub proprio_decoder_hidden: Vec<usize>,
    /// Ground encoder 720 → hidden → 187. Default [256, 128].
    pub ground_encoder_hidden: Vec<usize>,
    /// Space encoder 720 → hidden → 90. Default [256, 128].
    pub space_encoder_hidden: Vec<usize>,
    /// Feature encoder 277 → hidden → 20. Default [128].
    pub feature_encoder_hidden: Vec<usize>,
    /// Actor 74 → hidden → 12. Default [512, 256, 128].
    pub actor_hidden: Vec<usize>,
    /// Critic 350 → hidden → 1. Default [512, 256, 128].
    pub critic_hidden: Vec<usize>,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            proprio_encoder_hidden: vec![256, 128],
            proprio_decoder_hidden: vec![64, 128],
            ground_encoder_hidden: vec![256, 128],
            space_encoder_hidden: vec![256, 128],
            feature_encoder_hidden: vec![128],
            actor_hidden: vec![512, 256, 128],
            critic_hidden: vec![512, 256, 128],
        }
    }
}
