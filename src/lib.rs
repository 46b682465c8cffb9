//! Shoal: formation-control simulation of underactuated torpedo AUVs.
//!
//! [`sim`] is the pure numerical core; [`trajectory`] turns its frames into CSV and JSON.
//! See ARCHITECTURE.md for the map.

pub mod run;
pub mod sim;
pub mod trajectory;
