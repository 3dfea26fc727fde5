//! Simulated environments (ports of gymnasium's Pendulum-v1 and MountainCarContinuous-v0, with
//! the paper's drifts as parameters) and fixed controllers, for demos, tests and load.
