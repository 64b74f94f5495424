//! Checkpoints: a whole tracker as bytes, so that loading and stepping on gives exactly
//! what never stopping would have. The format is documented in `docs/checkpoint-format.md`.
//!
//! - `frame`: the envelope (magic, version, length, checksum) around the payload;
//! - `codec`: the payload's little-endian values;
//! - `state`: the tracker's options, dimensions, leaves, dormant branches and history;
//! - `nodes`: the hypothesis tree's nodes;
//! - `validate`: what a payload that parsed must also satisfy to be a tracker.

mod codec;
mod frame;
mod nodes;
mod state;
mod validate;

pub use frame::{seal, seal_as, MAGIC, PLAIN_VERSION, VERSION};
