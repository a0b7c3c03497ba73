//! What crosses the process boundary: the ROS 2 messages ([`msgs`]), their CDR encoding
//! ([`cdr`]), rosbag2 MCAP bags ([`bag`]), the topic names and QoS ([`topics`]), the
//! settled-pile cache on disk ([`pile_cache`]), the checkpoint files of a run
//! ([`checkpoint`]), the types' RIHS01 hashes ([`type_hash`]) and the one way every
//! output file is written ([`atomic`]).

pub mod atomic;
pub mod bag;
pub mod cdr;
pub mod checkpoint;
pub mod msgs;
pub mod pile_cache;
pub mod topics;
pub mod type_hash;
