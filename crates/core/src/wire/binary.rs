//! The binary step batch `envdrift-steps-v1`: a 16-byte header, then fixed-size records.
//!
//! ```text
//! header: magic "EDS1" | version u16 = 1 | reserved u16 = 0 | count u32 | obs_dim u16 | action_dim u16
//! record: t u64 (u64::MAX: none) | flags u64 (1 terminated, 2 truncated, 4 episode start)
//!         | reward f64
//!         | obs f64 x obs_dim | action f64 x action_dim | next_obs f64 x obs_dim
//! ```
//!
//! All little-endian. The encoder here is the reference for publishers in other languages.

use super::runs::Runs;
use super::{Reason, Sink, StepMeta, check_step};
use crate::data::{Transition, TransitionRef};

/// The Zenoh encoding string of the binary step batch.
pub const BINARY_STEPS_ENCODING: &str = "application/octet-stream;envdrift-steps-v1";
const MAGIC: &[u8; 4] = b"EDS1";
const VERSION: u16 = 1;
/// Bytes before the first record.
pub const HEADER_LEN: usize = 16;
/// The `t` of a step that has none.
const NO_T: u64 = u64::MAX;

/// Why steps could not be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum EncodeError {
    #[error("no steps")]
    Empty,
    #[error("dimensions {obs_dim}, {action_dim} do not fit the format (1 to 65535)")]
    Dimensions { obs_dim: usize, action_dim: usize },
    #[error("too many steps ({0}) for one batch")]
    TooMany(usize),
    #[error("step {0} has other dimensions than step 0")]
    Mixed(usize),
}

/// The size of one record.
pub const fn record_len(obs_dim: usize, action_dim: usize) -> usize {
    24 + 8 * (2 * obs_dim + action_dim)
}

/// The header of a batch of `count` records of these dimensions.
pub fn header(count: u32, obs_dim: u16, action_dim: u16) -> [u8; HEADER_LEN] {
    let mut h = [0u8; HEADER_LEN];
    h[..4].copy_from_slice(MAGIC);
    h[4..6].copy_from_slice(&VERSION.to_le_bytes());
    h[8..12].copy_from_slice(&count.to_le_bytes());
    h[12..14].copy_from_slice(&obs_dim.to_le_bytes());
    h[14..16].copy_from_slice(&action_dim.to_le_bytes());
    h
}

/// The dimensions as the header stores them, if they fit.
pub fn header_dims(obs_dim: usize, action_dim: usize) -> Result<(u16, u16), EncodeError> {
    match (u16::try_from(obs_dim), u16::try_from(action_dim)) {
        (Ok(o), Ok(a)) if o > 0 && a > 0 => Ok((o, a)),
        _ => Err(EncodeError::Dimensions {
            obs_dim,
            action_dim,
        }),
    }
}

/// Appends one record (the caller keeps the dimensions those of the header).
pub fn push_record(out: &mut Vec<u8>, meta: StepMeta, tr: &TransitionRef<'_>) {
    out.extend_from_slice(&meta.t.unwrap_or(NO_T).to_le_bytes());
    let flags = u64::from(tr.terminated)
        | (u64::from(tr.truncated) << 1)
        | (u64::from(meta.episode_start) << 2);
    out.extend_from_slice(&flags.to_le_bytes());
    out.extend_from_slice(&tr.reward.to_le_bytes());
    for x in tr.obs.iter().chain(tr.action).chain(tr.next_obs) {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// Encodes steps as one batch (for Rust publishers: loadgen, tests). All steps must have the
/// dimensions of the first.
pub fn encode_binary_steps(steps: &[Transition]) -> Result<Vec<u8>, EncodeError> {
    let Some(first) = steps.first() else {
        return Err(EncodeError::Empty);
    };
    let (od, ad) = (first.obs.len(), first.action.len());
    let (od16, ad16) = header_dims(od, ad)?;
    let count = u32::try_from(steps.len()).map_err(|_| EncodeError::TooMany(steps.len()))?;
    let mut out = Vec::with_capacity(HEADER_LEN + steps.len() * record_len(od, ad));
    out.extend_from_slice(&header(count, od16, ad16));
    for (i, s) in steps.iter().enumerate() {
        if s.obs.len() != od || s.next_obs.len() != od || s.action.len() != ad {
            return Err(EncodeError::Mixed(i));
        }
        push_record(
            &mut out,
            StepMeta {
                t: s.t,
                episode_start: s.episode_start,
            },
            &s.as_ref(),
        );
    }
    Ok(out)
}

/// Reads a little-endian u16/u32/u64/f64 at `at` (the caller has checked the length).
fn le<const N: usize>(b: &[u8], at: usize) -> [u8; N] {
    let mut out = [0u8; N];
    if let Some(s) = b.get(at..at + N) {
        out.copy_from_slice(s);
    }
    out
}

/// The header's count and dimensions, once it and the payload's length are consistent.
fn read_header(bytes: &[u8]) -> Result<(usize, usize, usize), (Reason, String)> {
    let bad = |m: String| (Reason::MalformedBinary, m);
    if bytes.len() < HEADER_LEN {
        return Err(bad(format!(
            "{} bytes, shorter than the header",
            bytes.len()
        )));
    }
    if &bytes[..4] != MAGIC {
        return Err(bad("bad magic (expected EDS1)".into()));
    }
    let version = u16::from_le_bytes(le(bytes, 4));
    if version != VERSION {
        return Err(bad(format!("version {version}, expected {VERSION}")));
    }
    let reserved = u16::from_le_bytes(le(bytes, 6));
    if reserved != 0 {
        // Kept for a later version's use: a batch that sets it is one this daemon cannot read.
        return Err(bad(format!(
            "reserved header field is {reserved}, expected 0"
        )));
    }
    let count = u32::from_le_bytes(le(bytes, 8)) as usize;
    if count == 0 {
        // No encoder writes one (`EncodeError::Empty`); a message that carries nothing is
        // counted, not passed over in silence.
        return Err(bad("a batch of no steps".into()));
    }
    let od = u16::from_le_bytes(le(bytes, 12)) as usize;
    let ad = u16::from_le_bytes(le(bytes, 14)) as usize;
    if od == 0 || ad == 0 {
        return Err(bad("obs_dim and action_dim must be positive".into()));
    }
    let expected = count
        .checked_mul(record_len(od, ad))
        .and_then(|n| n.checked_add(HEADER_LEN));
    if expected != Some(bytes.len()) {
        return Err(bad(format!(
            "{} bytes, expected {} for {count} steps of obs_dim {od}, action_dim {ad}",
            bytes.len(),
            expected.map_or_else(|| "overflow".to_string(), |n| n.to_string())
        )));
    }
    Ok((count, od, ad))
}

/// Decodes a batch and hands its good steps to the sink in runs ([`Sink::transitions`]).
/// `scratch` holds the batch's floats and is reused between calls, so decoding allocates
/// nothing once it has grown to the largest batch.
pub fn decode_binary_steps(bytes: &[u8], scratch: &mut Vec<f64>, sink: &mut impl Sink) {
    let (count, od, ad) = match read_header(bytes) {
        Ok(h) => h,
        Err((r, m)) => return sink.reject(r, &m),
    };
    let floats = 2 * od + ad;
    let record = record_len(od, ad);
    // Every record's floats first, so that the steps of a run can borrow them together.
    scratch.clear();
    scratch.resize(count * floats, 0.0);
    // `floats` is at least 3 (the header refused zero dimensions); `max` keeps that local.
    for (i, values) in scratch.chunks_exact_mut(floats.max(1)).enumerate() {
        let at = HEADER_LEN + i * record + 24;
        for (j, x) in values.iter_mut().enumerate() {
            *x = f64::from_le_bytes(le(bytes, at + 8 * j));
        }
    }
    let mut runs = Runs::new();
    for (i, values) in scratch.chunks_exact(floats.max(1)).enumerate() {
        let at = HEADER_LEN + i * record;
        let t = u64::from_le_bytes(le(bytes, at));
        let flags = u64::from_le_bytes(le(bytes, at + 8));
        let reward = f64::from_le_bytes(le(bytes, at + 16));
        if flags & !7 != 0 {
            sink.reject(
                Reason::MalformedBinary,
                &format!("step {i}: unknown flag bits"),
            );
            continue;
        }
        let (obs, rest) = values.split_at(od);
        let (action, next_obs) = rest.split_at(ad);
        let tr = TransitionRef {
            obs,
            action,
            reward,
            next_obs,
            terminated: flags & 1 != 0,
            truncated: flags & 2 != 0,
        };
        match check_step(&tr) {
            Ok(()) => runs.push(
                tr,
                StepMeta {
                    t: (t != NO_T).then_some(t),
                    episode_start: flags & 4 != 0,
                },
                sink,
            ),
            Err((r, m)) => sink.reject(r, &m),
        }
    }
    runs.flush(sink);
}

#[cfg(test)]
mod tests {
    use super::super::tests::{Rec, step};
    use super::*;

    #[test]
    fn binary_round_trip_and_every_truncation_rejected() {
        let steps = vec![step(0, 0.1), step(1, 0.2), step(2, -3.5)];
        let bytes = encode_binary_steps(&steps).unwrap();
        assert_eq!(bytes.len(), 16 + 3 * (24 + 8 * 5));
        assert_eq!(&bytes[..HEADER_LEN], &header(3, 2, 1));
        let mut scratch = Vec::new();
        let mut r = Rec::default();
        decode_binary_steps(&bytes, &mut scratch, &mut r);
        assert!(r.bad.is_empty());
        let got: Vec<Transition> = r.ok.into_iter().map(|(t, _)| t).collect();
        assert_eq!(got, steps);
        for cut in 0..bytes.len() {
            let mut r = Rec::default();
            decode_binary_steps(&bytes[..cut], &mut scratch, &mut r);
            assert_eq!((r.ok.len(), r.bad.len()), (0, 1), "cut at {cut}");
        }
        let mut nan = steps.clone();
        nan[1].action[0] = f64::NAN;
        let bytes = encode_binary_steps(&nan).unwrap();
        let mut r = Rec::default();
        decode_binary_steps(&bytes, &mut scratch, &mut r);
        assert_eq!((r.ok.len(), r.bad), (2, vec![Reason::NonFinite]));
    }

    #[test]
    fn a_set_reserved_field_or_an_empty_batch_is_rejected() {
        let mut scratch = Vec::new();
        let mut bytes = encode_binary_steps(&[step(0, 0.1)]).unwrap();
        bytes[6] = 1;
        let mut r = Rec::default();
        decode_binary_steps(&bytes, &mut scratch, &mut r);
        assert_eq!((r.ok.len(), r.bad), (0, vec![Reason::MalformedBinary]));
        let mut r = Rec::default();
        decode_binary_steps(&header(0, 2, 1), &mut scratch, &mut r);
        assert_eq!((r.ok.len(), r.bad), (0, vec![Reason::MalformedBinary]));
    }

    #[test]
    fn encoding_refuses_what_the_format_cannot_hold() {
        assert_eq!(encode_binary_steps(&[]), Err(EncodeError::Empty));
        let mut mixed = vec![step(0, 0.1), step(1, 0.2)];
        mixed[1].action.push(1.0);
        assert_eq!(encode_binary_steps(&mixed), Err(EncodeError::Mixed(1)));
        assert!(header_dims(70_000, 1).is_err());
        assert!(header_dims(1, 0).is_err());
    }
}
