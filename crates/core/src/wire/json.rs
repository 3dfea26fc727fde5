//! The JSON messages: `state` and `action` (as a gymnasium loop produces them; the daemon
//! joins them into transitions) and `step` (one whole transition, or an array of them).
//!
//! Each message is one type that serialises (the publisher, borrowing its slices) and
//! deserialises (the daemon, owning them), so the two sides cannot drift apart.

use std::borrow::Cow;

use serde::{Deserialize, Serialize};

use super::runs::Runs;
use super::{Reason, Sink, StepMeta, check_step};
use crate::data::TransitionRef;

/// `<prefix>/<agent>/state`: the observation at step `t`, with the reward and end flags of the
/// step that led to it (absent only on the first state of an episode).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateMsg<'a> {
    pub t: u64,
    pub obs: Cow<'a, [f64]>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reward: Option<f64>,
    #[serde(default)]
    pub terminated: bool,
    #[serde(default)]
    pub truncated: bool,
    #[serde(default)]
    pub episode_start: bool,
}

impl<'a> StateMsg<'a> {
    /// The first state of an episode: no reward yet.
    pub fn start(t: u64, obs: &'a [f64]) -> Self {
        Self {
            t,
            obs: Cow::Borrowed(obs),
            reward: None,
            terminated: false,
            truncated: false,
            episode_start: true,
        }
    }

    /// The state a transition leads to (`t` is its step index), with its reward and flags.
    pub fn next(t: u64, tr: &TransitionRef<'a>) -> Self {
        Self {
            t,
            obs: Cow::Borrowed(tr.next_obs),
            reward: Some(tr.reward),
            terminated: tr.terminated,
            truncated: tr.truncated,
            episode_start: false,
        }
    }
}

/// `<prefix>/<agent>/action`: the action taken in state `t`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionMsg<'a> {
    pub t: u64,
    pub action: Cow<'a, [f64]>,
}

impl<'a> ActionMsg<'a> {
    pub fn new(t: u64, action: &'a [f64]) -> Self {
        Self {
            t,
            action: Cow::Borrowed(action),
        }
    }
}

/// `<prefix>/<agent>/step`: one whole transition, the fields of a transition file's line
/// (`agent` is accepted and ignored: the key names the agent).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StepMsg<'a> {
    pub obs: Cow<'a, [f64]>,
    pub action: Cow<'a, [f64]>,
    pub reward: f64,
    pub next_obs: Cow<'a, [f64]>,
    #[serde(default)]
    pub terminated: bool,
    #[serde(default)]
    pub truncated: bool,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub agent: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub t: Option<u64>,
    /// The first step of an episode; see [`super::StepMeta::episode_start`].
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub episode_start: bool,
}

impl<'a> StepMsg<'a> {
    pub fn new(t: Option<u64>, tr: &TransitionRef<'a>) -> Self {
        Self {
            obs: Cow::Borrowed(tr.obs),
            action: Cow::Borrowed(tr.action),
            reward: tr.reward,
            next_obs: Cow::Borrowed(tr.next_obs),
            terminated: tr.terminated,
            truncated: tr.truncated,
            agent: None,
            t,
            episode_start: false,
        }
    }

    /// The same step, marked as the first of an episode or not.
    pub fn starting(self, episode_start: bool) -> Self {
        Self {
            episode_start,
            ..self
        }
    }

    pub fn meta(&self) -> StepMeta {
        StepMeta {
            t: self.t,
            episode_start: self.episode_start,
        }
    }

    pub fn as_ref(&self) -> TransitionRef<'_> {
        TransitionRef {
            obs: &self.obs,
            action: &self.action,
            reward: self.reward,
            next_obs: &self.next_obs,
            terminated: self.terminated,
            truncated: self.truncated,
        }
    }
}

/// A message as the bytes put on the wire. Serialising these types cannot fail (no maps with
/// non-string keys; a non-finite float is written as `null`, which the publisher's step check
/// has refused before).
pub fn encode_json(msg: &impl Serialize) -> Vec<u8> {
    serde_json::to_vec(msg).unwrap_or_default()
}

/// A JSON parse failure: the stable reason and serde's message (for the rate-limited log).
fn json_error(bytes: &[u8], e: serde_json::Error) -> (Reason, String) {
    // NaN and Infinity are not JSON, but Python's json.dumps writes them by default: name the
    // real problem instead of a syntax error.
    let has = |needle: &[u8]| bytes.windows(needle.len()).any(|w| w == needle);
    if e.is_syntax() && (has(b"NaN") || has(b"Infinity")) {
        return (Reason::NonFinite, e.to_string());
    }
    (Reason::MalformedJson, e.to_string())
}

fn check_values(name: &str, v: &[f64]) -> Result<(), (Reason, String)> {
    if v.is_empty() {
        return Err((Reason::MalformedJson, format!("{name} is empty")));
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err((Reason::NonFinite, format!("{name}[{i}] is not finite")));
    }
    Ok(())
}

pub fn decode_state(bytes: &[u8]) -> Result<StateMsg<'static>, (Reason, String)> {
    let m: StateMsg = serde_json::from_slice(bytes).map_err(|e| json_error(bytes, e))?;
    check_values("obs", &m.obs)?;
    match m.reward {
        Some(r) if !r.is_finite() => Err((Reason::NonFinite, "reward is not finite".into())),
        None if !m.episode_start => Err((
            Reason::MalformedJson,
            "reward is required unless episode_start is true".into(),
        )),
        _ => Ok(m),
    }
}

pub fn decode_action(bytes: &[u8]) -> Result<ActionMsg<'static>, (Reason, String)> {
    let m: ActionMsg = serde_json::from_slice(bytes).map_err(|e| json_error(bytes, e))?;
    check_values("action", &m.action)?;
    Ok(m)
}

/// JSON steps: one object or an array of them. Each decoded step is checked; the good ones go
/// to the sink in order, in runs of up to [`super::SINK_RUN`] ([`Sink::transitions`]), a bad
/// one is reported to [`Sink::reject`] and the rest go on. A payload that is not JSON at all
/// is one rejection.
pub fn decode_json_steps(bytes: &[u8], sink: &mut impl Sink) {
    let first = bytes.iter().find(|b| !b.is_ascii_whitespace());
    let steps: Result<Vec<StepMsg>, _> = if first == Some(&b'[') {
        serde_json::from_slice(bytes)
    } else {
        serde_json::from_slice(bytes).map(|s| vec![s])
    };
    let steps = match steps {
        Ok(v) if v.is_empty() => {
            // Nothing to score, and no client sends it: counted rather than passed over.
            return sink.reject(Reason::MalformedJson, &"an empty array of steps");
        }
        Ok(v) => v,
        Err(e) => {
            let (r, m) = json_error(bytes, e);
            return sink.reject(r, &m);
        }
    };
    let mut runs = Runs::new();
    for s in &steps {
        let tr = s.as_ref();
        match check_step(&tr) {
            Ok(()) => runs.push(tr, s.meta(), sink),
            Err((r, m)) => sink.reject(r, &m),
        }
    }
    runs.flush(sink);
}

#[cfg(test)]
mod tests {
    use super::super::tests::{Rec, step};
    use super::*;
    use crate::data::Transition;

    #[test]
    fn json_messages_and_their_rejections() {
        let s = decode_state(br#"{"t":3,"obs":[1,2],"reward":-1,"terminated":true}"#).unwrap();
        assert_eq!((s.t, s.reward, s.terminated), (3, Some(-1.0), true));
        let s = decode_state(br#"{"t":0,"obs":[1],"episode_start":true}"#).unwrap();
        assert!(s.episode_start);
        let r = |b: &[u8]| decode_state(b).unwrap_err().0;
        assert_eq!(r(br#"{"t":0,"obs":[1]}"#), Reason::MalformedJson);
        assert_eq!(r(br#"{"t":0,"obs":[NaN],"reward":0}"#), Reason::NonFinite);
        assert_eq!(
            r(br#"{"t":0,"obs":[1],"reward":Infinity}"#),
            Reason::NonFinite
        );
        assert_eq!(
            r(br#"{"t":-1,"obs":[1],"reward":0}"#),
            Reason::MalformedJson
        );
        assert_eq!(r(br#"{"t":0,"obs":[],"reward":0}"#), Reason::MalformedJson);
        assert_eq!(
            r(br#"{"t":0,"obs":[1],"reward":0,"rew":1}"#),
            Reason::MalformedJson
        );
        assert_eq!(r(b"\xff\xfe"), Reason::MalformedJson);
        assert_eq!(
            r(br#"{"t":0,"obs":[1e999],"reward":0}"#),
            Reason::MalformedJson
        );
        let a = decode_action(br#"{"t":3,"action":[0.5]}"#).unwrap();
        assert_eq!(a.action.as_ref(), [0.5]);
        assert_eq!(
            decode_action(br#"{"t":3}"#).unwrap_err().0,
            Reason::MalformedJson
        );
    }

    #[test]
    fn what_is_encoded_decodes_to_the_same_message() {
        let tr = step(4, 0.5);
        let s = StateMsg::next(5, &tr.as_ref());
        assert_eq!(decode_state(&encode_json(&s)).unwrap(), s);
        let s = StateMsg::start(4, &tr.obs);
        assert_eq!(decode_state(&encode_json(&s)).unwrap(), s);
        let a = ActionMsg::new(4, &tr.action);
        assert_eq!(decode_action(&encode_json(&a)).unwrap(), a);
        // A step message is a transition file's line.
        let m = StepMsg::new(tr.t, &tr.as_ref());
        let back: Transition = serde_json::from_slice(&encode_json(&m)).unwrap();
        assert_eq!(back, tr);
    }

    fn collect_json(b: &[u8]) -> (Vec<(Transition, Option<u64>)>, Vec<Reason>) {
        let mut r = Rec::default();
        decode_json_steps(b, &mut r);
        (r.ok, r.bad)
    }

    #[test]
    fn an_empty_array_of_steps_is_rejected() {
        for b in [&b"[]"[..], b"  [ ]\n"] {
            assert_eq!(collect_json(b), (vec![], vec![Reason::MalformedJson]));
        }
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
        assert_eq!(bad, vec![Reason::WrongDimension]);
        let (ok, bad) = collect_json(b"[1,2");
        assert_eq!((ok.len(), bad), (0, vec![Reason::MalformedJson]));
    }
}
