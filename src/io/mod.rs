//! What crosses the process boundary: the ROS 2 messages ([`msgs`]), their CDR encoding
//! ([`cdr`]), rosbag2 MCAP bags ([`bag`]), the topic names and QoS ([`topics`]) and the
//! settled-pile cache on disk ([`pile_cache`]).

pub mod bag;
pub mod cdr;
pub mod msgs;
pub mod pile_cache;
pub mod topics;
