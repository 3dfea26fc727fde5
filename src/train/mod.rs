//! The offline fit of the sparse GP monitors.
