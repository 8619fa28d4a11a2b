//! The CCVNorm model: the 3D layer table (topology), weights (names, shapes, variants), host-side
//! folding, the op graph, the memory plan and recorded frame, and the per-frame engine.

pub mod engine;
pub mod fold;
pub mod graph;
pub mod plan;
pub mod topology;
pub mod weights;

pub use engine::{tune_from_env, Dump, Engine, Frame, OpProfile, Output, Storage, Ticket, TuneRow};
pub use plan::StepProfile;
pub use weights::{ModelSpec, Variant};
