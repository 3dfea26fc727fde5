//! The daemon: `run(config, shutdown)` around the core pipeline.
