//! The wire protocol (`docs/wire-protocol.md`), in one place: the key expressions and the name
//! rule, the JSON state/action/step messages (one set of types that both the publisher
//! serialises and the daemon deserialises), the step check, the binary step batch's encoder
//! and decoder, and the rejection reasons. The daemon decodes with it; `envdrift_publisher` (the
//! publisher behind `loadgen` and `demo`) encodes with it; the Python client's tests check
//! their bytes against `tests/data/wire/golden.json`, which this module's tests pin. A
//! protocol change touches this folder and that file.
//!
//! Pure code (no I/O, no Zenoh), so it is part of the numeric core and builds without the
//! daemon feature.

pub mod binary;
pub mod json;
mod reason;
mod runs;

pub use binary::{BINARY_STEPS_ENCODING, decode_binary_steps, encode_binary_steps};
pub use json::{
    ActionMsg, StateMsg, StepMsg, decode_action, decode_json_steps, decode_state, encode_json,
};
pub use reason::Reason;
pub use runs::SINK_RUN;

use crate::data::TransitionRef;

/// The key a topic lives on: `<prefix>/<agent>/<topic>`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Topic {
    State,
    Action,
    Step,
    /// Our own output; ignored on input.
    Alarm,
    /// Our own output too (an incident firing or resolved); ignored on input.
    Incident,
}

impl Topic {
    /// The key's last segment.
    pub const fn as_str(self) -> &'static str {
        match self {
            Topic::State => "state",
            Topic::Action => "action",
            Topic::Step => "step",
            Topic::Alarm => "alarm",
            Topic::Incident => "incident",
        }
    }
}

/// `<prefix>/<agent>/<topic>`, the key a publisher puts on.
pub fn key(prefix: &str, agent: &str, topic: Topic) -> String {
    format!("{prefix}/{agent}/{}", topic.as_str())
}

/// Splits `<prefix>/<agent>/<topic>` into agent and topic.
pub fn parse_key<'a>(key: &'a str, prefix: &str) -> Result<(&'a str, Topic), Reason> {
    let rest = key
        .strip_prefix(prefix)
        .and_then(|r| r.strip_prefix('/'))
        .ok_or(Reason::UnknownKey)?;
    let (agent, topic) = rest.split_once('/').ok_or(Reason::UnknownKey)?;
    let topic = match topic {
        "state" => Topic::State,
        "action" => Topic::Action,
        "step" => Topic::Step,
        "alarm" => Topic::Alarm,
        "incident" => Topic::Incident,
        _ => return Err(Reason::UnknownKey),
    };
    if !is_name(agent) {
        return Err(Reason::InvalidAgent);
    }
    Ok((agent, topic))
}

/// A character of an agent or monitor name.
pub fn is_name_char(c: char) -> bool {
    c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '-')
}

/// Agent and monitor names: one key segment of 1 to 128 safe characters (`[A-Za-z0-9_.-]`),
/// so a name can never add a segment to a key or need escaping.
pub fn is_name(s: &str) -> bool {
    !s.is_empty() && s.len() <= 128 && s.chars().all(is_name_char)
}

/// Where a transition sits in its publisher's run, as the wire says.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct StepMeta {
    /// The step index of its first state, if the publisher sent one.
    pub t: Option<u64>,
    /// The first transition of an episode: a `t` that goes back with this set is a restarted
    /// publisher's new run, not a step out of order.
    pub episode_start: bool,
}

impl StepMeta {
    pub const fn at(t: Option<u64>) -> Self {
        Self {
            t,
            episode_start: false,
        }
    }
}

/// Where decoded steps and rejections go (the joiner and the engine implement it).
pub trait Sink {
    /// A complete, checked transition and where it sits in its run.
    fn transition(&mut self, tr: &TransitionRef<'_>, meta: StepMeta);
    /// Consecutive complete, checked transitions of one message (at most [`SINK_RUN`]), in
    /// order, with their places in the run. A sink that scores runs together (the daemon's)
    /// overrides this; by default they go to [`Sink::transition`] one at a time. Steps of the
    /// message that were rejected may have been reported before the run is handed over.
    fn transitions(&mut self, trs: &[TransitionRef<'_>], metas: &[StepMeta]) {
        for (tr, meta) in trs.iter().zip(metas) {
            self.transition(tr, *meta);
        }
    }
    /// Something could not be used: a stable reason and a detail for the (rate-limited) log.
    fn reject(&mut self, reason: Reason, detail: &dyn std::fmt::Display);
}

/// What every step on the wire must satisfy, whichever encoding carries it: `obs`, `action` and
/// `next_obs` not empty, `next_obs` as long as `obs`, every value finite. The daemon rejects a
/// step that fails (with the reason); a publisher refuses to send it.
pub fn check_step(tr: &TransitionRef<'_>) -> Result<(), (Reason, String)> {
    for (name, v) in [
        ("obs", tr.obs),
        ("action", tr.action),
        ("next_obs", tr.next_obs),
    ] {
        if v.is_empty() {
            return Err((Reason::MalformedJson, format!("{name} is empty")));
        }
    }
    if tr.obs.len() != tr.next_obs.len() {
        return Err((
            Reason::WrongDimension,
            format!(
                "obs has {} values, next_obs {}",
                tr.obs.len(),
                tr.next_obs.len()
            ),
        ));
    }
    if let Some((field, i)) = tr.first_non_finite() {
        return Err((Reason::NonFinite, format!("{field}[{i}] is not finite")));
    }
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::data::Transition;

    #[derive(Default)]
    pub(crate) struct Rec {
        pub ok: Vec<(Transition, Option<u64>)>,
        pub bad: Vec<Reason>,
    }

    impl Sink for Rec {
        fn transition(&mut self, tr: &TransitionRef<'_>, meta: StepMeta) {
            let tr = Transition {
                obs: tr.obs.to_vec(),
                action: tr.action.to_vec(),
                reward: tr.reward,
                next_obs: tr.next_obs.to_vec(),
                terminated: tr.terminated,
                truncated: tr.truncated,
                agent: None,
                t: meta.t,
                episode_start: meta.episode_start,
            };
            self.ok.push((tr, meta.t));
        }
        fn reject(&mut self, reason: Reason, _detail: &dyn std::fmt::Display) {
            self.bad.push(reason);
        }
    }

    pub(crate) fn step(t: u64, x: f64) -> Transition {
        Transition {
            obs: vec![x, 1.0],
            action: vec![0.5],
            reward: -x,
            next_obs: vec![x + 0.1, 1.0],
            terminated: t % 2 == 1,
            truncated: false,
            agent: None,
            t: Some(t),
            episode_start: t == 0,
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
            Err(Reason::UnknownKey)
        );
        assert_eq!(
            parse_key("envdrift/a/foo", "envdrift"),
            Err(Reason::UnknownKey)
        );
        assert_eq!(
            parse_key("envdriftx/a/state", "envdrift"),
            Err(Reason::UnknownKey)
        );
        assert_eq!(
            parse_key("envdrift/a b/state", "envdrift"),
            Err(Reason::InvalidAgent)
        );
        for topic in [
            Topic::State,
            Topic::Action,
            Topic::Step,
            Topic::Alarm,
            Topic::Incident,
        ] {
            assert_eq!(parse_key(&key("p/q", "a", topic), "p/q"), Ok(("a", topic)));
        }
    }

    #[test]
    fn names_are_checked() {
        assert!(is_name("pendulum-1.a_b"));
        assert!(!is_name(""));
        assert!(!is_name("a/b"));
        assert!(!is_name(&"x".repeat(129)));
        assert!(is_name(&"x".repeat(128)));
    }

    /// The fixture the Python client's tests read too (clients/python/tests/test_golden.py):
    /// the same steps and messages must give the same bytes on both sides.
    #[test]
    fn golden_fixture_matches() {
        #[derive(serde::Deserialize)]
        struct Golden {
            steps: Vec<Transition>,
            binary_hex: String,
            state: serde_json::Value,
            state_json: String,
            action_json: String,
            step_json: String,
        }
        let text = include_str!("../../../../tests/data/wire/golden.json");
        let g: Golden = serde_json::from_str(text).unwrap();
        let bytes = encode_binary_steps(&g.steps).unwrap();
        let hex: String = bytes.iter().map(|b| format!("{b:02x}")).collect();
        assert_eq!(hex, g.binary_hex);
        let mut r = Rec::default();
        decode_binary_steps(&bytes, &mut Vec::new(), &mut r);
        let back: Vec<Transition> = r.ok.into_iter().map(|(t, _)| t).collect();
        assert_eq!(back, g.steps);

        let s0 = g.steps[0].as_ref();
        let state = StateMsg::next(g.steps[0].t.unwrap() + 1, &s0);
        assert_eq!(
            String::from_utf8(encode_json(&state)).unwrap(),
            g.state_json
        );
        assert_eq!(decode_state(g.state_json.as_bytes()).unwrap(), state);
        assert_eq!(serde_json::to_value(&state).unwrap(), g.state);
        let action = ActionMsg::new(g.steps[0].t.unwrap(), s0.action);
        assert_eq!(
            String::from_utf8(encode_json(&action)).unwrap(),
            g.action_json
        );
        let step = StepMsg::new(g.steps[0].t, &s0);
        assert_eq!(String::from_utf8(encode_json(&step)).unwrap(), g.step_json);
        let mut r = Rec::default();
        decode_json_steps(g.step_json.as_bytes(), &mut r);
        assert_eq!(r.ok[0].0, g.steps[0]);
    }
}
