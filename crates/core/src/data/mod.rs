//! Transitions and the one file format for training data, replays and recordings.

mod jsonl;
mod transition;

pub use jsonl::{DataError, TransitionReader, TransitionWriter, read_transitions};
pub use transition::{Transition, TransitionRef};
