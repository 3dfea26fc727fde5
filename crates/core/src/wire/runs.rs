//! Handing a message's checked transitions to a [`Sink`] in runs rather than one by one, so
//! that the sink can score a run together (the GP predicts up to `BATCH_INPUTS` inputs in one
//! matrix product, `gp/batch.rs`). The run lives on the stack: decoding allocates nothing
//! for it.

use super::{Sink, StepMeta};
use crate::data::TransitionRef;

/// The longest run handed over at once: the GP's batch, so that one run is one prediction.
pub const SINK_RUN: usize = crate::gp::BATCH_INPUTS;

const EMPTY: TransitionRef<'static> = TransitionRef {
    obs: &[],
    action: &[],
    reward: 0.0,
    next_obs: &[],
    terminated: false,
    truncated: false,
};

/// Collects consecutive transitions of one message and hands them over when [`SINK_RUN`] have
/// gathered, or at [`Runs::flush`] (the decoder's end of message). A run of one goes through
/// [`Sink::transition`], so single-step messages keep the one-step path.
pub(super) struct Runs<'a> {
    trs: [TransitionRef<'a>; SINK_RUN],
    metas: [StepMeta; SINK_RUN],
    len: usize,
}

impl<'a> Runs<'a> {
    pub(super) fn new() -> Self {
        Self {
            trs: [EMPTY; SINK_RUN],
            metas: [StepMeta::default(); SINK_RUN],
            len: 0,
        }
    }

    pub(super) fn push(&mut self, tr: TransitionRef<'a>, meta: StepMeta, sink: &mut impl Sink) {
        if let (Some(t), Some(m)) = (self.trs.get_mut(self.len), self.metas.get_mut(self.len)) {
            *t = tr;
            *m = meta;
            self.len += 1;
        }
        if self.len == SINK_RUN {
            self.flush(sink);
        }
    }

    pub(super) fn flush(&mut self, sink: &mut impl Sink) {
        match self.len {
            0 => {}
            1 => sink.transition(&self.trs[0], self.metas[0]),
            n => sink.transitions(&self.trs[..n], &self.metas[..n]),
        }
        self.len = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::super::tests::{Rec, step};
    use super::super::{
        StepMsg, decode_binary_steps, decode_json_steps, encode_binary_steps, encode_json,
    };
    use super::*;
    use crate::wire::Reason;

    /// Records the runs it is handed, and their steps through [`Rec`].
    #[derive(Default)]
    struct RunRec {
        runs: Vec<usize>,
        rec: Rec,
    }

    impl Sink for RunRec {
        fn transition(&mut self, tr: &TransitionRef<'_>, meta: StepMeta) {
            self.runs.push(1);
            self.rec.transition(tr, meta);
        }
        fn transitions(&mut self, trs: &[TransitionRef<'_>], metas: &[StepMeta]) {
            self.runs.push(trs.len());
            for (tr, m) in trs.iter().zip(metas) {
                self.rec.transition(tr, *m);
            }
        }
        fn reject(&mut self, reason: Reason, detail: &dyn std::fmt::Display) {
            self.rec.reject(reason, detail);
        }
    }

    #[test]
    fn both_decoders_hand_over_runs_in_order_and_reject_the_bad_steps() {
        // 150 steps, one of them not finite: runs of 64, 64 and 21, in order.
        let mut steps: Vec<_> = (0..150).map(|t| step(t, t as f64 * 0.01)).collect();
        steps[100].action[0] = f64::NAN;
        let want: Vec<u64> = (0..150).filter(|&t| t != 100).collect();
        let mut scratch = Vec::new();
        let mut bin = RunRec::default();
        decode_binary_steps(
            &encode_binary_steps(&steps).unwrap(),
            &mut scratch,
            &mut bin,
        );
        // JSON cannot carry NaN: the bad step there is an empty `obs`.
        let mut json_steps = steps.clone();
        json_steps[100].action[0] = 0.0;
        json_steps[100].obs.clear();
        let msgs: Vec<_> = json_steps
            .iter()
            .map(|s| StepMsg::new(s.t, &s.as_ref()))
            .collect();
        let mut json = RunRec::default();
        decode_json_steps(&encode_json(&msgs), &mut json);
        for (r, bad) in [(&bin, Reason::NonFinite), (&json, Reason::MalformedJson)] {
            assert_eq!(r.runs, vec![64, 64, 21]);
            assert!(r.runs.iter().all(|&n| n <= SINK_RUN));
            let got: Vec<u64> = r.rec.ok.iter().filter_map(|(_, t)| *t).collect();
            assert_eq!(got, want);
            assert_eq!(r.rec.bad, vec![bad]);
        }
        // A single step goes through `transition`.
        let mut one = RunRec::default();
        decode_binary_steps(
            &encode_binary_steps(&steps[..1]).unwrap(),
            &mut scratch,
            &mut one,
        );
        assert_eq!((one.runs, one.rec.ok.len()), (vec![1], 1));
    }
}
