//! The byte layout of a model file:
//!
//! ```text
//! offset  size  field
//! 0       8     magic  b"ENVDRIFT"
//! 8       4     format version, u32 little-endian (this build writes 5, reads 1 to 5)
//! 12      8     payload length in bytes, u64 little-endian
//! 20      32    SHA-256 of the payload
//! 52      ...   payload: the ModelSnapshot, bincode 2 (standard config) via serde
//! ```
//!
//! The checksum is verified before the payload is decoded, so a truncated or corrupted file is
//! reported as such and never reaches the decoder; the version is checked before anything else
//! so a future format is refused by name.

use std::path::Path;

use sha2::{Digest, Sha256};

use super::{ModelSnapshot, TrainingMeta};
use crate::gp::GpError;

pub const MAGIC: &[u8; 8] = b"ENVDRIFT";
pub const FORMAT_VERSION: u32 = 5;
/// Older versions this build still reads, converting them on load (`v1.rs`, `v2.rs`, `v4.rs`;
/// up to 3 the GP prediction cache is re-laid out, `SparseGp::upgrade_cache`; 5 added the
/// calibration).
pub const READS_VERSIONS: [u32; 5] = [1, 2, 3, 4, 5];
const HEADER_LEN: usize = 8 + 4 + 8 + 32;
/// The largest payload this build reads (1 GiB; a GP of 1,000 inducing points at input
/// dimension 22 with 11 outputs is under 200 MB), and the top of bincode's decoding limit
/// (`decode_payload`): bincode allocates a string's bytes before reading them, so without a
/// limit a length prefix in a crafted payload (the checksum is no secret) asked for any amount
/// of memory, and one above `isize::MAX` panicked (found by fuzz/fuzz_targets/model.rs).
pub const MAX_PAYLOAD: u64 = 1 << 30;

#[derive(Debug, thiserror::Error)]
pub enum SnapshotError {
    #[error("{path}: {source}")]
    Io {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("not an envdrift model file (bad magic bytes)")]
    BadMagic,
    #[error(
        "model format version {found} is not supported (this build reads versions 1 to {FORMAT_VERSION})"
    )]
    UnsupportedVersion { found: u32 },
    #[error("model file is truncated: expected {expected} bytes, found {found}")]
    Truncated { expected: u64, found: u64 },
    #[error("model payload of {len} bytes is larger than this build reads ({MAX_PAYLOAD})")]
    TooLarge { len: u64 },
    #[error("model file has {extra} unexpected trailing bytes")]
    TrailingBytes { extra: u64 },
    #[error("model file is corrupted: checksum mismatch")]
    Checksum,
    #[error("model payload cannot be decoded: {0}")]
    Decode(String),
    #[error("model cannot be encoded: {0}")]
    Encode(String),
    #[error("model is invalid: {0}")]
    Gp(#[source] GpError),
    #[error("model is invalid: {0}")]
    Invalid(String),
}

fn payload(snapshot: &ModelSnapshot) -> Result<Vec<u8>, SnapshotError> {
    bincode::serde::encode_to_vec(snapshot, bincode::config::standard())
        .map_err(|e| SnapshotError::Encode(e.to_string()))
}

pub(super) fn encode(snapshot: &ModelSnapshot) -> Result<Vec<u8>, SnapshotError> {
    snapshot.validate()?;
    let body = payload(snapshot)?;
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&Sha256::digest(&body));
    out.extend_from_slice(&body);
    Ok(out)
}

pub(super) fn decode(bytes: &[u8]) -> Result<ModelSnapshot, SnapshotError> {
    if bytes.len() < MAGIC.len() || &bytes[..MAGIC.len()] != MAGIC {
        return Err(SnapshotError::BadMagic);
    }
    if bytes.len() < HEADER_LEN {
        return Err(SnapshotError::Truncated {
            expected: HEADER_LEN as u64,
            found: bytes.len() as u64,
        });
    }
    let version = u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]);
    if !READS_VERSIONS.contains(&version) {
        return Err(SnapshotError::UnsupportedVersion { found: version });
    }
    let mut len = [0u8; 8];
    len.copy_from_slice(&bytes[12..20]);
    let len = u64::from_le_bytes(len);
    if len > MAX_PAYLOAD {
        return Err(SnapshotError::TooLarge { len });
    }
    let body = &bytes[HEADER_LEN..];
    let found = body.len() as u64;
    if found < len {
        return Err(SnapshotError::Truncated {
            expected: HEADER_LEN as u64 + len,
            found: bytes.len() as u64,
        });
    }
    if found > len {
        return Err(SnapshotError::TrailingBytes { extra: found - len });
    }
    if Sha256::digest(body).as_slice() != &bytes[20..52] {
        return Err(SnapshotError::Checksum);
    }
    let (mut snapshot, used): (ModelSnapshot, usize) = match version {
        1 => {
            let (old, used): (super::v1::SnapshotV1, usize) = decode_payload(body)?;
            (old.upgrade()?, used)
        }
        2 => {
            let (old, used): (super::v2::SnapshotV2, usize) = decode_payload(body)?;
            (old.upgrade(), used)
        }
        3 | 4 => {
            let (old, used): (super::v4::SnapshotV4, usize) = decode_payload(body)?;
            (old.upgrade(), used)
        }
        _ => decode_payload(body)?,
    };
    if used != body.len() {
        return Err(SnapshotError::Decode(format!(
            "payload has {} bytes after the snapshot",
            body.len() - used
        )));
    }
    if version < 4
        && let Some(gp) = snapshot.gp.as_mut()
    {
        // Formats 1 to 3 laid the prediction cache out point-major.
        for output in &mut gp.outputs {
            output.upgrade_cache()?;
        }
    }
    snapshot.validate()?;
    Ok(snapshot)
}

/// The payload, with bincode's allocation limit set from its length: a valid payload's strings
/// hold at most its own length in bytes, so the next power of two at or above it (at least
/// 64 KiB; `MAX_PAYLOAD` at most, which `decode` has checked) refuses none, and bounds what a
/// damaged length prefix can claim.
fn decode_payload<T: serde::de::DeserializeOwned>(
    body: &[u8],
) -> Result<(T, usize), SnapshotError> {
    fn limited<T: serde::de::DeserializeOwned, const L: usize>(
        body: &[u8],
    ) -> Result<(T, usize), SnapshotError> {
        let config = bincode::config::standard().with_limit::<L>();
        bincode::serde::decode_from_slice(body, config)
            .map_err(|e| SnapshotError::Decode(e.to_string()))
    }
    match body.len() {
        0..=0xFFFF => limited::<T, { 1 << 16 }>(body),
        0x1_0000..=0xF_FFFF => limited::<T, { 1 << 20 }>(body),
        0x10_0000..=0xFF_FFFF => limited::<T, { 1 << 24 }>(body),
        0x100_0000..=0xFFF_FFFF => limited::<T, { 1 << 28 }>(body),
        _ => limited::<T, { MAX_PAYLOAD as usize }>(body),
    }
}

/// The id names the model's content: what it computes and what it was fitted from. When and by
/// which build it was written (`meta.created_unix`, `meta.created_by`) are left out, so a refit
/// of the same data with the same seed, or the same AveStepRew monitor built by `replay` and by
/// the daemon, has one id. The calibration is left out too (`v4.rs` says why), so the id is
/// the hash of the model's format-4 payload, as it was before calibrations existed.
pub(super) fn model_id(snapshot: &ModelSnapshot) -> Result<String, SnapshotError> {
    let meta = TrainingMeta {
        created_unix: 0,
        created_by: String::new(),
        ..snapshot.meta.clone()
    };
    let content = super::v4::IdContent::of(snapshot, &meta);
    let bytes = bincode::serde::encode_to_vec(&content, bincode::config::standard())
        .map_err(|e| SnapshotError::Encode(e.to_string()))?;
    let digest = Sha256::digest(bytes);
    Ok(digest.iter().take(6).map(|b| format!("{b:02x}")).collect())
}

/// Writes to a temporary file beside `path`, syncs it, then renames it into place, so a reader
/// (or a daemon reloading) never sees a half-written model.
pub(super) fn save(snapshot: &ModelSnapshot, path: &Path) -> Result<(), SnapshotError> {
    use std::io::Write;
    let bytes = encode(snapshot)?;
    let io = |source| SnapshotError::Io {
        path: path.display().to_string(),
        source,
    };
    let file_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{file_name}.tmp-{}", std::process::id()));
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(&bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io)
}

pub(super) fn load(path: &Path) -> Result<ModelSnapshot, SnapshotError> {
    let bytes = std::fs::read(path).map_err(|source| SnapshotError::Io {
        path: path.display().to_string(),
        source,
    })?;
    decode(&bytes)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::{GpModel, SeArd, SparseGp, Standardizer};
    use crate::model::{MonitorKind, ReferenceStats, ScoreSettings, TrainingMeta};

    pub(crate) fn sample_snapshot() -> ModelSnapshot {
        let gp = SparseGp::new(
            SeArd::new(1.2, vec![0.8, 1.1]).unwrap(),
            0.1,
            0.01,
            None,
            vec![0.0, 0.0, 1.0, -1.0, -0.5, 0.5],
            vec![0.3, -0.2, 0.4],
            vec![0.1, 0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0, 0.1],
        )
        .unwrap();
        ModelSnapshot {
            calibration: None,
            kind: MonitorKind::GpAction,
            obs_dim: 1,
            action_dim: 1,
            gp: Some(
                GpModel::new(
                    Standardizer::all_columns(vec![0.0, 1.0], vec![1.0, 2.0]).unwrap(),
                    vec![gp],
                )
                .unwrap(),
            ),
            label_transform: None,
            score: ScoreSettings::PAPER,
            reference: ReferenceStats::from_scores(&[0.1, 0.2, 0.4]).unwrap(),
            meta: TrainingMeta {
                data_sha256: "ab".repeat(32),
                rows: 10,
                train_rows: 8,
                seed: 7,
                created_unix: 1,
                created_by: "test".into(),
                ..Default::default()
            },
        }
    }

    #[test]
    fn round_trips() {
        let s = sample_snapshot();
        let bytes = s.to_bytes().unwrap();
        assert_eq!(&bytes[..8], MAGIC);
        let back = ModelSnapshot::from_bytes(&bytes).unwrap();
        assert_eq!(back, s);
        let x = [0.3, 0.9];
        let mut scratch = [0.0; 2];
        let (mut a, mut b) = ([0.0], [0.0]);
        s.gp.as_ref()
            .unwrap()
            .predict_mean_into(&x, &mut scratch, &mut a);
        back.gp
            .as_ref()
            .unwrap()
            .predict_mean_into(&x, &mut scratch, &mut b);
        assert_eq!(a[0].to_bits(), b[0].to_bits());
        assert_eq!(s.id().unwrap().len(), 12);
    }

    #[test]
    fn the_id_names_the_content_not_the_writing() {
        let s = sample_snapshot();
        let mut later = s.clone();
        later.meta.created_unix += 3600;
        later.meta.created_by = "envdrift 9.9.9".into();
        assert_ne!(later.to_bytes().unwrap(), s.to_bytes().unwrap());
        assert_eq!(later.id().unwrap(), s.id().unwrap());
        let mut other = s.clone();
        other.reference.mu += 1e-9;
        assert_ne!(other.id().unwrap(), s.id().unwrap());
        let mut other = s.clone();
        other.meta.seed += 1;
        assert_ne!(other.id().unwrap(), s.id().unwrap());
    }

    #[test]
    fn every_truncation_and_bit_flip_is_an_error_not_a_panic() {
        let bytes = sample_snapshot().to_bytes().unwrap();
        for cut in 0..bytes.len() {
            assert!(
                ModelSnapshot::from_bytes(&bytes[..cut]).is_err(),
                "cut at {cut}"
            );
        }
        for i in 0..bytes.len() {
            let mut b = bytes.clone();
            b[i] ^= 0x10;
            assert!(ModelSnapshot::from_bytes(&b).is_err(), "flip at {i}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(matches!(
            ModelSnapshot::from_bytes(&longer),
            Err(SnapshotError::TrailingBytes { extra: 1 })
        ));
    }

    /// A file whose header and checksum are right but whose payload declares a string longer
    /// than itself (here `meta.created_by`, "test", given a length of `u64::MAX`): an error,
    /// not a capacity-overflow panic or an allocation of that size.
    #[test]
    fn a_length_prefix_beyond_the_payload_is_an_error() {
        let bytes = sample_snapshot().to_bytes().unwrap();
        let body = &bytes[HEADER_LEN..];
        let at = body.windows(5).position(|w| w == b"\x04test").unwrap();
        for prefix in [
            &[253u8, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff][..],
            &[252, 0xff, 0xff, 0xff, 0x7f],
        ] {
            let mut evil = body[..at].to_vec();
            evil.extend_from_slice(prefix);
            evil.extend_from_slice(&body[at + 1..]);
            let err = ModelSnapshot::from_bytes(&file_of_version(3, &evil)).unwrap_err();
            assert!(matches!(err, SnapshotError::Decode(_)), "{err}");
        }
        let err = decode_payload::<String>(&[253, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff])
            .unwrap_err();
        assert!(matches!(err, SnapshotError::Decode(_)), "{err}");
        let mut huge = bytes.clone();
        huge[12..20].copy_from_slice(&(MAX_PAYLOAD + 1).to_le_bytes());
        assert!(matches!(
            ModelSnapshot::from_bytes(&huge),
            Err(SnapshotError::TooLarge { .. })
        ));
    }

    #[test]
    fn names_the_version_and_truncation() {
        let mut bytes = sample_snapshot().to_bytes().unwrap();
        let n = bytes.len();
        assert!(matches!(
            ModelSnapshot::from_bytes(&bytes[..n - 3]),
            Err(SnapshotError::Truncated { .. })
        ));
        bytes[8] = 9;
        let err = ModelSnapshot::from_bytes(&bytes).unwrap_err();
        assert!(
            matches!(err, SnapshotError::UnsupportedVersion { found: 9 }),
            "{err}"
        );
        assert!(matches!(
            ModelSnapshot::from_bytes(b"hello"),
            Err(SnapshotError::BadMagic)
        ));
    }

    #[test]
    fn reads_format_version_1_as_the_papers_scoring() {
        let s = sample_snapshot();
        let body = crate::model::v1::encode_v1_payload(&point_major(&s));
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&1u32.to_le_bytes());
        bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&Sha256::digest(&body));
        bytes.extend_from_slice(&body);
        let back = ModelSnapshot::from_bytes(&bytes).unwrap();
        assert_eq!(back, s, "a v1 file upgrades to the same snapshot");
        assert_eq!(back.score, ScoreSettings::PAPER);
        assert_eq!(back.reference.sigma_floor, 0.0);
        let gp = back.gp.as_ref().unwrap();
        assert_eq!(gp.standardizer.columns, vec![0, 1]);
        // Rewritten, it is a version 2 file with the same content.
        let v2 = back.to_bytes().unwrap();
        assert_eq!(
            u32::from_le_bytes([v2[8], v2[9], v2[10], v2[11]]),
            FORMAT_VERSION
        );
        assert_eq!(ModelSnapshot::from_bytes(&v2).unwrap(), s);
        // Damage in a v1 file is still caught.
        let n = bytes.len();
        bytes[n - 1] ^= 1;
        assert!(matches!(
            ModelSnapshot::from_bytes(&bytes),
            Err(SnapshotError::Checksum)
        ));
    }

    /// `s` with its GP caches as formats 1 to 3 laid them out.
    fn point_major(s: &ModelSnapshot) -> ModelSnapshot {
        let mut o = s.clone();
        if let Some(gp) = o.gp.as_mut() {
            for g in &mut gp.outputs {
                g.downgrade_cache();
            }
        }
        o
    }

    #[test]
    fn reads_format_version_3_and_lays_its_cache_out_for_the_vector_path() {
        let s = sample_snapshot();
        let old = point_major(&s);
        let body = crate::model::v4::encode_v4_payload(&old);
        let back = ModelSnapshot::from_bytes(&file_of_version(3, &body)).unwrap();
        assert_eq!(back, s, "a v3 file upgrades to the same snapshot");
        // Read as if it were v4, the old layout is refused rather than misread (unless the
        // sizes happen to agree, which the padding rules out for this model's m).
        let gp = s.gp.as_ref().unwrap();
        assert_ne!(gp.outputs[0].num_inducing() % 4, 0);
        assert!(ModelSnapshot::from_bytes(&file_of_version(4, &body)).is_err());
    }

    fn file_of_version(version: u32, body: &[u8]) -> Vec<u8> {
        let mut bytes = MAGIC.to_vec();
        bytes.extend_from_slice(&version.to_le_bytes());
        bytes.extend_from_slice(&(body.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&Sha256::digest(body));
        bytes.extend_from_slice(body);
        bytes
    }

    #[test]
    fn reads_format_version_2_without_compression() {
        let mut s = sample_snapshot();
        s.score.skip_after_reset = 3;
        s.score.kind = crate::model::ScoreKind::Ssr;
        let bytes = file_of_version(2, &crate::model::v2::encode_v2_payload(&point_major(&s)));
        let back = ModelSnapshot::from_bytes(&bytes).unwrap();
        assert_eq!(back, s, "a v2 file upgrades to the same snapshot");
        assert_eq!(back.score.compress, 0.0);
    }

    #[test]
    fn keeps_the_compression_and_refuses_a_bad_one() {
        let mut s = sample_snapshot();
        s.score.compress = 0.1;
        let back = ModelSnapshot::from_bytes(&s.to_bytes().unwrap()).unwrap();
        assert_eq!(back.score.compress, 0.1);
        s.score.compress = -1.0;
        let err = s.to_bytes().unwrap_err();
        assert!(err.to_string().contains("score compression"), "{err}");
    }

    /// A GP whose standardiser declares a raw input billions wide (it reads one column of
    /// it) fits a GPAction of as many observations: refused, where it used to validate and
    /// have every pipeline allocate that input.
    #[test]
    fn rejects_dimensions_beyond_the_wire_format() {
        let mut s = sample_snapshot();
        s.obs_dim = 1 << 32;
        s.gp.as_mut().unwrap().standardizer.input_dim = 2 << 32;
        let err = s.validate().unwrap_err();
        assert!(err.to_string().contains("at most 65535"), "{err}");
        let mut s = sample_snapshot();
        s.action_dim = 70_000;
        assert!(s.validate().is_err());
    }

    /// An AveStepRew window of 2^60 (each agent's monitor allocates its window): refused,
    /// where it used to validate and abort the loading process out of memory.
    #[test]
    fn rejects_an_avg_reward_window_no_monitor_could_hold() {
        let mut s = sample_snapshot();
        (s.kind, s.obs_dim, s.action_dim, s.gp) =
            (MonitorKind::AvgReward { window: 1 << 60 }, 0, 0, None);
        let err = s.validate().unwrap_err();
        assert!(err.to_string().contains("at most 1000000"), "{err}");
        s.kind = MonitorKind::AvgReward { window: 1_000_000 };
        s.validate().unwrap();
    }

    #[test]
    fn rejects_a_gp_of_the_wrong_shape() {
        let mut s = sample_snapshot();
        s.obs_dim = 2;
        assert!(matches!(s.to_bytes(), Err(SnapshotError::Invalid(_))));
    }

    #[test]
    fn saves_atomically_and_loads() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.envdrift");
        let s = sample_snapshot();
        s.save(&path).unwrap();
        assert_eq!(ModelSnapshot::load(&path).unwrap(), s);
        let err = ModelSnapshot::load(&dir.path().join("missing")).unwrap_err();
        assert!(err.to_string().contains("missing"), "{err}");
    }

    proptest::proptest! {
        #[test]
        fn arbitrary_bytes_never_panic(bytes in proptest::collection::vec(proptest::num::u8::ANY, 0..400)) {
            let _ = ModelSnapshot::from_bytes(&bytes);
            let mut with_magic = MAGIC.to_vec();
            with_magic.extend_from_slice(&bytes);
            proptest::prop_assert!(ModelSnapshot::from_bytes(&with_magic).is_err());
        }
    }
}
