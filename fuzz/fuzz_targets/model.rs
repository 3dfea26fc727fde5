//! The model file: `ModelSnapshot::from_bytes` never panics. Its SHA-256 would stop almost
//! every mutated input before the payload decoder, so an input whose first byte is odd is
//! taken as a payload instead: the target writes a header of a format version this build reads (the
//! second byte) with the right length and checksum around the rest. A snapshot that decodes
//! is valid, has the GP its kind and dimensions call for, writes out and reads back to the
//! same bytes, has an id, and serves a step of its declared dimensions without a panic.
#![no_main]

use envdrift::data::TransitionRef;
use envdrift::detect::DetectorSpec;
use envdrift::model::{FORMAT_VERSION, MAGIC, ModelSnapshot};
use envdrift::monitor::{LoadedModel, Pipeline, PipelineOptions};
use libfuzzer_sys::fuzz_target;
use sha2::{Digest, Sha256};

fn with_header(version: u32, body: &[u8]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&version.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&Sha256::digest(body));
    out.extend_from_slice(body);
    out
}

fuzz_target!(|data: &[u8]| {
    let file = match data {
        [mode, version, body @ ..] if mode & 1 == 1 => {
            with_header(u32::from(*version) % FORMAT_VERSION + 1, body)
        }
        [_, rest @ ..] => rest.to_vec(),
        [] => return,
    };
    let Ok(s) = ModelSnapshot::from_bytes(&file) else {
        return;
    };
    s.validate().expect("a decoded snapshot is valid");
    match (s.kind.gp_dims(s.obs_dim, s.action_dim), &s.gp) {
        (Some((din, dout)), Some(gp)) => {
            assert_eq!((gp.input_dim(), gp.output_dim()), (din, dout));
        }
        (None, None) => {}
        _ => panic!("kind {:?} with gp {}", s.kind, s.gp.is_some()),
    }
    let bytes = s.to_bytes().expect("a decoded snapshot encodes");
    let back = ModelSnapshot::from_bytes(&bytes).expect("and decodes again");
    assert_eq!(
        back.to_bytes().expect("encodes"),
        bytes,
        "write/read is a fixed point"
    );
    assert_eq!(back.id().expect("id"), s.id().expect("id"));

    let Ok(model) = LoadedModel::new(s) else {
        panic!("a valid snapshot loads")
    };
    let spec = DetectorSpec::default_for("adwin").expect("adwin");
    let mut p = Pipeline::new(model.clone(), &spec, PipelineOptions::default())
        .expect("a pipeline on a loaded model");
    // AveStepRew reads rewards only: its declared dimensions (0 by convention) are unused.
    let (od, ad) = match model.snapshot.gp {
        Some(_) => (model.snapshot.obs_dim, model.snapshot.action_dim),
        None => (3, 1),
    };
    assert!(od <= envdrift::model::MAX_DIM && ad <= envdrift::model::MAX_DIM);
    let obs = vec![0.5; od];
    let next_obs = vec![-0.25; od];
    let action = vec![0.1; ad];
    let tr = TransitionRef {
        obs: &obs,
        action: &action,
        reward: -1.0,
        next_obs: &next_obs,
        terminated: false,
        truncated: false,
    };
    for _ in 0..3 {
        let _ = p.step(&tr);
    }
    // Prob CUSUM reads the model's reference sample; it may refuse one, never panic.
    let spec = DetectorSpec::default_for("prob-cusum").expect("prob-cusum");
    if let Ok(mut p) = Pipeline::new(model, &spec, PipelineOptions::default()) {
        let _ = p.step(&tr);
    }
});
