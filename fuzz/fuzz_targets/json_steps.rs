//! `<prefix>/<agent>/step` in JSON (one object or an array): `decode_json_steps` never
//! panics; every step it emits passes the wire check; re-encoded as JSON they decode to the
//! same steps, and so they do as a binary batch when they share dimensions (the two encodings
//! carry the same steps).
#![no_main]

use envdrift::wire::{decode_binary_steps, decode_json_steps, encode_binary_steps};
use envdrift_fuzz::{Collect, assert_json_round_trip, assert_valid_step, same_bits};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let mut got = Collect::default();
    decode_json_steps(data, &mut got);
    got.steps.iter().for_each(assert_valid_step);
    if got.steps.is_empty() {
        return;
    }
    assert_json_round_trip(&got.steps);
    let (od, ad) = (got.steps[0].obs.len(), got.steps[0].action.len());
    let uniform = got
        .steps
        .iter()
        .all(|s| s.obs.len() == od && s.action.len() == ad);
    // The binary header stores dimensions in a u16; `t = u64::MAX` is its "no t".
    let fits = od <= 65535 && ad <= 65535 && got.steps.iter().all(|s| s.t != Some(u64::MAX));
    if uniform && fits {
        let bytes = encode_binary_steps(&got.steps).expect("uniform steps encode");
        let mut back = Collect::default();
        decode_binary_steps(&bytes, &mut Vec::new(), &mut back);
        assert!(back.rejected.is_empty(), "{:?}", back.rejected);
        assert!(
            same_bits(&back.steps, &got.steps),
            "binary round trip changed the steps"
        );
    }
});
