//! Owns optimisation: losses, Adam, densification, checkpoints, export, the trainer loop.

pub mod adam;
pub mod checkpoint;
pub mod densify;
pub mod init;
pub mod loss;
pub mod ply;
pub mod trainer;
