//! Owns the wire types: the CDR (XCDR1 little-endian) codec and Rust mirrors of the
//! standard ROS 2 messages used and of the project types in `msgs/`.
