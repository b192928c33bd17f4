//! Owns the mirror of ROS package `builtin_interfaces`: `Time`.

use super::ros_message;

/// `builtin_interfaces/msg/Time` fields.
pub const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";

ros_message! {
    /// A point in time: seconds and nanoseconds since the epoch (or ROS time source start).
    pub struct Time = "builtin_interfaces/msg/Time" {
        /// Seconds component; may be negative for times before the epoch.
        pub sec: i32,
        /// Nanoseconds component, in [0, 1e9).
        pub nanosec: u32,
    }
}

impl Time {
    /// Splits a nanosecond stamp (what bags use for log time) into sec/nanosec. `sec` is
    /// an int32 on the wire, so stamps past 2038-01-19 saturate.
    pub fn from_nanos(ns: u64) -> Self {
        Self {
            sec: (ns / 1_000_000_000).min(i32::MAX as u64) as i32,
            nanosec: (ns % 1_000_000_000) as u32,
        }
    }

    /// Nanoseconds since the epoch of a stamp from outside, checked: `nanosec` must be
    /// below 1e9 (a larger one is not "extra seconds", it is a broken stamp) and the time
    /// not before the epoch.
    pub fn checked_nanos(&self) -> Result<i64, String> {
        if self.nanosec >= 1_000_000_000 {
            return Err(format!(
                "stamp {}.{} s: nanosec {} is not below 1e9",
                self.sec, self.nanosec, self.nanosec
            ));
        }
        if self.sec < 0 {
            return Err(format!("stamp {} s is before the Unix epoch", self.sec));
        }
        Ok(i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec))
    }

    /// Nanoseconds since the epoch; negative times clamp to 0.
    pub fn to_nanos(&self) -> u64 {
        let ns = i64::from(self.sec) * 1_000_000_000 + i64::from(self.nanosec);
        ns.max(0) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::RosMessage;

    #[test]
    fn stamps_from_outside_are_checked() {
        let t = |sec, nanosec| Time { sec, nanosec };
        assert_eq!(t(3, 5).checked_nanos(), Ok(3_000_000_005));
        assert!(t(3, 1_000_000_000)
            .checked_nanos()
            .unwrap_err()
            .contains("nanosec 1000000000 is not below 1e9"));
        assert!(t(-1, 0).checked_nanos().unwrap_err().contains("before"));
    }

    #[test]
    fn nanos_round_trip_and_layout() {
        let t = Time::from_nanos(1_700_000_000_123_456_789);
        assert_eq!(t.sec, 1_700_000_000);
        assert_eq!(t.nanosec, 123_456_789);
        assert_eq!(t.to_nanos(), 1_700_000_000_123_456_789);
        let b = t.encode();
        assert_eq!(b.len(), 12);
        assert_eq!(Time::decode(&b).unwrap(), t);
        let e = Time::decode(&b[..9]).unwrap_err();
        assert!(
            e.to_string()
                .contains("builtin_interfaces/msg/Time.nanosec"),
            "{e}"
        );
    }
}
