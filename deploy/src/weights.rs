//! Signed policy weights: only weights signed by a trusted ed25519 key, of the configured
//! network layout and with finite values, ever reach the controller; the store keeps recent
//! versions for one-command rollback and pinning.
//!
//! # The signed envelope
//!
//! | bytes    | content                                                     |
//! |----------|-------------------------------------------------------------|
//! | 0..8     | magic `PPLWSIG1`                                            |
//! | 8..16    | policy version, `u64` little-endian                         |
//! | 16..80   | ed25519 signature (RFC 8032, 64 bytes)                      |
//! | 80..     | the safetensors file ([`common::nn::PolicyNetworks`] format) |
//!
//! The signature is over [`SIGNATURE_DOMAIN`] ‖ version (8 bytes, LE) ‖ safetensors bytes,
//! so neither the version nor the weights can be changed, and a signature made for another
//! purpose with the same key does not verify. Verification is `verify_strict` (no
//! malleable signatures, no weak keys).
//!
//! The envelope travels as the payload of a weights message or as a `.ppls` file; keys are
//! 32-byte ed25519 public keys written as 64 hex digits in the deploy config. Keys are made
//! from a 32-byte seed ([`WeightsSigningKey::from_seed`]), which ops keep secret on the
//! learner host.

use crate::config::DeployConfig;
use common::config::NetworkConfig;
use common::nn::{PolicyContract, PolicyNetworks, WeightsError};
use ed25519_dalek::{Signature, Signer, SigningKey, VerifyingKey};
use std::fmt;
use std::sync::Arc;

/// First 8 bytes of a signed envelope.
pub const SIGNED_WEIGHTS_MAGIC: [u8; 8] = *b"PPLWSIG1";
/// Bytes before the safetensors payload: magic, version, signature.
pub const SIGNED_WEIGHTS_HEADER_LEN: usize = 80;
/// Prefix of every signed message (domain separation).
pub const SIGNATURE_DOMAIN: &[u8] = b"ppl-rs signed policy weights v1\0";

/// Why weights were refused; each message says what to fix.
#[derive(Debug, thiserror::Error)]
pub enum WeightsRefused {
    /// The bytes are not a signed envelope (e.g. a bare safetensors file).
    #[error("weights are unsigned: the envelope magic PPLWSIG1 is missing")]
    Unsigned,
    /// The envelope ends inside its header.
    #[error("signed envelope of {len} bytes is shorter than its 80-byte header")]
    TruncatedEnvelope {
        /// Bytes received.
        len: usize,
    },
    /// No configured key verifies the signature.
    #[error(
        "signature of version {version} does not verify under any trusted key (trusted: {trusted})"
    )]
    UntrustedSignature {
        /// Version the envelope claims.
        version: u64,
        /// Fingerprints of the trusted keys.
        trusted: String,
    },
    /// No key is configured, so nothing can be trusted.
    #[error("no trusted weights key is configured (deploy.trusted_weights_public_keys is empty)")]
    NoTrustedKeys,
    /// A configured key does not parse.
    #[error("invalid ed25519 public key `{key}`: {problem}")]
    InvalidKey {
        /// The key text.
        key: String,
        /// What is wrong.
        problem: String,
    },
    /// Signed, but the safetensors payload does not read as policy networks.
    #[error("signed weights are unreadable: {0}")]
    Unreadable(#[source] WeightsError),
    /// Signed and readable, but not the network layout this deploy runs.
    #[error("signed weights have the wrong network layout: {0}")]
    WrongLayout(#[source] WeightsError),
    /// The policy file says it was trained under settings this robot does not run (PD
    /// gains, default pose, action scale or clip, observation layout).
    #[error("the policy was trained under other settings than this robot runs: {0}")]
    ContractMismatch(String),
    /// A parameter (or normaliser statistic) is NaN or infinite.
    #[error("signed weights hold a non-finite value in {part}")]
    NonFinite {
        /// Which part: `estimator`, `actor`, `log_std` or `proprio_normalizer`.
        part: &'static str,
    },
    /// Not newer than the newest version accepted (replays are refused; use pin/rollback).
    #[error("version {offered} is not newer than {newest}, the newest accepted")]
    StaleVersion {
        /// Version offered.
        offered: u64,
        /// Newest version accepted so far.
        newest: u64,
    },
}

/// A signed envelope, parsed (not yet verified).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SignedWeights {
    /// Policy version.
    pub version: u64,
    /// Ed25519 signature over [`SignedWeights::signed_message`].
    pub signature: [u8; 64],
    /// The safetensors file.
    pub safetensors: Vec<u8>,
}

impl SignedWeights {
    /// The bytes the signature covers: domain ‖ version (LE) ‖ safetensors.
    pub fn signed_message(version: u64, safetensors: &[u8]) -> Vec<u8> {
        let mut message = Vec::with_capacity(SIGNATURE_DOMAIN.len() + 8 + safetensors.len());
        message.extend_from_slice(SIGNATURE_DOMAIN);
        message.extend_from_slice(&version.to_le_bytes());
        message.extend_from_slice(safetensors);
        message
    }

    /// The envelope bytes (see the module docs).
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut bytes = Vec::with_capacity(SIGNED_WEIGHTS_HEADER_LEN + self.safetensors.len());
        bytes.extend_from_slice(&SIGNED_WEIGHTS_MAGIC);
        bytes.extend_from_slice(&self.version.to_le_bytes());
        bytes.extend_from_slice(&self.signature);
        bytes.extend_from_slice(&self.safetensors);
        bytes
    }

    /// Parses an envelope.
    ///
    /// # Errors
    /// [`WeightsRefused::Unsigned`] without the magic, [`WeightsRefused::TruncatedEnvelope`]
    /// when the header is cut short.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, WeightsRefused> {
        if !bytes.starts_with(&SIGNED_WEIGHTS_MAGIC) {
            return Err(
                if SIGNED_WEIGHTS_MAGIC.starts_with(bytes) && !bytes.is_empty() {
                    WeightsRefused::TruncatedEnvelope { len: bytes.len() }
                } else {
                    WeightsRefused::Unsigned
                },
            );
        }
        let (Some(version), Some(signature)) = (bytes.get(8..16), bytes.get(16..80)) else {
            return Err(WeightsRefused::TruncatedEnvelope { len: bytes.len() });
        };
        let mut version_bytes = [0u8; 8];
        version_bytes.copy_from_slice(version);
        let mut signature_bytes = [0u8; 64];
        signature_bytes.copy_from_slice(signature);
        Ok(Self {
            version: u64::from_le_bytes(version_bytes),
            signature: signature_bytes,
            safetensors: bytes[SIGNED_WEIGHTS_HEADER_LEN..].to_vec(),
        })
    }
}

/// The learner/ops side: a signing key made from a secret 32-byte seed.
pub struct WeightsSigningKey(SigningKey);

impl fmt::Debug for WeightsSigningKey {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "WeightsSigningKey(public {})",
            self.verifying_key().fingerprint()
        )
    }
}

impl WeightsSigningKey {
    /// The RFC 8032 key of `seed` (the "secret key" of the RFC).
    pub fn from_seed(seed: &[u8; 32]) -> Self {
        Self(SigningKey::from_bytes(seed))
    }

    /// The matching public key, to put in the deploy config.
    pub fn verifying_key(&self) -> WeightsVerifyingKey {
        WeightsVerifyingKey(self.0.verifying_key())
    }

    /// Signs `safetensors` as policy `version`.
    pub fn sign(&self, version: u64, safetensors: Vec<u8>) -> SignedWeights {
        let signature = self
            .0
            .sign(&SignedWeights::signed_message(version, &safetensors));
        SignedWeights {
            version,
            signature: signature.to_bytes(),
            safetensors,
        }
    }
}

/// A trusted ed25519 public key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WeightsVerifyingKey(VerifyingKey);

impl WeightsVerifyingKey {
    /// From the 32 key bytes.
    ///
    /// # Errors
    /// [`WeightsRefused::InvalidKey`] if the bytes are not a curve point.
    pub fn from_bytes(bytes: &[u8; 32]) -> Result<Self, WeightsRefused> {
        VerifyingKey::from_bytes(bytes)
            .map(Self)
            .map_err(|e| WeightsRefused::InvalidKey {
                key: to_hex(bytes),
                problem: e.to_string(),
            })
    }

    /// From 64 hex digits (the config form).
    ///
    /// # Errors
    /// [`WeightsRefused::InvalidKey`] for bad hex, a wrong length or an invalid point.
    pub fn from_hex(text: &str) -> Result<Self, WeightsRefused> {
        let invalid = |problem: &str| WeightsRefused::InvalidKey {
            key: text.to_owned(),
            problem: problem.to_owned(),
        };
        let bytes = from_hex(text.trim()).ok_or_else(|| invalid("not hexadecimal"))?;
        let bytes: [u8; 32] = bytes
            .try_into()
            .map_err(|_| invalid("not 32 bytes (64 hex digits)"))?;
        Self::from_bytes(&bytes)
    }

    /// The 32 key bytes.
    pub fn to_bytes(&self) -> [u8; 32] {
        self.0.to_bytes()
    }

    /// The 64-hex-digit config form.
    pub fn to_hex(&self) -> String {
        to_hex(&self.to_bytes())
    }

    /// The first 16 hex digits, for log lines.
    pub fn fingerprint(&self) -> String {
        self.to_hex()[..16].to_owned()
    }

    fn verifies(&self, envelope: &SignedWeights) -> bool {
        let message = SignedWeights::signed_message(envelope.version, &envelope.safetensors);
        self.0
            .verify_strict(&message, &Signature::from_bytes(&envelope.signature))
            .is_ok()
    }
}

fn to_hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn from_hex(text: &str) -> Option<Vec<u8>> {
    if !text.len().is_multiple_of(2) || !text.is_ascii() {
        return None;
    }
    (0..text.len())
        .step_by(2)
        .map(|i| u8::from_str_radix(&text[i..i + 2], 16).ok())
        .collect()
}

/// Policy networks that passed every check, with their version and signer.
#[derive(Debug, Clone, PartialEq)]
pub struct VerifiedPolicy {
    version: u64,
    networks: PolicyNetworks,
    signer_fingerprint: String,
}

impl VerifiedPolicy {
    /// The signed version.
    pub fn version(&self) -> u64 {
        self.version
    }
    /// The estimator and actor.
    pub fn networks(&self) -> &PolicyNetworks {
        &self.networks
    }
    /// Fingerprint of the key that signed it.
    pub fn signer_fingerprint(&self) -> &str {
        &self.signer_fingerprint
    }
}

/// What [`PolicyStore::offer`] did with verified weights.
#[derive(Debug, Clone, PartialEq)]
pub enum OfferOutcome {
    /// Now the active policy: hand it to [`crate::controller::Controller::set_policy`].
    Activated(Arc<VerifiedPolicy>),
    /// Kept for later, because a version is pinned.
    RetainedWhilePinned {
        /// The version received.
        version: u64,
        /// The pinned version that stays active.
        pinned_version: u64,
    },
}

/// Why a pin or rollback request was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum VersionError {
    /// Nothing ran before the active version.
    #[error("no previous version to roll back to")]
    NoPrevious,
    /// The version is not (or no longer) held.
    #[error("version {requested} is not retained (retained: {retained:?})")]
    NotRetained {
        /// Version asked for.
        requested: u64,
        /// Versions held.
        retained: Vec<u64>,
    },
}

/// Verifies offered weights and keeps recent versions: the active one, the one before it
/// (for rollback) and the newest `capacity` in all (for pinning).
#[derive(Debug, Clone)]
pub struct PolicyStore {
    trusted_keys: Vec<WeightsVerifyingKey>,
    expected_layout: Option<NetworkConfig>,
    robot_contract: Option<PolicyContract>,
    capacity: usize,
    retained: Vec<Arc<VerifiedPolicy>>,
    active: Option<Arc<VerifiedPolicy>>,
    previous: Option<Arc<VerifiedPolicy>>,
    pinned: bool,
    newest_version: Option<u64>,
}

impl PolicyStore {
    /// A store trusting `trusted_keys`, accepting networks with `expected_layout` hidden
    /// widths (any the file declares when `None`), keeping up to `capacity` (at least 2)
    /// versions. It checks no policy contract; [`PolicyStore::from_config`] does.
    pub fn new(
        trusted_keys: Vec<WeightsVerifyingKey>,
        expected_layout: Option<NetworkConfig>,
        capacity: usize,
    ) -> Self {
        Self {
            trusted_keys,
            expected_layout,
            robot_contract: None,
            capacity: capacity.max(2),
            retained: Vec::new(),
            active: None,
            previous: None,
            pinned: false,
            newest_version: None,
        }
    }

    /// A store from the deploy config's keys and retention.
    ///
    /// # Errors
    /// [`WeightsRefused::NoTrustedKeys`] or [`WeightsRefused::InvalidKey`].
    pub fn from_config(
        config: &DeployConfig,
        expected_layout: Option<NetworkConfig>,
    ) -> Result<Self, WeightsRefused> {
        if config.trusted_weights_public_keys.is_empty() {
            return Err(WeightsRefused::NoTrustedKeys);
        }
        let keys = config
            .trusted_weights_public_keys
            .iter()
            .map(|key| WeightsVerifyingKey::from_hex(key))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(Self {
            robot_contract: Some(config.policy_contract()),
            ..Self::new(keys, expected_layout, config.retained_policy_versions)
        })
    }

    /// Checks an envelope without changing the store: signature, readability, layout,
    /// finiteness, and that its version is newer than any accepted.
    ///
    /// # Errors
    /// The first check that fails, as a [`WeightsRefused`].
    pub fn verify(&self, envelope_bytes: &[u8]) -> Result<VerifiedPolicy, WeightsRefused> {
        if self.trusted_keys.is_empty() {
            return Err(WeightsRefused::NoTrustedKeys);
        }
        let envelope = SignedWeights::from_bytes(envelope_bytes)?;
        let signer = self
            .trusted_keys
            .iter()
            .find(|key| key.verifies(&envelope))
            .ok_or_else(|| WeightsRefused::UntrustedSignature {
                version: envelope.version,
                trusted: self
                    .trusted_keys
                    .iter()
                    .map(WeightsVerifyingKey::fingerprint)
                    .collect::<Vec<_>>()
                    .join(", "),
            })?;
        if let Some(newest) = self.newest_version {
            if envelope.version <= newest {
                return Err(WeightsRefused::StaleVersion {
                    offered: envelope.version,
                    newest,
                });
            }
        }
        let (networks, metadata) =
            PolicyNetworks::from_safetensors_with_metadata(&envelope.safetensors)
                .map_err(WeightsRefused::Unreadable)?;
        if let Some(expected) = &self.expected_layout {
            networks
                .ensure_layout(expected)
                .map_err(WeightsRefused::WrongLayout)?;
        }
        if let Some(robot) = &self.robot_contract {
            // Files without a contract (the learner's weights messages, older exports) run
            // under the deploy config's settings as before.
            if let Some(policy) =
                PolicyContract::from_metadata(&metadata).map_err(WeightsRefused::Unreadable)?
            {
                let disagreements = policy.disagreements(robot);
                if !disagreements.is_empty() {
                    return Err(WeightsRefused::ContractMismatch(disagreements.join("; ")));
                }
            }
        }
        let finite = |values: &[f32]| values.iter().all(|v| v.is_finite());
        if !finite(networks.estimator().parameters()) {
            return Err(WeightsRefused::NonFinite { part: "estimator" });
        }
        if !finite(networks.actor().parameters()) {
            return Err(WeightsRefused::NonFinite { part: "actor" });
        }
        if !finite(networks.log_std()) {
            return Err(WeightsRefused::NonFinite { part: "log_std" });
        }
        if let Some(normalizer) = networks.normalizer() {
            if !finite(&normalizer.mean)
                || !normalizer
                    .variance
                    .iter()
                    .all(|v| v.is_finite() && *v >= 0.0)
            {
                return Err(WeightsRefused::NonFinite {
                    part: "proprio_normalizer",
                });
            }
        }
        Ok(VerifiedPolicy {
            version: envelope.version,
            networks,
            signer_fingerprint: signer.fingerprint(),
        })
    }

    /// Verifies and keeps offered weights; activates them unless a version is pinned.
    ///
    /// # Errors
    /// As [`PolicyStore::verify`]; the store is unchanged then.
    pub fn offer(&mut self, envelope_bytes: &[u8]) -> Result<OfferOutcome, WeightsRefused> {
        let policy = Arc::new(self.verify(envelope_bytes)?);
        self.newest_version = Some(policy.version);
        self.retained.push(Arc::clone(&policy));
        self.evict();
        match (&self.active, self.pinned) {
            (Some(active), true) => Ok(OfferOutcome::RetainedWhilePinned {
                version: policy.version,
                pinned_version: active.version,
            }),
            _ => {
                self.activate(Arc::clone(&policy));
                Ok(OfferOutcome::Activated(policy))
            }
        }
    }

    fn activate(&mut self, policy: Arc<VerifiedPolicy>) {
        if let Some(active) = self.active.take() {
            if active.version != policy.version {
                self.previous = Some(active);
            } else {
                self.active = Some(active);
                return;
            }
        }
        self.active = Some(policy);
    }

    fn evict(&mut self) {
        while self.retained.len() > self.capacity {
            let keep = |p: &Arc<VerifiedPolicy>| {
                [&self.active, &self.previous]
                    .iter()
                    .any(|held| held.as_ref().is_some_and(|h| h.version == p.version))
            };
            match self.retained.iter().position(|p| !keep(p)) {
                Some(oldest) => {
                    self.retained.remove(oldest);
                }
                None => break,
            }
        }
    }

    /// The active policy, once any was accepted.
    pub fn active(&self) -> Option<&Arc<VerifiedPolicy>> {
        self.active.as_ref()
    }

    /// The pinned version, if one is pinned.
    pub fn pinned(&self) -> Option<u64> {
        self.active
            .as_ref()
            .filter(|_| self.pinned)
            .map(|p| p.version)
    }

    /// Versions held, ascending.
    pub fn retained_versions(&self) -> Vec<u64> {
        self.retained.iter().map(|p| p.version).collect()
    }

    /// One-command rollback: the version that was active before the current one becomes
    /// active and is pinned (so newer weights arriving do not undo the rollback); the current
    /// one becomes "previous", so a second rollback undoes the first.
    ///
    /// # Errors
    /// [`VersionError::NoPrevious`].
    pub fn rollback(&mut self) -> Result<Arc<VerifiedPolicy>, VersionError> {
        let previous = self.previous.take().ok_or(VersionError::NoPrevious)?;
        self.previous = self.active.replace(Arc::clone(&previous));
        self.pinned = true;
        Ok(previous)
    }

    /// Makes `version` active and pins it.
    ///
    /// # Errors
    /// [`VersionError::NotRetained`] if the version is not held.
    pub fn pin(&mut self, version: u64) -> Result<Arc<VerifiedPolicy>, VersionError> {
        let policy = self
            .retained
            .iter()
            .chain(self.active.iter())
            .chain(self.previous.iter())
            .find(|p| p.version == version)
            .cloned()
            .ok_or_else(|| VersionError::NotRetained {
                requested: version,
                retained: self.retained_versions(),
            })?;
        self.activate(Arc::clone(&policy));
        self.pinned = true;
        Ok(policy)
    }

    /// Follows the newest weights again: the newest held version becomes active now.
    /// Returns it if that changed the active policy.
    pub fn unpin(&mut self) -> Option<Arc<VerifiedPolicy>> {
        self.pinned = false;
        let newest = self.retained.last().cloned()?;
        if self
            .active
            .as_ref()
            .is_some_and(|a| a.version == newest.version)
        {
            return None;
        }
        self.activate(Arc::clone(&newest));
        Some(newest)
    }
}

/// Test helpers shared by the crate's tests: small networks, signed.
#[cfg(test)]
pub(crate) mod testing {
    use super::*;
    use common::nn::{Network, PplNetworks};
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The test signing key.
    pub fn signing_key() -> WeightsSigningKey {
        WeightsSigningKey::from_seed(&[7; 32])
    }

    /// Random small policy networks; `action_scale` multiplies the actor's output layer
    /// (0 gives a policy whose action is always 0).
    pub fn policy_networks(seed: u64, action_scale: f32) -> PolicyNetworks {
        let mut networks = PplNetworks::<f32>::new(
            &NetworkConfig::small(),
            1.0,
            &mut ChaCha8Rng::seed_from_u64(seed),
        );
        let layout = networks.layout().clone();
        let actor = layout.range(Network::Actor);
        let shape = layout.shape(Network::Actor).clone();
        let last = shape.num_layers() - 1;
        let parameters = &mut networks.parameters_mut()[actor];
        for range in [shape.weight_range(last), shape.bias_range(last)] {
            parameters[range]
                .iter_mut()
                .for_each(|p| *p *= action_scale);
        }
        networks.to_policy_networks(None)
    }

    /// `networks` signed as `version` by the test key, as envelope bytes.
    pub fn envelope(networks: &PolicyNetworks, version: u64) -> Vec<u8> {
        signing_key()
            .sign(version, networks.to_safetensors().expect("serialise"))
            .to_bytes()
    }

    /// A store trusting the test key.
    pub fn store() -> PolicyStore {
        PolicyStore::new(
            vec![signing_key().verifying_key()],
            Some(NetworkConfig::small()),
            4,
        )
    }

    /// A verified small policy.
    pub fn verified(seed: u64, action_scale: f32, version: u64) -> Arc<VerifiedPolicy> {
        Arc::new(
            store()
                .verify(&envelope(&policy_networks(seed, action_scale), version))
                .expect("verify"),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::testing::*;
    use super::*;

    #[test]
    fn rfc8032_test_vector_1() {
        // RFC 8032 §7.1 TEST 1: secret key → public key, and the signature of the empty
        // message.
        let seed: [u8; 32] =
            from_hex("9d61b19deffd5a60ba844af492ec2cc44449c5697b326919703bac031cae7f60")
                .expect("hex")
                .try_into()
                .expect("32");
        let key = WeightsSigningKey::from_seed(&seed);
        assert_eq!(
            key.verifying_key().to_hex(),
            "d75a980182b10ab7d54bfed3c964073a0ee172f3daa62325af021a68f707511a"
        );
        assert_eq!(
            to_hex(&key.0.sign(b"").to_bytes()),
            "e5564300c360ac729086e2cc806e828a84877f1eb8e5d974d873e065224901555fb8821590a33bacc61e39701cf9b46bd25bf5f0595bbe24655141438e7a100b"
        );
        assert_eq!(
            WeightsVerifyingKey::from_hex(&key.verifying_key().to_hex()).expect("parse"),
            key.verifying_key()
        );
        assert!(
            format!("{key:?}").contains("d75a980182b10ab7"),
            "debug shows the public key only"
        );
    }

    #[test]
    fn envelope_layout_by_hand() {
        let signed = signing_key().sign(0x0102, vec![0xAA, 0xBB]);
        let bytes = signed.to_bytes();
        assert_eq!(&bytes[..8], b"PPLWSIG1");
        assert_eq!(&bytes[8..16], &[0x02, 0x01, 0, 0, 0, 0, 0, 0]);
        assert_eq!(&bytes[16..80], &signed.signature);
        assert_eq!(&bytes[80..], &[0xAA, 0xBB]);
        assert_eq!(SignedWeights::from_bytes(&bytes).expect("parse"), signed);
        for len in 0..80 {
            assert!(SignedWeights::from_bytes(&bytes[..len]).is_err(), "{len}");
        }
    }

    #[test]
    fn good_weights_are_accepted() {
        let networks = policy_networks(1, 1.0);
        let verified = store().verify(&envelope(&networks, 3)).expect("accepted");
        assert_eq!(verified.version(), 3);
        assert_eq!(verified.networks(), &networks);
        assert_eq!(
            verified.signer_fingerprint(),
            signing_key().verifying_key().fingerprint()
        );
    }

    #[test]
    fn bad_weights_are_refused_with_clear_errors() {
        let networks = policy_networks(1, 1.0);
        let store = store();
        // Unsigned: the bare safetensors file.
        let bare = networks.to_safetensors().expect("bytes");
        let err = store.verify(&bare).expect_err("unsigned");
        assert!(matches!(err, WeightsRefused::Unsigned), "{err}");
        // Wrong key.
        let stranger = WeightsSigningKey::from_seed(&[8; 32])
            .sign(1, bare.clone())
            .to_bytes();
        let err = store.verify(&stranger).expect_err("wrong key");
        assert!(
            matches!(err, WeightsRefused::UntrustedSignature { version: 1, .. }),
            "{err}"
        );
        assert!(err
            .to_string()
            .contains(&signing_key().verifying_key().fingerprint()));
        // Tampered: one weight byte, or the version.
        let mut tampered = envelope(&networks, 1);
        let last = tampered.len() - 1;
        tampered[last] ^= 1;
        assert!(matches!(
            store.verify(&tampered),
            Err(WeightsRefused::UntrustedSignature { .. })
        ));
        let mut bumped = envelope(&networks, 1);
        bumped[8] = 2;
        assert!(matches!(
            store.verify(&bumped),
            Err(WeightsRefused::UntrustedSignature { version: 2, .. })
        ));
        // Wrong shape: default (large) hidden widths, properly signed.
        let mut wide = NetworkConfig::small();
        wide.actor_hidden = vec![64, 16];
        let other = PolicyStore::new(vec![signing_key().verifying_key()], Some(wide), 4);
        let err = other.verify(&envelope(&networks, 1)).expect_err("layout");
        assert!(
            matches!(
                err,
                WeightsRefused::WrongLayout(WeightsError::LayoutMismatch { .. })
            ),
            "{err}"
        );
        // Signed garbage.
        let garbage = signing_key().sign(1, vec![1, 2, 3]).to_bytes();
        assert!(matches!(
            store.verify(&garbage),
            Err(WeightsRefused::Unreadable(_))
        ));
        // Signed NaN.
        let nan = policy_networks(1, f32::NAN);
        let err = store.verify(&envelope(&nan, 1)).expect_err("nan");
        assert!(
            matches!(err, WeightsRefused::NonFinite { part: "actor" }),
            "{err}"
        );
        // No keys.
        let keyless = PolicyStore::new(Vec::new(), Some(NetworkConfig::small()), 4);
        assert!(matches!(
            keyless.verify(&envelope(&networks, 1)),
            Err(WeightsRefused::NoTrustedKeys)
        ));
        let config = DeployConfig {
            trusted_weights_public_keys: vec!["zz".into()],
            ..DeployConfig::default()
        };
        assert!(matches!(
            PolicyStore::from_config(&config, Some(NetworkConfig::small())),
            Err(WeightsRefused::InvalidKey { .. })
        ));
        assert!(matches!(
            PolicyStore::from_config(&DeployConfig::default(), Some(NetworkConfig::small())),
            Err(WeightsRefused::NoTrustedKeys)
        ));
    }

    /// A policy file that carries its contract (as `learner export` writes it) runs only
    /// where the deploy config agrees; the refusal names each setting with both values. A
    /// store without a `[network]` section takes the widths the signed file declares.
    #[test]
    fn a_policy_trained_under_other_gains_or_pose_is_refused_by_name() {
        let networks = policy_networks(3, 1.0);
        let config = DeployConfig {
            trusted_weights_public_keys: vec![signing_key().verifying_key().to_hex()],
            ..DeployConfig::default()
        };
        let signed_with = |contract: &PolicyContract, version: u64| {
            let mut metadata = std::collections::BTreeMap::new();
            contract.write_metadata(&mut metadata);
            let bytes = networks
                .to_safetensors_with_metadata(metadata)
                .expect("serialise");
            signing_key().sign(version, bytes).to_bytes()
        };
        let store = PolicyStore::from_config(&config, None).expect("store");
        let agreeing = config.policy_contract();
        store
            .verify(&signed_with(&agreeing, 1))
            .expect("the same settings verify, the layout taken from the file");
        let other = PolicyContract {
            kp_n_m_per_rad: 40.0,
            default_joint_pos_rad: [0.0; common::layout::NUM_JOINTS],
            ..agreeing.clone()
        };
        let Err(WeightsRefused::ContractMismatch(message)) = store.verify(&signed_with(&other, 2))
        else {
            panic!("a policy of other gains must be refused");
        };
        assert!(
            message.contains("kp_n_m_per_rad: policy 40, robot 20"),
            "{message}"
        );
        assert!(message.contains("default_joint_pos_rad"), "{message}");
        // A file without a contract (the learner's weights messages) runs as before.
        store.verify(&envelope(&networks, 3)).expect("no contract");
        // A store that names a layout still refuses another one.
        let wide = NetworkConfig {
            actor_hidden: vec![64, 64],
            ..NetworkConfig::small()
        };
        let strict = PolicyStore::from_config(&config, Some(wide)).expect("store");
        assert!(matches!(
            strict.verify(&signed_with(&agreeing, 4)),
            Err(WeightsRefused::WrongLayout(_))
        ));
    }

    #[test]
    fn versions_rollback_and_pinning() {
        let mut store = store();
        let offer = |store: &mut PolicyStore, version: u64| {
            store.offer(&envelope(&policy_networks(version, 1.0), version))
        };
        let activated = |outcome: Result<OfferOutcome, WeightsRefused>| match outcome {
            Ok(OfferOutcome::Activated(policy)) => policy.version(),
            other => panic!("not activated: {other:?}"),
        };
        assert_eq!(activated(offer(&mut store, 1)), 1);
        assert_eq!(store.rollback(), Err(VersionError::NoPrevious));
        assert_eq!(activated(offer(&mut store, 2)), 2);
        // Replays and older versions are refused; the store is unchanged.
        assert!(matches!(
            offer(&mut store, 2),
            Err(WeightsRefused::StaleVersion {
                offered: 2,
                newest: 2
            })
        ));
        assert!(matches!(
            offer(&mut store, 1),
            Err(WeightsRefused::StaleVersion { .. })
        ));
        assert_eq!(store.active().map(|p| p.version()), Some(2));
        // Rollback → 1, pinned; 3 arrives and is only retained; rollback again → 2.
        assert_eq!(store.rollback().map(|p| p.version()), Ok(1));
        assert_eq!(store.pinned(), Some(1));
        assert_eq!(
            offer(&mut store, 3).expect("retained"),
            OfferOutcome::RetainedWhilePinned {
                version: 3,
                pinned_version: 1
            }
        );
        assert_eq!(store.active().map(|p| p.version()), Some(1));
        assert_eq!(store.rollback().map(|p| p.version()), Ok(2));
        // Unpin follows the newest again.
        assert_eq!(store.unpin().map(|p| p.version()), Some(3));
        assert_eq!(store.pinned(), None);
        for version in 4..=7 {
            assert_eq!(activated(offer(&mut store, version)), version);
        }
        assert_eq!(store.retained_versions(), vec![4, 5, 6, 7]);
        assert_eq!(store.pin(5).map(|p| p.version()), Ok(5));
        assert_eq!(
            store.pin(2),
            Err(VersionError::NotRetained {
                requested: 2,
                retained: vec![4, 5, 6, 7]
            })
        );
        // Rollback from the pinned 5 goes to 7, the one active before it.
        assert_eq!(store.rollback().map(|p| p.version()), Ok(7));
    }
}
