//! The DDS participant of a heapflow process, configured from the environment the way
//! ROS 2 tools are: `ROS_DOMAIN_ID` (ros2-client does not read it by itself), and
//! localhost-only operation via `ROS_LOCALHOST_ONLY=1` (Humble) or
//! `ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` (Jazzy).

use anyhow::{Context as _, Result, bail};
use ros2_client::Context;
use rustdds::DomainParticipantBuilder;
use std::net::{IpAddr, Ipv4Addr};

/// Where a heapflow process talks.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RosEnv {
    /// DDS domain (`ROS_DOMAIN_ID`, default 0).
    pub domain_id: u16,
    /// Only the loopback interface: discovery and data stay on this machine.
    pub localhost_only: bool,
}

impl RosEnv {
    /// Reads the environment; a malformed value is an error naming the variable.
    pub fn from_env() -> Result<RosEnv> {
        Self::from_vars(|k| std::env::var(k).ok())
    }

    /// As [`RosEnv::from_env`], from any variable lookup (for tests).
    pub fn from_vars(var: impl Fn(&str) -> Option<String>) -> Result<RosEnv> {
        let domain_id = match var("ROS_DOMAIN_ID").filter(|s| !s.trim().is_empty()) {
            None => 0,
            Some(s) => {
                let d: u16 = s
                    .trim()
                    .parse()
                    .with_context(|| format!("ROS_DOMAIN_ID={s:?} is not a domain number"))?;
                // RTPS port arithmetic (7400 + 250 d + ...) leaves 0..=232 usable.
                if d > 232 {
                    bail!("ROS_DOMAIN_ID={d} is out of range: DDS domains are 0..=232");
                }
                d
            }
        };
        let only = var("ROS_LOCALHOST_ONLY")
            .map(|s| s.trim() == "1")
            .unwrap_or(false);
        let range = match var("ROS_AUTOMATIC_DISCOVERY_RANGE")
            .as_deref()
            .map(str::trim)
        {
            None | Some("") | Some("SUBNET") | Some("SYSTEM_DEFAULT") => false,
            Some("LOCALHOST") => true,
            Some(other) => bail!(
                "ROS_AUTOMATIC_DISCOVERY_RANGE={other:?} is not supported by heapflow \
                 (use LOCALHOST, SUBNET or SYSTEM_DEFAULT)"
            ),
        };
        Ok(RosEnv {
            domain_id,
            localhost_only: only || range,
        })
    }

    /// A ros2-client context on this domain, restricted to loopback when asked.
    pub fn context(&self) -> Result<Context> {
        let mut b = DomainParticipantBuilder::new(self.domain_id);
        if self.localhost_only {
            b = b.with_only_networks([IpAddr::V4(Ipv4Addr::LOCALHOST)]);
        }
        let dp = b.build().with_context(|| {
            format!("creating the DDS participant on domain {}", self.domain_id)
        })?;
        Context::from_domain_participant(dp).context("creating the ROS 2 context")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn env(pairs: &[(&str, &str)]) -> Result<RosEnv> {
        let v: Vec<(String, String)> = pairs
            .iter()
            .map(|(a, b)| (a.to_string(), b.to_string()))
            .collect();
        RosEnv::from_vars(move |k| v.iter().find(|(a, _)| a == k).map(|(_, b)| b.clone()))
    }

    #[test]
    fn domain_and_localhost_come_from_the_ros_variables() {
        assert_eq!(
            env(&[]).unwrap(),
            RosEnv {
                domain_id: 0,
                localhost_only: false
            }
        );
        assert_eq!(env(&[("ROS_DOMAIN_ID", "42")]).unwrap().domain_id, 42);
        assert!(env(&[("ROS_LOCALHOST_ONLY", "1")]).unwrap().localhost_only);
        assert!(!env(&[("ROS_LOCALHOST_ONLY", "0")]).unwrap().localhost_only);
        assert!(
            env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")])
                .unwrap()
                .localhost_only
        );
        assert!(
            !env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")])
                .unwrap()
                .localhost_only
        );
        let e = env(&[("ROS_DOMAIN_ID", "x7")]).unwrap_err().to_string();
        assert!(e.contains("ROS_DOMAIN_ID"), "{e}");
        let e = env(&[("ROS_DOMAIN_ID", "300")]).unwrap_err().to_string();
        assert!(e.contains("0..=232"), "{e}");
        let e = env(&[("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("ROS_AUTOMATIC_DISCOVERY_RANGE"), "{e}");
    }
}
