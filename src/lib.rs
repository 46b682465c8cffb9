//! Shoal: formation-control simulation of underactuated torpedo AUVs.
//!
//! [`sim`] is the pure numerical core; [`trajectory`] turns its frames into CSV and JSON.
//! See ARCHITECTURE.md for the map.

// Units are written in brackets in doc comments (`/// Leader pitch θ_ld [rad].`), as the house
// style asks; rustdoc would read them as links.
#![allow(rustdoc::broken_intra_doc_links)]

pub mod run;
pub mod sim;
pub mod trajectory;
