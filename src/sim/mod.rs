//! The pure simulation core: no I/O, no async, no clocks; deterministic.
//!
//! `model` (vehicle dynamics) ← `control` (controllers) ← `disturbance` (current, acoustic link,
//! initial dispersion) ← `world` (a formation stepped in time) ← `scenario` (documents,
//! validation, presets). The service layers depend on this module,
//! never the reverse.

pub mod control;
pub mod disturbance;
pub mod model;
pub mod scenario;
pub mod sweep;
pub mod world;
