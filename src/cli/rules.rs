//! The detection-rule flags `replay` and `calibrate` share: how detections become alarms
//! (the sign filter, what it reads, resets, the holdoff). A calibration counts alarms under
//! these rules, so both commands must read them the same way.

use envdrift::monitor::{PipelineOptions, SignRule};

#[derive(Debug, Clone, clap::Args)]
pub struct RulesArgs {
    /// Raise an alarm on every detection, whatever the sign of the score.
    #[arg(long)]
    pub no_sign_filter: bool,
    /// What the sign filter reads: `current` (the paper: the current score) or `window-mean`
    /// (the mean of the last --sign-window scores). Default: envdrift's.
    #[arg(long)]
    pub sign_rule: Option<String>,
    /// Scores in the window mean.
    #[arg(long)]
    pub sign_window: Option<usize>,
    /// Whether a detection the sign filter drops resets the detector (`true`: the paper's,
    /// river's). Default: envdrift's.
    #[arg(long)]
    pub reset_on_suppressed: Option<bool>,
    /// Steps after an alarm during which further detections are held back (counted, not
    /// raised); 0 raises every one (the paper). Default: envdrift's.
    #[arg(long)]
    pub alarm_holdoff: Option<u64>,
}

impl RulesArgs {
    /// The rules: the paper's or envdrift's defaults, refined by the flags given, checked.
    pub fn options(&self, paper: bool, seed: u64) -> anyhow::Result<PipelineOptions> {
        let mut options = if paper {
            PipelineOptions::PAPER
        } else {
            PipelineOptions::DEFAULT
        };
        options.seed = seed;
        options.sign_filter &= !self.no_sign_filter;
        if let Some(r) = &self.sign_rule {
            options.sign_rule = r.parse::<SignRule>().map_err(anyhow::Error::msg)?;
        }
        if let Some(w) = self.sign_window {
            options.sign_window = w;
        }
        if let Some(r) = self.reset_on_suppressed {
            options.reset_on_suppressed = r;
        }
        if let Some(h) = self.alarm_holdoff {
            options.alarm_holdoff = h;
        }
        options.validate()?;
        Ok(options)
    }
}
