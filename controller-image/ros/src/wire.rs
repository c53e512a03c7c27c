//! ROS1 serialisation: little-endian scalars, length-prefixed strings and arrays.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

/// A message that did not decode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// The message ended before a field.
    #[error("message truncated at byte {0}")]
    Truncated(usize),
    /// Bytes were left over after the last field.
    #[error("{0} bytes left after the last field")]
    Trailing(usize),
    /// A string was not UTF-8.
    #[error("string field is not UTF-8")]
    Utf8,
    /// An array length larger than the rest of the message could hold.
    #[error("array length {0} exceeds the message")]
    ArrayTooLong(u32),
}

/// A ROS `time`: seconds and nanoseconds since the Unix epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Hash)]
pub struct Time {
    /// Seconds.
    pub sec: u32,
    /// Nanoseconds, below 1e9.
    pub nsec: u32,
}

impl Time {
    /// The wall clock now.
    pub fn now() -> Self {
        Self::from_system(SystemTime::now())
    }

    /// Converts a system time (times before the epoch become zero).
    pub fn from_system(t: SystemTime) -> Self {
        let d = t.duration_since(UNIX_EPOCH).unwrap_or(Duration::ZERO);
        Self {
            sec: d.as_secs() as u32,
            nsec: d.subsec_nanos(),
        }
    }

    /// Seconds since the epoch as a float.
    pub fn as_secs_f64(self) -> f64 {
        f64::from(self.sec) + f64::from(self.nsec) * 1e-9
    }

    /// Nanoseconds since the epoch.
    pub fn as_nanos(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nsec)
    }

    /// `self - earlier` in seconds, exact to the nanosecond before the conversion.
    pub fn seconds_since(self, earlier: Time) -> f64 {
        (self.as_nanos() - earlier.as_nanos()) as f64 * 1e-9
    }

    /// Whether the stamp is unset (zero).
    pub fn is_zero(self) -> bool {
        self.sec == 0 && self.nsec == 0
    }
}

/// A ROS `duration`: seconds and nanoseconds, either may be negative.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Default, Hash)]
pub struct RosDuration {
    /// Seconds.
    pub sec: i32,
    /// Nanoseconds.
    pub nsec: i32,
}

impl RosDuration {
    /// The duration in nanoseconds.
    pub fn as_nanos(self) -> i64 {
        i64::from(self.sec) * 1_000_000_000 + i64::from(self.nsec)
    }

    /// The duration of `ns` nanoseconds, `nsec` in `[0, 1e9)` as roscpp normalises it.
    pub fn from_nanos(ns: i64) -> Self {
        Self {
            sec: ns.div_euclid(1_000_000_000) as i32,
            nsec: ns.rem_euclid(1_000_000_000) as i32,
        }
    }
}

/// Builds a serialised message.
#[derive(Debug, Default)]
pub struct Writer {
    /// The bytes written so far.
    pub buf: Vec<u8>,
}

macro_rules! scalars {
    ($($name:ident: $ty:ty),*) => {
        impl Writer {
            $(
                #[doc = concat!("Writes a `", stringify!($ty), "`, little-endian.")]
                pub fn $name(&mut self, v: $ty) {
                    self.buf.extend_from_slice(&v.to_le_bytes());
                }
            )*
        }
        impl Reader<'_> {
            $(
                #[doc = concat!("Reads a `", stringify!($ty), "`, little-endian.")]
                pub fn $name(&mut self) -> Result<$ty, DecodeError> {
                    Ok(<$ty>::from_le_bytes(self.array()?))
                }
            )*
        }
    };
}

scalars!(u8: u8, i8: i8, u16: u16, i16: i16, u32: u32, i32: i32, u64: u64, i64: i64, f32: f32, f64: f64);

impl Writer {
    /// Writes a `bool` as one byte, 0 or 1.
    pub fn bool(&mut self, v: bool) {
        self.buf.push(u8::from(v));
    }
    pub fn f64s(&mut self, v: &[f64]) {
        v.iter().for_each(|x| self.f64(*x));
    }
    pub fn string(&mut self, v: &str) {
        self.len(v.len());
        self.buf.extend_from_slice(v.as_bytes());
    }
    /// Writes a `uint8[]`: its length, then the bytes.
    pub fn bytes(&mut self, v: &[u8]) {
        self.len(v.len());
        self.buf.extend_from_slice(v);
    }
    pub fn time(&mut self, t: Time) {
        self.u32(t.sec);
        self.u32(t.nsec);
    }
    pub fn duration(&mut self, d: RosDuration) {
        self.i32(d.sec);
        self.i32(d.nsec);
    }
    /// Writes an array length.
    pub fn len(&mut self, n: usize) {
        self.u32(n as u32);
    }
}

/// Reads a serialised message; every read checks the length.
#[derive(Debug)]
pub struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    pub fn new(buf: &'a [u8]) -> Self {
        Self { buf, pos: 0 }
    }

    fn take(&mut self, n: usize) -> Result<&'a [u8], DecodeError> {
        let end = self
            .pos
            .checked_add(n)
            .filter(|e| *e <= self.buf.len())
            .ok_or(DecodeError::Truncated(self.pos))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }

    fn array<const N: usize>(&mut self) -> Result<[u8; N], DecodeError> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N)?);
        Ok(a)
    }

    pub fn f64s<const N: usize>(&mut self) -> Result<[f64; N], DecodeError> {
        let mut a = [0.0; N];
        for v in &mut a {
            *v = self.f64()?;
        }
        Ok(a)
    }
    pub fn string(&mut self) -> Result<String, DecodeError> {
        let n = self.u32()? as usize;
        let bytes = self.take(n)?;
        std::str::from_utf8(bytes)
            .map(str::to_owned)
            .map_err(|_| DecodeError::Utf8)
    }
    /// Reads a `bool`; any byte but 0 is true, as roscpp reads it.
    pub fn bool(&mut self) -> Result<bool, DecodeError> {
        Ok(self.u8()? != 0)
    }
    /// Reads a `uint8[]`.
    pub fn bytes(&mut self) -> Result<Vec<u8>, DecodeError> {
        let n = self.len(1)?;
        Ok(self.take(n)?.to_vec())
    }
    pub fn time(&mut self) -> Result<Time, DecodeError> {
        Ok(Time {
            sec: self.u32()?,
            nsec: self.u32()?,
        })
    }
    pub fn duration(&mut self) -> Result<RosDuration, DecodeError> {
        Ok(RosDuration {
            sec: self.i32()?,
            nsec: self.i32()?,
        })
    }
    /// Reads an array length, refusing one that the rest of the message cannot hold
    /// with at least `min_item_bytes` per item (so a corrupt length cannot allocate much).
    pub fn len(&mut self, min_item_bytes: usize) -> Result<usize, DecodeError> {
        let n = self.u32()?;
        let left = self.buf.len() - self.pos;
        if (n as usize).saturating_mul(min_item_bytes.max(1)) > left {
            return Err(DecodeError::ArrayTooLong(n));
        }
        Ok(n as usize)
    }
    /// Succeeds if every byte was read.
    pub fn finish(&self) -> Result<(), DecodeError> {
        match self.buf.len() - self.pos {
            0 => Ok(()),
            n => Err(DecodeError::Trailing(n)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_truncation() {
        let mut w = Writer::default();
        w.u32(7);
        w.string("ab");
        w.f64(1.5);
        w.time(Time { sec: 3, nsec: 4 });
        let mut r = Reader::new(&w.buf);
        assert_eq!(r.u32(), Ok(7));
        assert_eq!(r.string().as_deref(), Ok("ab"));
        assert_eq!(r.f64(), Ok(1.5));
        assert_eq!(r.time(), Ok(Time { sec: 3, nsec: 4 }));
        assert_eq!(r.finish(), Ok(()));
        let mut short = Reader::new(&w.buf[..5]);
        assert_eq!(short.u32(), Ok(7));
        assert!(matches!(short.string(), Err(DecodeError::Truncated(_))));
    }

    #[test]
    fn huge_array_length_is_refused() {
        let mut w = Writer::default();
        w.u32(u32::MAX);
        assert_eq!(Reader::new(&w.buf).len(8), Err(DecodeError::ArrayTooLong(u32::MAX)));
    }

    #[test]
    fn time_difference_is_exact() {
        let a = Time {
            sec: 10,
            nsec: 999_999_999,
        };
        let b = Time { sec: 11, nsec: 1 };
        assert!((b.seconds_since(a) - 2e-9).abs() < 1e-15);
    }
}
