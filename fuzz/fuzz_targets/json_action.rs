//! `<prefix>/<agent>/action`: `decode_action` never panics; what it accepts is a non-empty,
//! finite action that encodes to bytes decoding to the same message, bit for bit.
#![no_main]

use envdrift::wire::{decode_action, encode_json};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(m) = decode_action(data) else { return };
    assert!(
        !m.action.is_empty() && m.action.iter().all(|x| x.is_finite()),
        "{m:?}"
    );
    let bytes = encode_json(&m);
    let back = decode_action(&bytes).expect("an accepted action re-encodes to one");
    assert_eq!(back.t, m.t);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back.action), bits(&m.action));
    assert_eq!(encode_json(&back), bytes);
});
