//! The binary step batch `envdrift-steps-v1`: `decode_binary_steps` never panics. A batch
//! whose header does not fit its length (checked here independently, from the format's
//! definition) is one `malformed_binary` rejection and no step; one that fits yields one
//! outcome per record (a step or a rejection), every step with the header's dimensions and
//! finite values. A header fits only with its reserved field 0 and at least one record. The
//! decode does not depend on what the reused scratch buffer held. A batch with nothing rejected
//! re-encodes to its own bytes and carries the same steps as JSON.
#![no_main]

use envdrift::wire::binary::{HEADER_LEN, record_len};
use envdrift::wire::{Reason, decode_binary_steps, encode_binary_steps};
use envdrift_fuzz::{Collect, assert_json_round_trip, assert_valid_step, same_bits};
use libfuzzer_sys::fuzz_target;

/// `(count, obs_dim, action_dim)` when the header is valid and the length is exact.
fn header(data: &[u8]) -> Option<(usize, usize, usize)> {
    let h = data.get(..HEADER_LEN)?;
    let u16_at = |i: usize| u16::from_le_bytes([h[i], h[i + 1]]) as usize;
    let count = u32::from_le_bytes([h[8], h[9], h[10], h[11]]) as usize;
    let (od, ad) = (u16_at(12), u16_at(14));
    let fits = &h[..4] == b"EDS1"
        && u16_at(4) == 1
        && u16_at(6) == 0
        && count > 0
        && od > 0
        && ad > 0
        && (data.len() - HEADER_LEN) as u128 == count as u128 * record_len(od, ad) as u128;
    fits.then_some((count, od, ad))
}

fuzz_target!(|data: &[u8]| {
    let mut got = Collect::default();
    decode_binary_steps(data, &mut Vec::new(), &mut got);
    // The daemon reuses one scratch buffer across batches of any dimensions.
    let mut dirty = vec![f64::NAN; 37];
    let mut again = Collect::default();
    decode_binary_steps(data, &mut dirty, &mut again);
    assert!(same_bits(&again.steps, &got.steps) && again.rejected == got.rejected);

    got.steps.iter().for_each(assert_valid_step);
    let Some((count, od, ad)) = header(data) else {
        assert!(got.steps.is_empty(), "steps from a malformed batch");
        assert_eq!(got.rejected, vec![Reason::MalformedBinary]);
        return;
    };
    assert_eq!(
        got.steps.len() + got.rejected.len(),
        count,
        "one outcome per record"
    );
    for s in &got.steps {
        assert_eq!(
            (s.obs.len(), s.action.len()),
            (od, ad),
            "the header's dimensions"
        );
    }
    if got.rejected.is_empty() && !got.steps.is_empty() {
        let bytes = encode_binary_steps(&got.steps).expect("accepted steps encode");
        assert_eq!(bytes, data, "re-encoding gives the batch back");
        assert_json_round_trip(&got.steps);
    }
});
