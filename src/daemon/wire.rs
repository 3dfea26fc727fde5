//! The wire format (`docs/wire-protocol.md`): key expressions, JSON state/action/step messages
//! and the binary step batch. Decoding validates everything a later stage would trip on, so a
//! bad message is rejected here with a stable reason and never reaches a pipeline.

use serde::Deserialize;

use crate::data::{Transition, TransitionRef};

/// Stable rejection reasons: the `reason` label of `envdrift_rejected_messages_total`.
pub mod reason {
    pub const MALFORMED_JSON: &str = "malformed_json";
    pub const MALFORMED_BINARY: &str = "malformed_binary";
    pub const NON_FINITE: &str = "non_finite";
    pub const WRONG_DIMENSION: &str = "wrong_dimension";
    pub const DUPLICATE_T: &str = "duplicate_t";
    pub const OUT_OF_ORDER_T: &str = "out_of_order_t";
    pub const GAP: &str = "gap";
    pub const MISSING_ACTION: &str = "missing_action";
    pub const ORPHAN_ACTION: &str = "orphan_action";
    pub const INVALID_AGENT: &str = "invalid_agent";
    pub const UNKNOWN_KEY: &str = "unknown_key";
    pub const UNKNOWN_AGENT_LIMIT: &str = "unknown_agent_limit";
    pub const NO_MONITOR: &str = "no_monitor";
}

/// Where decoded steps and rejections go (the joiner and the engine implement it).
pub trait Sink {
    /// A complete, checked transition; `t` is the step index of its first state, if known.
    fn transition(&mut self, tr: &TransitionRef<'_>, t: Option<u64>);
    /// Something could not be used: a stable reason and a detail for the (rate-limited) log.
    fn reject(&mut self, reason: &'static str, detail: &dyn std::fmt::Display);
}

/// The Zenoh encoding string of the binary step batch.
pub const BINARY_STEPS_ENCODING: &str = "application/octet-stream;envdrift-steps-v1";
const BINARY_MAGIC: &[u8; 4] = b"EDS1";
const BINARY_VERSION: u16 = 1;
const HEADER_LEN: usize = 16;
const NO_T: u64 = u64::MAX;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    State,
    Action,
    Step,
    /// Our own output; ignored on input.
    Alarm,
}

/// Splits `<prefix>/<agent>/<topic>` into agent and topic.
pub fn parse_key<'a>(key: &'a str, prefix: &str) -> Result<(&'a str, Topic), &'static str> {
    let rest = key
        .strip_prefix(prefix)
        .and_then(|r| r.strip_prefix('/'))
        .ok_or(reason::UNKNOWN_KEY)?;
    let (agent, topic) = rest.split_once('/').ok_or(reason::UNKNOWN_KEY)?;
    let topic = match topic {
        "state" => Topic::State,
        "action" => Topic::Action,
        "step" => Topic::Step,
        "alarm" => Topic::Alarm,
        _ => return Err(reason::UNKNOWN_KEY),
    };
    if !super::config::is_name(agent) {
        return Err(reason::INVALID_AGENT);
    }
    Ok((agent, topic))
}

/// `<prefix>/<agent>/state`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateMsg {
    pub t: u64,
    pub obs: Vec<f64>,
    #[serde(default)]
    pub reward: Option<f64>,
    #[serde(default)]
    pub terminated: bool,
    #[serde(default)]
    pub truncated: bool,
    #[serde(default)]
    pub episode_start: bool,
}

/// `<prefix>/<agent>/action`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionMsg {
    pub t: u64,
    pub action: Vec<f64>,
}

/// A JSON parse failure: the stable reason and serde's message (for the rate-limited log).
fn json_error(bytes: &[u8], e: serde_json::Error) -> (&'static str, String) {
    // NaN and Infinity are not JSON, but Python's json.dumps writes them by default: name the
    // real problem instead of a syntax error.
    let has = |needle: &[u8]| bytes.windows(needle.len()).any(|w| w == needle);
    if e.is_syntax() && (has(b"NaN") || has(b"Infinity")) {
        return (reason::NON_FINITE, e.to_string());
    }
    (reason::MALFORMED_JSON, e.to_string())
}

fn check_values(name: &str, v: &[f64]) -> Result<(), (&'static str, String)> {
    if v.is_empty() {
        return Err((reason::MALFORMED_JSON, format!("{name} is empty")));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err((reason::NON_FINITE, format!("{name}[{i}] is not finite")));
    }
    Ok(())
}

pub fn decode_state(bytes: &[u8]) -> Result<StateMsg, (&'static str, String)> {
    let m: StateMsg = serde_json::from_slice(bytes).map_err(|e| json_error(bytes, e))?;
    check_values("obs", &m.obs)?;
    match m.reward {
        Some(r) if !r.is_finite() => Err((reason::NON_FINITE, "reward is not finite".into())),
        None if !m.episode_start => Err((
            reason::MALFORMED_JSON,
            "reward is required unless episode_start is true".into(),
        )),
        _ => Ok(m),
    }
}

pub fn decode_action(bytes: &[u8]) -> Result<ActionMsg, (&'static str, String)> {
    let m: ActionMsg = serde_json::from_slice(bytes).map_err(|e| json_error(bytes, e))?;
    check_values("action", &m.action)?;
    Ok(m)
}

fn check_step(tr: &TransitionRef<'_>) -> Result<(), (&'static str, String)> {
    for (name, v) in [
        ("obs", tr.obs),
        ("action", tr.action),
        ("next_obs", tr.next_obs),
    ] {
        if v.is_empty() {
            return Err((reason::MALFORMED_JSON, format!("{name} is empty")));
        }
    }
    if tr.obs.len() != tr.next_obs.len() {
        return Err((
            reason::WRONG_DIMENSION,
            format!(
                "obs has {} values, next_obs {}",
                tr.obs.len(),
                tr.next_obs.len()
            ),
        ));
    }
    if let Some((field, i)) = tr.first_non_finite() {
        return Err((reason::NON_FINITE, format!("{field}[{i}] is not finite")));
    }
    Ok(())
}

/// JSON steps: one object or an array of them. Each decoded step is checked and handed to
/// `emit` in order; a bad step is reported to `reject` and the rest go on. A payload that is
/// not JSON at all is one rejection.
pub fn decode_json_steps(bytes: &[u8], sink: &mut impl Sink) {
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
    let steps: Vec<Transition> = if first == Some(&b'[') {
        match serde_json::from_slice(bytes) {
            Ok(v) => v,
            Err(e) => {
                let (r, m) = json_error(bytes, e);
                return sink.reject(r, &m);
            }
        }
    } else {
        match serde_json::from_slice(bytes) {
            Ok(v) => vec![v],
            Err(e) => {
                let (r, m) = json_error(bytes, e);
                return sink.reject(r, &m);
            }
        }
    };
    for s in &steps {
        let tr = s.as_ref();
        match check_step(&tr) {
            Ok(()) => sink.transition(&tr, s.t),
            Err((r, m)) => sink.reject(r, &m),
        }
    }
}

/// Reads a little-endian u16/u32/u64/f64 at `at` (the caller has checked the length).
fn le<const N: usize>(b: &[u8], at: usize) -> [u8; N] {
    let mut out = [0u8; N];
    if let Some(s) = b.get(at..at + N) {
        out.copy_from_slice(s);
    }
    out
}

/// The binary step batch. `scratch` is reused between calls so decoding allocates nothing
/// once it has grown to the record size.
pub fn decode_binary_steps(bytes: &[u8], scratch: &mut Vec<f64>, sink: &mut impl Sink) {
    let bad = |m: String| (reason::MALFORMED_BINARY, m);
    let header = || -> Result<(usize, usize, usize), (&'static str, String)> {
        if bytes.len() < HEADER_LEN {
            return Err(bad(format!(
                "{} bytes, shorter than the header",
                bytes.len()
            )));
        }
        if &bytes[..4] != BINARY_MAGIC {
            return Err(bad("bad magic (expected EDS1)".into()));
        }
        let version = u16::from_le_bytes(le(bytes, 4));
        if version != BINARY_VERSION {
            return Err(bad(format!("version {version}, expected {BINARY_VERSION}")));
        }
        let count = u32::from_le_bytes(le(bytes, 8)) as usize;
        let od = u16::from_le_bytes(le(bytes, 12)) as usize;
        let ad = u16::from_le_bytes(le(bytes, 14)) as usize;
        if od == 0 || ad == 0 {
            return Err(bad("obs_dim and action_dim must be positive".into()));
        }
        let record = 24 + 8 * (2 * od + ad);
        let expected = count
            .checked_mul(record)
            .and_then(|n| n.checked_add(HEADER_LEN));
        if expected != Some(bytes.len()) {
            return Err(bad(format!(
                "{} bytes, expected {} for {count} steps of obs_dim {od}, action_dim {ad}",
                bytes.len(),
                expected.map_or_else(|| "overflow".to_string(), |n| n.to_string())
            )));
        }
        Ok((count, od, ad))
    };
    let (count, od, ad) = match header() {
        Ok(h) => h,
        Err((r, m)) => return sink.reject(r, &m),
    };
    let floats = 2 * od + ad;
    let record = 24 + 8 * floats;
    scratch.clear();
    scratch.resize(floats, 0.0);
    for i in 0..count {
        let at = HEADER_LEN + i * record;
        let t = u64::from_le_bytes(le(bytes, at));
        let flags = u64::from_le_bytes(le(bytes, at + 8));
        let reward = f64::from_le_bytes(le(bytes, at + 16));
        if flags & !3 != 0 {
            sink.reject(
                reason::MALFORMED_BINARY,
                &format!("step {i}: unknown flag bits"),
            );
            continue;
        }
        for (j, x) in scratch.iter_mut().enumerate() {
            *x = f64::from_le_bytes(le(bytes, at + 24 + 8 * j));
        }
        let (obs, rest) = scratch.split_at(od);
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
            Ok(()) => sink.transition(&tr, (t != NO_T).then_some(t)),
            Err((r, m)) => sink.reject(r, &m),
        }
    }
}

/// Encodes steps as a binary batch (for Rust publishers: loadgen, tests). All steps must have
/// the dimensions of the first.
pub fn encode_binary_steps(steps: &[Transition]) -> Result<Vec<u8>, String> {
    let Some(first) = steps.first() else {
        return Err("no steps".into());
    };
    let (od, ad) = (first.obs.len(), first.action.len());
    let (od16, ad16) = match (u16::try_from(od), u16::try_from(ad)) {
        (Ok(o), Ok(a)) if o > 0 && a > 0 => (o, a),
        _ => return Err(format!("dimensions {od}, {ad} do not fit the format")),
    };
    let count = u32::try_from(steps.len()).map_err(|_| "too many steps".to_string())?;
    let mut out = Vec::with_capacity(HEADER_LEN + steps.len() * (24 + 8 * (2 * od + ad)));
    out.extend_from_slice(BINARY_MAGIC);
    out.extend_from_slice(&BINARY_VERSION.to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&count.to_le_bytes());
    out.extend_from_slice(&od16.to_le_bytes());
    out.extend_from_slice(&ad16.to_le_bytes());
    for (i, s) in steps.iter().enumerate() {
        if s.obs.len() != od || s.next_obs.len() != od || s.action.len() != ad {
            return Err(format!("step {i} has other dimensions than step 0"));
        }
        out.extend_from_slice(&s.t.unwrap_or(NO_T).to_le_bytes());
        let flags = u64::from(s.terminated) | (u64::from(s.truncated) << 1);
        out.extend_from_slice(&flags.to_le_bytes());
        out.extend_from_slice(&s.reward.to_le_bytes());
        for x in s.obs.iter().chain(&s.action).chain(&s.next_obs) {
            out.extend_from_slice(&x.to_le_bytes());
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step(t: u64, x: f64) -> Transition {
        Transition {
            obs: vec![x, 1.0],
            action: vec![0.5],
            reward: -x,
            next_obs: vec![x + 0.1, 1.0],
            terminated: t % 2 == 1,
            truncated: false,
            agent: None,
            t: Some(t),
        }
    }

    #[test]
    fn keys() {
        assert_eq!(
            parse_key("envdrift/a-1/state", "envdrift"),
            Ok(("a-1", Topic::State))
        );
        assert_eq!(parse_key("x/y/a/step", "x/y"), Ok(("a", Topic::Step)));
        assert_eq!(
            parse_key("envdrift/a/b/state", "envdrift"),
            Err(reason::UNKNOWN_KEY)
        );
        assert_eq!(
            parse_key("envdrift/a/foo", "envdrift"),
            Err(reason::UNKNOWN_KEY)
        );
        assert_eq!(
            parse_key("envdriftx/a/state", "envdrift"),
            Err(reason::UNKNOWN_KEY)
        );
        assert_eq!(
            parse_key("envdrift/a b/state", "envdrift"),
            Err(reason::INVALID_AGENT)
        );
    }

    #[test]
    fn json_messages_and_their_rejections() {
        let s = decode_state(br#"{"t":3,"obs":[1,2],"reward":-1,"terminated":true}"#).unwrap();
        assert_eq!((s.t, s.reward, s.terminated), (3, Some(-1.0), true));
        let s = decode_state(br#"{"t":0,"obs":[1],"episode_start":true}"#).unwrap();
        assert!(s.episode_start);
        let r = |b: &[u8]| decode_state(b).unwrap_err().0;
        assert_eq!(r(br#"{"t":0,"obs":[1]}"#), reason::MALFORMED_JSON);
        assert_eq!(r(br#"{"t":0,"obs":[NaN],"reward":0}"#), reason::NON_FINITE);
        assert_eq!(
            r(br#"{"t":0,"obs":[1],"reward":Infinity}"#),
            reason::NON_FINITE
        );
        assert_eq!(
            r(br#"{"t":-1,"obs":[1],"reward":0}"#),
            reason::MALFORMED_JSON
        );
        assert_eq!(r(br#"{"t":0,"obs":[],"reward":0}"#), reason::MALFORMED_JSON);
        assert_eq!(
            r(br#"{"t":0,"obs":[1],"reward":0,"rew":1}"#),
            reason::MALFORMED_JSON
        );
        assert_eq!(r(b"\xff\xfe"), reason::MALFORMED_JSON);
        assert_eq!(
            r(br#"{"t":0,"obs":[1e999],"reward":0}"#),
            reason::MALFORMED_JSON
        );
        let a = decode_action(br#"{"t":3,"action":[0.5]}"#).unwrap();
        assert_eq!(a.action, vec![0.5]);
        assert_eq!(
            decode_action(br#"{"t":3}"#).unwrap_err().0,
            reason::MALFORMED_JSON
        );
    }

    #[derive(Default)]
    struct Rec {
        ok: Vec<(Transition, Option<u64>)>,
        bad: Vec<&'static str>,
    }

    impl Sink for Rec {
        fn transition(&mut self, tr: &TransitionRef<'_>, t: Option<u64>) {
            let tr = Transition {
                obs: tr.obs.to_vec(),
                action: tr.action.to_vec(),
                reward: tr.reward,
                next_obs: tr.next_obs.to_vec(),
                terminated: tr.terminated,
                truncated: tr.truncated,
                agent: None,
                t,
            };
            self.ok.push((tr, t));
        }
        fn reject(&mut self, reason: &'static str, _detail: &dyn std::fmt::Display) {
            self.bad.push(reason);
        }
    }

    fn collect_json(b: &[u8]) -> (Vec<(Transition, Option<u64>)>, Vec<&'static str>) {
        let mut r = Rec::default();
        decode_json_steps(b, &mut r);
        (r.ok, r.bad)
    }

    #[test]
    fn json_steps_single_and_batched() {
        let one = serde_json::to_vec(&step(4, 0.5)).unwrap();
        let (ok, bad) = collect_json(&one);
        assert_eq!((ok.len(), bad.len()), (1, 0));
        assert_eq!(ok[0].1, Some(4));
        let mut bad_dim = step(5, 1.0);
        bad_dim.next_obs.push(0.0);
        let batch = serde_json::to_vec(&vec![step(1, 0.1), bad_dim, step(6, 0.2)]).unwrap();
        let (ok, bad) = collect_json(&batch);
        assert_eq!(ok.len(), 2);
        assert_eq!(bad, vec![reason::WRONG_DIMENSION]);
        let (ok, bad) = collect_json(b"[1,2");
        assert_eq!((ok.len(), bad), (0, vec![reason::MALFORMED_JSON]));
    }

    #[test]
    fn binary_round_trip_and_every_truncation_rejected() {
        let steps = vec![step(0, 0.1), step(1, 0.2), step(2, -3.5)];
        let bytes = encode_binary_steps(&steps).unwrap();
        assert_eq!(bytes.len(), 16 + 3 * (24 + 8 * 5));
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
        assert_eq!((r.ok.len(), r.bad), (2, vec![reason::NON_FINITE]));
    }
}
