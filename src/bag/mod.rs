//! Owns rosbag2 MCAP storage: writing and streaming reading of bags, and the topic layout
//! of stitch4d scene bags. Does not own message layouts (`msgs`).
