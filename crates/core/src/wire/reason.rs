//! Why a message, or a step in it, was not used.

/// A stable rejection reason: the `reason` label of `envdrift_rejected_messages_total`, the
/// word in the daemon's rate-limited log, and what `replay` counts by. The strings are part of
/// the operations contract (docs/operations.md), so a variant's [`Reason::as_str`] never
/// changes; [`Reason::ALL`] lets metrics create every series at zero.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Reason {
    MalformedJson,
    MalformedBinary,
    NonFinite,
    NonFiniteScore,
    WrongDimension,
    DuplicateT,
    OutOfOrderT,
    Gap,
    MissingAction,
    OrphanAction,
    InvalidAgent,
    UnknownKey,
    TooLarge,
    UnknownAgentLimit,
    NoMonitor,
    Detector,
}

impl Reason {
    /// Every reason, in the order metrics list them.
    pub const ALL: [Reason; 16] = [
        Reason::MalformedJson,
        Reason::MalformedBinary,
        Reason::NonFinite,
        Reason::NonFiniteScore,
        Reason::WrongDimension,
        Reason::DuplicateT,
        Reason::OutOfOrderT,
        Reason::Gap,
        Reason::MissingAction,
        Reason::OrphanAction,
        Reason::InvalidAgent,
        Reason::UnknownKey,
        Reason::TooLarge,
        Reason::UnknownAgentLimit,
        Reason::NoMonitor,
        Reason::Detector,
    ];

    /// The label value (snake case), unchanged since the reasons were strings.
    pub const fn as_str(self) -> &'static str {
        match self {
            Reason::MalformedJson => "malformed_json",
            Reason::MalformedBinary => "malformed_binary",
            Reason::NonFinite => "non_finite",
            Reason::NonFiniteScore => "non_finite_score",
            Reason::WrongDimension => "wrong_dimension",
            Reason::DuplicateT => "duplicate_t",
            Reason::OutOfOrderT => "out_of_order_t",
            Reason::Gap => "gap",
            Reason::MissingAction => "missing_action",
            Reason::OrphanAction => "orphan_action",
            Reason::InvalidAgent => "invalid_agent",
            Reason::UnknownKey => "unknown_key",
            Reason::TooLarge => "too_large",
            Reason::UnknownAgentLimit => "unknown_agent_limit",
            Reason::NoMonitor => "no_monitor",
            Reason::Detector => "detector",
        }
    }
}

impl std::fmt::Display for Reason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

#[cfg(test)]
mod tests {
    use super::Reason;

    #[test]
    fn the_strings_are_the_contract() {
        let all: Vec<&str> = Reason::ALL.iter().map(|r| r.as_str()).collect();
        assert_eq!(
            all,
            [
                "malformed_json",
                "malformed_binary",
                "non_finite",
                "non_finite_score",
                "wrong_dimension",
                "duplicate_t",
                "out_of_order_t",
                "gap",
                "missing_action",
                "orphan_action",
                "invalid_agent",
                "unknown_key",
                "too_large",
                "unknown_agent_limit",
                "no_monitor",
                "detector",
            ]
        );
        assert_eq!(Reason::Gap.to_string(), "gap");
    }
}
