//! The checkpoint file: `daemon::engine::checkpoint::decode` never panics. As for the model file, an
//! input whose first byte is odd is taken as a payload and given a right header (format
//! version 1, length, SHA-256), so mutations reach the payload decoder past the checksum. A
//! checkpoint that decodes has valid agent and monitor names and writes out to bytes that read
//! back and write out to the same bytes. Each saved pipeline state is then offered to a
//! pipeline on the model the seeds were written for (so its id matches and the state's own
//! checks run): it is taken up or refused with a reason, and a pipeline that took it up goes on
//! scoring steps, never a panic.
#![no_main]

use std::sync::{Arc, OnceLock};

use envdrift::daemon::engine::checkpoint::{self, FORMAT_VERSION, MAGIC};
use envdrift::data::TransitionRef;
use envdrift::model::{MonitorKind, synthetic_snapshot};
use envdrift::monitor::{LoadedModel, Pipeline};
use envdrift::wire::is_name;
use libfuzzer_sys::fuzz_target;
use sha2::{Digest, Sha256};

fn with_header(body: &[u8]) -> Vec<u8> {
    let mut out = MAGIC.to_vec();
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(&Sha256::digest(body));
    out.extend_from_slice(body);
    out
}

/// The model of the seeds (`examples/fuzz_seeds.rs`): GPAction, Pendulum's dimensions.
fn model() -> &'static Arc<LoadedModel> {
    static MODEL: OnceLock<Arc<LoadedModel>> = OnceLock::new();
    MODEL.get_or_init(|| {
        let s = synthetic_snapshot(MonitorKind::GpAction, 3, 1, 3, 1).expect("synthetic model");
        LoadedModel::new(s).expect("loads")
    })
}

fuzz_target!(|data: &[u8]| {
    let file = match data {
        [mode, body @ ..] if mode & 1 == 1 => with_header(body),
        [_, rest @ ..] => rest.to_vec(),
        [] => return,
    };
    let Ok(c) = checkpoint::decode(&file) else {
        return;
    };
    for a in &c.agents {
        assert!(is_name(&a.name), "{:?}", a.name);
        for s in &a.slots {
            assert!(is_name(&s.monitor), "{:?}", s.monitor);
        }
    }
    let bytes = checkpoint::encode(&c).expect("a decoded checkpoint encodes");
    let back = checkpoint::decode(&bytes).expect("and decodes again");
    assert_eq!(
        checkpoint::encode(&back).expect("encodes"),
        bytes,
        "write/read is a fixed point"
    );

    let (obs, next_obs, action) = ([0.1, -0.2, 0.3], [0.12, -0.1, 0.2], [0.5]);
    let tr = TransitionRef {
        obs: &obs,
        action: &action,
        reward: -1.0,
        next_obs: &next_obs,
        terminated: false,
        truncated: false,
    };
    for slot in c.agents.into_iter().flat_map(|a| a.slots) {
        let Some(spec) = slot.detector_spec() else {
            continue;
        };
        let Ok(mut p) = Pipeline::new(Arc::clone(model()), &spec, slot.state.options) else {
            continue;
        };
        let steps = slot.state.steps;
        if p.restore(slot.state).is_ok() {
            assert_eq!(p.steps(), steps);
            for _ in 0..3 {
                let _ = p.step(&tr);
            }
        }
    }
});
