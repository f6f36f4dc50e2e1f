//! Profiles: a quantity over time (κ, the speed reference, the load), a constant or a table of
//! segments, read from a scenario and evaluated on the real-time path without allocating.

use super::*;

/// What a profile segment does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(rename_all = "snake_case")]
pub enum SegmentKind {
    /// Keep the value.
    Hold,
    /// Move linearly to `to`, reached at `until`.
    Ramp,
    /// Jump to `to` at `from` and hold it.
    Step,
}

/// One piece of a profile.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Segment {
    /// Start time (s).
    #[serde(deserialize_with = "r_from")]
    pub from: f64,
    /// End time (s).
    #[serde(deserialize_with = "r_until")]
    pub until: f64,
    /// What it does.
    pub kind: SegmentKind,
    /// Target value for `ramp` and `step`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub to: Option<f64>,
}

/// A signal over time: a constant, or an initial value and segments tiling time. (A scenario
/// reads it through [`RawProfile`], which also takes a bare number; the derived
/// `Deserialize` reads the form `Serialize` writes, as in the nodes' setups.)
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, schemars::JsonSchema)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    /// Value at t = 0.
    pub initial: f64,
    /// Segments in time order (empty for a constant).
    pub segments: Vec<Segment>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ProfileTable {
    #[serde(deserialize_with = "finite")]
    initial: f64,
    #[serde(default)]
    segment: Vec<Spanned<Segment>>,
}

/// Where [`Profile::value_at`] resumes: the first segment not yet over and the value before it.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProfileCursor {
    index: usize,
    value: f64,
}

/// A profile as read, with the spans of its segments for later checks.
#[derive(Debug, Clone)]
pub struct RawProfile {
    pub(super) initial: f64,
    pub(super) segments: Vec<Spanned<Segment>>,
}

impl<'de> Deserialize<'de> for RawProfile {
    fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct V;
        impl<'de> Visitor<'de> for V {
            type Value = RawProfile;
            fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
                f.write_str("a number or a profile table { initial = …, segment = [ … ] }")
            }
            fn visit_f64<E: de::Error>(self, v: f64) -> Result<RawProfile, E> {
                if !v.is_finite() {
                    return Err(E::custom(format!("must be a finite number, got {v}")));
                }
                Ok(RawProfile {
                    initial: v,
                    segments: Vec::new(),
                })
            }
            fn visit_i64<E: de::Error>(self, v: i64) -> Result<RawProfile, E> {
                self.visit_f64(v as f64)
            }
            fn visit_u64<E: de::Error>(self, v: u64) -> Result<RawProfile, E> {
                self.visit_f64(v as f64)
            }
            fn visit_map<A: MapAccess<'de>>(self, map: A) -> Result<RawProfile, A::Error> {
                let t = ProfileTable::deserialize(de::value::MapAccessDeserializer::new(map))?;
                Ok(RawProfile {
                    initial: t.initial,
                    segments: t.segment,
                })
            }
        }
        d.deserialize_any(V)
    }
}

impl Profile {
    /// A constant.
    pub fn constant(v: f64) -> Self {
        Profile {
            initial: v,
            segments: Vec::new(),
        }
    }

    /// The same profile with every value multiplied by `k`.
    pub fn scaled(&self, k: f64) -> Profile {
        Profile {
            initial: self.initial * k,
            segments: self
                .segments
                .iter()
                .map(|s| Segment {
                    to: s.to.map(|v| v * k),
                    ..*s
                })
                .collect(),
        }
    }

    /// The same profile with every ramp running at `rate` (units per second) and every hold and
    /// step as long as before; later segments shift in time. Returns the profile and how much
    /// longer it became (s).
    pub fn with_ramp_rate(&self, rate: f64) -> (Profile, f64) {
        let mut out = Vec::with_capacity(self.segments.len());
        let mut v = self.initial;
        let mut shift = 0.0;
        for seg in &self.segments {
            let mut s = *seg;
            s.from += shift;
            if seg.kind == SegmentKind::Ramp {
                let to = seg.to.unwrap_or(v);
                let len = (to - v).abs() / rate;
                shift += len - (seg.until - seg.from);
                s.until = s.from + len;
            } else {
                s.until += shift;
            }
            v = match seg.kind {
                SegmentKind::Hold => v,
                _ => seg.to.unwrap_or(v),
            };
            out.push(s);
        }
        (
            Profile {
                initial: self.initial,
                segments: out,
            },
            shift,
        )
    }

    /// Value at time `t` (s). After the last segment the last value holds.
    pub fn value(&self, t: f64) -> f64 {
        self.value_at(t, &mut ProfileCursor::default())
    }

    /// Value at time `t` (s), resuming the segment search from `cursor`: for times that only
    /// increase, each call costs O(1) instead of a walk over all segments.
    pub fn value_at(&self, t: f64, cursor: &mut ProfileCursor) -> f64 {
        if cursor.index > 0 && t < self.segments[cursor.index - 1].until {
            *cursor = ProfileCursor::default();
        }
        let mut v = if cursor.index == 0 {
            self.initial
        } else {
            cursor.value
        };
        for (i, s) in self.segments.iter().enumerate().skip(cursor.index) {
            if t < s.from {
                break;
            }
            let to = s.to.unwrap_or(v);
            v = match s.kind {
                SegmentKind::Hold => v,
                SegmentKind::Step => to,
                SegmentKind::Ramp if t >= s.until => to,
                SegmentKind::Ramp => v + (to - v) * (t - s.from) / (s.until - s.from),
            };
            if t < s.until {
                break;
            }
            // Segment i is over for good: later calls start after it, from its end value.
            cursor.index = i + 1;
            cursor.value = v;
        }
        v
    }

    /// Every value the profile holds at a segment boundary, in time order (for prediction).
    pub fn breakpoints(&self) -> Vec<(f64, f64)> {
        let mut out = vec![(0.0, self.initial)];
        for s in &self.segments {
            out.push((s.until, self.value(s.until)));
        }
        out
    }

    /// Smallest and largest value over the run: the initial value and every `to` (a ramp
    /// reaches its `to` even where a step at the same instant replaces it at once).
    pub fn range(&self) -> (f64, f64) {
        std::iter::once(self.initial)
            .chain(self.segments.iter().filter_map(|s| s.to))
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
                (lo.min(v), hi.max(v))
            })
    }
}
