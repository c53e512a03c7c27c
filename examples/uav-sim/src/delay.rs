//! Network delay injection: a delay distribution per direction and an in-order link.
//!
//! A spec is written as one of
//!
//! | spec | delay of each message |
//! |---|---|
//! | `none` | 0 |
//! | `fixed:20ms` (or just `20ms`) | always 20 ms |
//! | `uniform:5ms..30ms` | uniform between the two |
//! | `paper` | the paper's Wi-Fi as delivered ([`paper`]): uplink mean 8.9 ms max 170 ms, downlink mean 16.1 ms max 260 ms |
//! | `heavy:MEDIAN,SIGMA,P_TAIL,TAIL_SCALE,TAIL_SHAPE,MAX` | lognormal body, Pareto tail, capped ([`mpc::sim::DelayModel::HeavyTail`]) |
//!
//! Durations take `s`, `ms` or `us`. Links deliver in order, as TCP does: a late message
//! holds back the ones behind it. A link's delay can start later ([`Link::delayed_from`]):
//! messages sent before that time go through without one.

use std::collections::VecDeque;
use std::fmt;
use std::str::FromStr;

use mpc::sim::{DelayModel, Rng};

/// Which way a message goes; `paper` means a different distribution for each.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// UAV to edge (odometry), d1.
    Uplink,
    /// Edge to UAV (commands), d3.
    Downlink,
}

/// A delay distribution.
#[derive(Debug, Clone, PartialEq)]
pub enum DelaySpec {
    None,
    Fixed(f64),
    Uniform(f64, f64),
    /// The paper's measured Wi-Fi for the link's direction.
    Paper,
    Model(DelayModel),
}

impl DelaySpec {
    /// The sampler of this spec for one direction.
    pub fn model(&self, dir: Direction) -> Delay {
        match *self {
            DelaySpec::None => Delay::Model(DelayModel::None),
            DelaySpec::Fixed(d) => Delay::Model(DelayModel::Constant(d)),
            DelaySpec::Uniform(a, b) => Delay::Uniform(a, b),
            DelaySpec::Paper => Delay::Model(paper(dir)),
            DelaySpec::Model(ref m) => Delay::Model(m.clone()),
        }
    }

    pub fn is_none(&self) -> bool {
        matches!(self, DelaySpec::None | DelaySpec::Fixed(0.0))
    }
}

/// The paper's Wi-Fi for one direction, as delivered: calibrated so that the delays
/// messages see through an in-order [`Link`] at 100 Hz have the paper's averages and
/// maxima (uplink 8.9 ms, max 170 ms; downlink 16.1 ms, max 260 ms). A long delay holds
/// back the messages behind it (as TCP does), which adds to the mean, so the tail is rarer
/// than in [`DelayModel::paper_uplink`], whose per-message samples have those means.
pub fn paper(dir: Direction) -> DelayModel {
    match dir {
        Direction::Uplink => DelayModel::HeavyTail {
            body_median: 0.0070,
            body_sigma: 0.40,
            tail_probability: 0.003,
            tail_scale: 0.030,
            tail_shape: 1.0,
            max: 0.170,
        },
        Direction::Downlink => DelayModel::HeavyTail {
            body_median: 0.0130,
            body_sigma: 0.40,
            tail_probability: 0.0015,
            tail_scale: 0.050,
            tail_shape: 1.0,
            max: 0.260,
        },
    }
}

/// A sampler of one link's delays.
#[derive(Debug, Clone, PartialEq)]
pub enum Delay {
    Uniform(f64, f64),
    Model(DelayModel),
}

impl Delay {
    /// One delay, s.
    pub fn sample(&self, rng: &mut Rng) -> f64 {
        match self {
            Delay::Uniform(a, b) => a + (b - a) * rng.uniform(),
            Delay::Model(m) => m.sample(rng),
        }
    }
}

/// Parses `20ms`, `0.02s`, `500us` or a bare number of seconds.
pub fn parse_duration(s: &str) -> Result<f64, String> {
    let s = s.trim();
    let (num, scale) = if let Some(n) = s.strip_suffix("ms") {
        (n, 1e-3)
    } else if let Some(n) = s.strip_suffix("us") {
        (n, 1e-6)
    } else if let Some(n) = s.strip_suffix('s') {
        (n, 1.0)
    } else {
        (s, 1.0)
    };
    let v: f64 = num
        .trim()
        .parse()
        .map_err(|_| format!("not a duration: {s:?} (write 20ms, 0.02s or 500us)"))?;
    if !(v.is_finite() && v >= 0.0) {
        return Err(format!("a delay must be a non-negative duration, got {s:?}"));
    }
    Ok(v * scale)
}

impl FromStr for DelaySpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        let s = s.trim();
        let (kind, rest) = s.split_once(':').unwrap_or((s, ""));
        match kind {
            "none" | "" => Ok(DelaySpec::None),
            "paper" => Ok(DelaySpec::Paper),
            "fixed" => Ok(DelaySpec::Fixed(parse_duration(rest)?)),
            "uniform" => {
                let (a, b) = rest
                    .split_once("..")
                    .ok_or_else(|| format!("uniform needs MIN..MAX, got {rest:?}"))?;
                let (a, b) = (parse_duration(a)?, parse_duration(b)?);
                if a > b {
                    return Err(format!("uniform: {a} s is above {b} s"));
                }
                Ok(DelaySpec::Uniform(a, b))
            }
            "heavy" => {
                let v: Vec<&str> = rest.split(',').collect();
                if v.len() != 6 {
                    return Err("heavy needs MEDIAN,SIGMA,P_TAIL,TAIL_SCALE,TAIL_SHAPE,MAX".into());
                }
                let num = |x: &str| x.trim().parse::<f64>().map_err(|_| format!("not a number: {x:?}"));
                Ok(DelaySpec::Model(DelayModel::HeavyTail {
                    body_median: parse_duration(v[0])?,
                    body_sigma: num(v[1])?,
                    tail_probability: num(v[2])?,
                    tail_scale: parse_duration(v[3])?,
                    tail_shape: num(v[4])?,
                    max: parse_duration(v[5])?,
                }))
            }
            _ => Ok(DelaySpec::Fixed(parse_duration(s).map_err(|_| {
                format!("unknown delay {s:?}: use none, fixed:20ms, uniform:5ms..30ms, paper or heavy:...")
            })?)),
        }
    }
}

impl fmt::Display for DelaySpec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DelaySpec::None => write!(f, "none"),
            DelaySpec::Fixed(d) => write!(f, "fixed:{}ms", d * 1e3),
            DelaySpec::Uniform(a, b) => write!(f, "uniform:{}ms..{}ms", a * 1e3, b * 1e3),
            DelaySpec::Paper => write!(f, "paper"),
            DelaySpec::Model(m) => write!(f, "{m:?}"),
        }
    }
}

/// An in-order link: each message is released at its send time plus a sampled delay,
/// but never before the message ahead of it.
#[derive(Debug)]
pub struct Link<T> {
    delay: Delay,
    rng: Rng,
    queue: VecDeque<(f64, f64, T)>,
    last_release: f64,
    /// Messages sent before this time get no delay.
    delay_from: f64,
}

impl<T> Link<T> {
    pub fn new(delay: Delay, seed: u64) -> Self {
        Self {
            delay,
            rng: Rng::new(seed),
            queue: VecDeque::new(),
            last_release: f64::NEG_INFINITY,
            delay_from: f64::NEG_INFINITY,
        }
    }

    /// The delay applies only to messages sent at or after `t` (on the clock of
    /// [`Link::send`]); before it, none. The delays after `t` are the ones the link would
    /// have had from the start.
    pub fn delayed_from(mut self, t: f64) -> Self {
        self.delay_from = t;
        self
    }

    /// Sends `msg` at time `now` (s, any monotonic clock); returns when it will be released.
    pub fn send(&mut self, now: f64, msg: T) -> f64 {
        let delay = if now >= self.delay_from {
            self.delay.sample(&mut self.rng)
        } else {
            0.0
        };
        let release = (now + delay).max(self.last_release);
        self.last_release = release;
        self.queue.push_back((now, release, msg));
        release
    }

    /// The next message due at `now`: `(sent, released, msg)`.
    pub fn due(&mut self, now: f64) -> Option<(f64, f64, T)> {
        if self.queue.front().is_some_and(|m| m.1 <= now) {
            self.queue.pop_front()
        } else {
            None
        }
    }

    /// Release time of the next message.
    pub fn next_release(&self) -> Option<f64> {
        self.queue.front().map(|m| m.1)
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn samples(spec: &str, dir: Direction, n: usize) -> Vec<f64> {
        let d = spec.parse::<DelaySpec>().unwrap_or_else(|e| panic!("{e}")).model(dir);
        let mut rng = Rng::new(42);
        (0..n).map(|_| d.sample(&mut rng)).collect()
    }

    fn mean(v: &[f64]) -> f64 {
        v.iter().sum::<f64>() / v.len() as f64
    }

    #[test]
    fn specs_parse_and_refuse_nonsense() {
        assert_eq!("none".parse(), Ok(DelaySpec::None));
        assert_eq!("20ms".parse(), Ok(DelaySpec::Fixed(0.02)));
        assert_eq!("fixed:0.5s".parse(), Ok(DelaySpec::Fixed(0.5)));
        assert_eq!("uniform:5ms..30ms".parse(), Ok(DelaySpec::Uniform(0.005, 0.03)));
        assert_eq!("paper".parse(), Ok(DelaySpec::Paper));
        assert!("heavy:6ms,0.4,0.02,30ms,1.2,170ms".parse::<DelaySpec>().is_ok());
        for bad in [
            "uniform:30ms..5ms",
            "fixed:-1ms",
            "sometimes",
            "uniform:5ms",
            "heavy:1,2",
        ] {
            assert!(bad.parse::<DelaySpec>().is_err(), "{bad} accepted");
        }
    }

    #[test]
    fn fixed_and_uniform_have_their_distribution() {
        assert!(
            samples("fixed:20ms", Direction::Uplink, 1000)
                .iter()
                .all(|d| *d == 0.02)
        );
        let u = samples("uniform:10ms..30ms", Direction::Downlink, 100_000);
        assert!(u.iter().all(|d| (0.01..0.03).contains(d)));
        assert!((mean(&u) - 0.02).abs() < 2e-4, "mean {}", mean(&u));
        // each tenth of the range holds a tenth of the samples (chi-square, 9 dof, p = 0.001: 27.9)
        let mut bins = [0usize; 10];
        u.iter().for_each(|d| bins[(((d - 0.01) / 0.002) as usize).min(9)] += 1);
        let e = u.len() as f64 / 10.0;
        let chi2: f64 = bins.iter().map(|&b| (b as f64 - e).powi(2) / e).sum();
        assert!(chi2 < 27.9, "chi2 {chi2}, bins {bins:?}");
    }

    #[test]
    fn paper_delays_have_the_papers_means_and_maxima_as_delivered() {
        for (dir, avg, max) in [(Direction::Uplink, 0.0089, 0.170), (Direction::Downlink, 0.0161, 0.260)] {
            // 100 Hz through an in-order link, 200 000 messages (over half an hour of flight)
            let mut link = Link::new(DelaySpec::Paper.model(dir), 11);
            let mut delivered = Vec::with_capacity(200_000);
            for k in 0..200_000 {
                let now = k as f64 * 0.01;
                link.send(now, ());
                while let Some((sent, at, ())) = link.due(now + 0.3) {
                    delivered.push(at - sent);
                }
            }
            let top = delivered.iter().copied().fold(0.0, f64::max);
            assert!(
                (mean(&delivered) - avg).abs() < 0.1 * avg,
                "{dir:?}: mean {} vs {avg}",
                mean(&delivered)
            );
            assert!(top <= max + 1e-12 && top > 0.9 * max, "{dir:?}: max {top} vs {max}");
            // heavy-tailed: some messages take over five times the mean, a few over ten
            let over = |f: f64| delivered.iter().filter(|d| **d > f * avg).count();
            assert!(
                over(5.0) > 500 && over(10.0) > 100,
                "{dir:?}: no tail ({} over 5x, {} over 10x)",
                over(5.0),
                over(10.0)
            );
            // and the body is near the median of the paper's Wi-Fi, not at zero
            let mut sorted = delivered.clone();
            sorted.sort_by(f64::total_cmp);
            let p50 = sorted[sorted.len() / 2];
            assert!(p50 > 0.5 * avg && p50 < avg, "{dir:?}: median {p50}");
        }
    }

    #[test]
    fn link_delivers_in_order_after_the_delay() {
        let mut link = Link::new(DelaySpec::Uniform(0.0, 0.1).model(Direction::Uplink), 3);
        let mut released = Vec::new();
        for k in 0..1000 {
            let now = k as f64 * 0.01;
            link.send(now, k);
            while let Some((sent, at, m)) = link.due(now) {
                assert!(at >= sent && at <= now);
                released.push(m);
            }
        }
        assert!(released.windows(2).all(|w| w[0] + 1 == w[1]), "out of order or lost");
        let mut none = Link::new(DelaySpec::None.model(Direction::Downlink), 3);
        none.send(1.0, ());
        assert!(none.due(1.0).is_some() && none.is_empty());
    }

    #[test]
    fn a_delay_that_starts_later_leaves_the_messages_before_it_alone() {
        let spec = DelaySpec::Uniform(0.02, 0.05);
        let mut later = Link::new(spec.model(Direction::Downlink), 5).delayed_from(2.995);
        let mut always = Link::new(spec.model(Direction::Downlink), 5);
        let mut held = Vec::new();
        for k in 0..600 {
            let now = k as f64 * 0.01;
            let release = later.send(now, k);
            held.push((now, release - now, always.send(now, k) - now));
        }
        for &(now, d, _) in held.iter().filter(|h| h.0 < 2.995) {
            assert_eq!(d, 0.0, "delayed at {now} s");
        }
        let after: Vec<_> = held.iter().filter(|h| h.0 >= 2.995).collect();
        assert_eq!(after.len(), 300);
        assert!(
            after.iter().all(|h| (0.02..0.05 + 1e-9).contains(&h.1)),
            "not delayed after 3 s"
        );
        // the delays after the start are the link's own: the same sequence as from the
        // start, held back where messages ahead were released later
        let k0 = 300;
        assert!(
            (held[k0].1 - held[0].2).abs() < 1e-12,
            "{} vs {}",
            held[k0].1,
            held[0].2
        );
        // still in order, nothing lost, every message released at or after its send time
        let mut out = Vec::new();
        for k in 0..700 {
            while let Some((sent, at, m)) = later.due(k as f64 * 0.01) {
                assert!(at >= sent);
                out.push(m);
            }
        }
        assert_eq!(out, (0..600).collect::<Vec<_>>());
        // from 0 (or before) it is the plain link
        let mut zero = Link::new(spec.model(Direction::Uplink), 5).delayed_from(0.0);
        let mut plain = Link::new(spec.model(Direction::Uplink), 5);
        for k in 0..100 {
            let now = k as f64 * 0.01;
            assert_eq!(zero.send(now, ()), plain.send(now, ()));
        }
    }
}
