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

impl Segment {
    /// The value at `t` (s), from `from` to `until`, starting from `v` (the value before it).
    #[inline]
    fn value_from(&self, v: f64, t: f64) -> f64 {
        let to = self.to.unwrap_or(v);
        match self.kind {
            SegmentKind::Hold => v,
            SegmentKind::Step => to,
            SegmentKind::Ramp if t >= self.until => to,
            SegmentKind::Ramp => v + (to - v) * (t - self.from) / (self.until - self.from),
        }
    }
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

/// Where [`Profile::value_at`] resumes: the first segment not yet over and the value before it,
/// and what the last walk found: over `[lo, hi)` the value is `span`'s formula.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ProfileCursor {
    index: usize,
    value: f64,
    /// Times over which `span` gives the value (empty by default: `lo = hi`).
    lo: f64,
    hi: f64,
    span: Span,
}

/// The value over a cursor's span: `base` held, `to` after a step, or the ramp from `base` at
/// `from` to `to` at `until`; what [`Segment::value_from`] computes, with the same operations.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Span {
    kind: Option<SegmentKind>,
    base: f64,
    to: f64,
    from: f64,
    until: f64,
}

impl Span {
    #[inline]
    fn value(&self, t: f64) -> f64 {
        match self.kind {
            None | Some(SegmentKind::Hold) => self.base,
            Some(SegmentKind::Step) => self.to,
            Some(SegmentKind::Ramp) => {
                self.base + (self.to - self.base) * (t - self.from) / (self.until - self.from)
            }
        }
    }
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
    ///
    /// The plant calls this at every step: a time in the span where the last walk found the
    /// value's formula (inside one segment, or after the last, or anywhere for a constant)
    /// costs that formula alone.
    #[inline]
    pub fn value_at(&self, t: f64, cursor: &mut ProfileCursor) -> f64 {
        if t >= cursor.lo && t < cursor.hi {
            return cursor.span.value(t);
        }
        self.value_at_walk(t, cursor)
    }

    /// [`Profile::value_at`] by a walk over the segments from the cursor, which then keeps the
    /// span of times for which the same walk would end the same way. (Not inlined: the plant's
    /// step inlines the span's formula alone.)
    #[inline(never)]
    fn value_at_walk(&self, t: f64, cursor: &mut ProfileCursor) -> f64 {
        cursor.hi = f64::NEG_INFINITY;
        if cursor.index > 0 && t < self.segments[cursor.index - 1].until {
            *cursor = ProfileCursor::default();
        }
        let mut v = if cursor.index == 0 {
            self.initial
        } else {
            cursor.value
        };
        // From here on (the reset above not taken) the walk starts at segment `index` from v.
        let floor = match cursor.index {
            0 => f64::NEG_INFINITY,
            i => self.segments[i - 1].until,
        };
        while let Some(s) = self.segments.get(cursor.index) {
            if t < s.from {
                return v;
            }
            let start = v;
            v = s.value_from(v, t);
            if t < s.until {
                // Until the segment's end the walk stops here, with segment `index` from `start`.
                cursor.lo = s.from.max(floor);
                cursor.hi = s.until;
                cursor.span = Span {
                    kind: Some(s.kind),
                    base: start,
                    to: s.to.unwrap_or(start),
                    from: s.from,
                    until: s.until,
                };
                return v;
            }
            // This segment is over for good: later calls start after it, from its end value.
            cursor.index += 1;
            cursor.value = v;
        }
        // After the last segment (or in a constant) the value holds, until a time before it.
        cursor.lo = match cursor.index {
            0 => f64::NEG_INFINITY,
            i => self.segments[i - 1].until,
        };
        cursor.hi = f64::INFINITY;
        cursor.span = Span {
            kind: None,
            base: v,
            ..Span::default()
        };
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
