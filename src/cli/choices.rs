//! The closed sets of words flags take, as clap `ValueEnum`s: clap checks the word, lists the
//! choices in `--help` and in its error, and the command gets a typed value instead of a
//! String to match again.

use clap::ValueEnum;
use envdrift::detect::DriftDirection;
use envdrift::model::{LabelTransform, MonitorKind};

/// `train --monitor`: which GP monitor to fit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum GpMonitor {
    /// GPAction, the paper's method: predict the action.
    Action,
    /// GPState, the baseline: predict the state change.
    State,
}

impl From<GpMonitor> for MonitorKind {
    fn from(m: GpMonitor) -> Self {
        match m {
            GpMonitor::Action => MonitorKind::GpAction,
            GpMonitor::State => MonitorKind::GpState,
        }
    }
}

/// `replay --monitor`: a monitor that needs no model file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ModelFreeMonitor {
    /// AveStepRew: the windowed mean reward.
    AvgReward,
}

/// `--label-transform`: how recorded actions are cleaned before use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LabelTransformArg {
    /// Recognise the environments that need it from the data.
    Auto,
    /// Keep the actions raw.
    None,
    /// LunarLander's dead-zone engines (the paper's transform).
    LunarLander,
}

impl LabelTransformArg {
    /// The transform named outright; `None` for `auto`, which the command resolves.
    pub fn fixed(self) -> Option<Option<LabelTransform>> {
        match self {
            LabelTransformArg::Auto => None,
            LabelTransformArg::None => Some(None),
            LabelTransformArg::LunarLander => Some(Some(LabelTransform::LunarLander)),
        }
    }
}

/// `detect --direction`: the drift direction unset detector directions follow.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Direction {
    Up,
    Down,
}

impl From<Direction> for DriftDirection {
    fn from(d: Direction) -> Self {
        match d {
            Direction::Up => DriftDirection::Up,
            Direction::Down => DriftDirection::Down,
        }
    }
}
