//! Multi-hypothesis topological SLAM on edge-ordered graphs, after Tully, Kantor, Choset and
//! Werner (IROS 2009), as fixed by the project's docs/model.md.
//!
//! The [`Tracker`] keeps a tree of hypotheses (map + state), expands every leaf per step
//! (Algorithm 1), scores children recursively and prunes them by degree, gate, edge-ordered
//! planarity and posterior. This crate has no Python in it; `topo_slam_py` binds it.

mod arena;
pub mod checkpoint;
pub mod error;
mod geometry;
mod map;
pub mod noise;
mod options;
pub mod planarity;
mod scoring;
#[cfg(test)]
mod test_rng;
pub mod tracker;
mod tree;

pub use error::{Error, Result};
pub use geometry::{Sensed, JUNCTION_DEGREE_LIMIT};
pub use map::{Rotation, Snapshot, UNEXPLORED};
pub use noise::Noise;
pub use scoring::{Gaussian, Likelihood, NewPlace, Prior};
pub use tracker::{Hypothesis, OnLimit, Options, SensedRows, StepReport, Tracker};
pub use tree::Memory;
