//! What crosses the process boundary: the ROS 2 messages ([`msgs`]), their CDR encoding
//! ([`cdr`]), rosbag2 MCAP bags ([`bag`]), the topic names and QoS ([`topics`]), the
//! settled-pile cache on disk ([`pile_cache`]) and the checkpoint files of a run
//! ([`checkpoint`]).

pub mod bag;
pub mod cdr;
pub mod checkpoint;
pub mod msgs;
pub mod pile_cache;
pub mod topics;
