//! Owns optimisation: losses, Adam, densification, checkpoints, export, the trainer loop.
