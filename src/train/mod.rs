//! Owns optimisation: losses, Adam, densification, checkpoints, export, the trainer loop.

pub mod adam;
pub mod checkpoint;
pub mod loss;
pub mod ply;
