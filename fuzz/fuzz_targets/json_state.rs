//! `<prefix>/<agent>/state`: `decode_state` never panics; what it accepts has a non-empty,
//! finite observation and a finite reward (absent only on an episode's first state), and
//! encodes to bytes that decode to the same message and encode to the same bytes again.
#![no_main]

use envdrift::wire::{decode_state, encode_json};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(m) = decode_state(data) else { return };
    assert!(
        !m.obs.is_empty() && m.obs.iter().all(|x| x.is_finite()),
        "{m:?}"
    );
    match m.reward {
        Some(r) => assert!(r.is_finite(), "{m:?}"),
        None => assert!(m.episode_start, "{m:?}"),
    }
    let bytes = encode_json(&m);
    let back = decode_state(&bytes).expect("an accepted state re-encodes to one");
    assert_eq!(back, m);
    let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&back.obs), bits(&m.obs));
    assert_eq!(back.reward.map(f64::to_bits), m.reward.map(f64::to_bits));
    assert_eq!(encode_json(&back), bytes);
});
