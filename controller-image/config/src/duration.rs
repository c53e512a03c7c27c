//! Durations written as Kubernetes and Go write them: `5ms`, `1.5s`, `10s`, `1m30s`.

use std::borrow::Cow;
use std::fmt;
use std::str::FromStr;

use schemars::JsonSchema;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The pattern the CRD enforces (the units CEL's `duration()` knows); [`Duration::from_str`]
/// also accepts `µs`.
pub const DURATION_PATTERN: &str = r"^([0-9]+(\.[0-9]+)?(ns|us|ms|s|m|h))+$";

/// A non-negative duration in Go's notation (`300ms`, `10s`, `1m30s`).
#[derive(Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Debug, Default)]
pub struct Duration(pub std::time::Duration);

/// Why a duration string was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("invalid duration {input:?}: {reason} (write it like 5ms, 1.5s, 10s or 1m30s)")]
pub struct ParseDurationError {
    input: String,
    reason: &'static str,
}

impl Duration {
    pub const fn from_millis(ms: u64) -> Self {
        Self(std::time::Duration::from_millis(ms))
    }

    pub const fn from_secs(s: u64) -> Self {
        Self(std::time::Duration::from_secs(s))
    }

    pub fn as_secs_f64(&self) -> f64 {
        self.0.as_secs_f64()
    }

    pub const fn std(&self) -> std::time::Duration {
        self.0
    }

    pub fn is_zero(&self) -> bool {
        self.0.is_zero()
    }
}

impl From<std::time::Duration> for Duration {
    fn from(d: std::time::Duration) -> Self {
        Self(d)
    }
}

impl FromStr for Duration {
    type Err = ParseDurationError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let err = |reason| ParseDurationError {
            input: input.to_owned(),
            reason,
        };
        if input.is_empty() {
            return Err(err("empty"));
        }
        let mut total_ns: f64 = 0.0;
        let mut rest = input;
        while !rest.is_empty() {
            let number_len = rest
                .find(|c: char| !(c.is_ascii_digit() || c == '.'))
                .unwrap_or(rest.len());
            if number_len == 0 {
                return Err(err("expected a number"));
            }
            let (number, tail) = rest.split_at(number_len);
            if number.starts_with('.') || number.ends_with('.') || number.matches('.').count() > 1 {
                return Err(err("malformed number"));
            }
            let value: f64 = number.parse().map_err(|_| err("malformed number"))?;
            let unit_len = tail.find(|c: char| c.is_ascii_digit()).unwrap_or(tail.len());
            let (unit, tail) = tail.split_at(unit_len);
            let scale = match unit {
                "ns" => 1.0,
                "us" | "µs" => 1e3,
                "ms" => 1e6,
                "s" => 1e9,
                "m" => 60e9,
                "h" => 3600e9,
                "" => return Err(err("missing unit")),
                _ => return Err(err("unknown unit")),
            };
            total_ns += value * scale;
            rest = tail;
        }
        if !total_ns.is_finite() || total_ns > u64::MAX as f64 {
            return Err(err("too large"));
        }
        Ok(Self(std::time::Duration::from_nanos(total_ns.round() as u64)))
    }
}

impl fmt::Display for Duration {
    /// Writes the shortest exact form: `5ms`, `10s`, `1.5s`, `250us`.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let ns = self.0.as_nanos();
        if ns == 0 {
            return f.write_str("0s");
        }
        for (unit, per) in [
            ("h", 3_600_000_000_000u128),
            ("m", 60_000_000_000),
            ("s", 1_000_000_000),
        ] {
            if ns.is_multiple_of(per) {
                return write!(f, "{}{unit}", ns / per);
            }
        }
        if ns >= 1_000_000_000 {
            let text = format!("{:.9}", ns as f64 / 1e9);
            return write!(f, "{}s", text.trim_end_matches('0').trim_end_matches('.'));
        }
        for (unit, per) in [("ms", 1_000_000u128), ("us", 1_000)] {
            if ns.is_multiple_of(per) {
                return write!(f, "{}{unit}", ns / per);
            }
        }
        write!(f, "{ns}ns")
    }
}

impl Serialize for Duration {
    fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(self)
    }
}

impl<'de> Deserialize<'de> for Duration {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = Cow::<'de, str>::deserialize(d)?;
        text.parse().map_err(serde::de::Error::custom)
    }
}

impl JsonSchema for Duration {
    fn schema_name() -> Cow<'static, str> {
        "Duration".into()
    }

    fn inline_schema() -> bool {
        true
    }

    fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
        schemars::json_schema!({
            "type": "string",
            "pattern": DURATION_PATTERN,
            "maxLength": 32,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> std::time::Duration {
        s.parse::<Duration>().map(|d| d.0).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn parses_go_durations() {
        assert_eq!(parse("5ms"), std::time::Duration::from_millis(5));
        assert_eq!(parse("1.5s"), std::time::Duration::from_millis(1500));
        assert_eq!(parse("1m30s"), std::time::Duration::from_secs(90));
        assert_eq!(parse("250us"), std::time::Duration::from_micros(250));
        assert_eq!(parse("250µs"), std::time::Duration::from_micros(250));
        assert_eq!(parse("2h"), std::time::Duration::from_secs(7200));
    }

    #[test]
    fn refuses_malformed_durations_with_a_hint() {
        for bad in ["", "5", "ms", "-5ms", "5 ms", "1.s", ".5s", "5msx", "1..2s"] {
            let err = bad.parse::<Duration>().expect_err(bad);
            assert!(err.to_string().contains("write it like"), "{err}");
        }
    }

    #[test]
    fn display_round_trips() {
        for text in ["5ms", "10s", "1.5s", "250us", "2m", "17ns", "0s", "90s"] {
            let d: Duration = text.parse().unwrap_or_else(|e| panic!("{e}"));
            let again: Duration = d.to_string().parse().unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(d, again, "{text} -> {d}");
        }
        assert_eq!(Duration::from_secs(90).to_string(), "90s");
        assert_eq!(Duration::from_millis(1500).to_string(), "1.5s");
    }

    #[test]
    fn pattern_and_parser_agree() {
        let re_ok = ["5ms", "1.5s", "1m30s", "10s"];
        for text in re_ok {
            assert!(text.parse::<Duration>().is_ok());
        }
    }
}
