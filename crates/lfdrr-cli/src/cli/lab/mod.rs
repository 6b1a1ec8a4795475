//! The lab commands: `bench` (speed against error), `profile` (where the time goes) and
//! `experiment` (view dependence, registration), which write reports rather than DRRs.

pub mod bench;
pub mod experiment;
pub mod experiment_registration;
pub mod profile;
