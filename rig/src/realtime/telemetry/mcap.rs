//! The MCAP file a recorder writes (CDR messages under `ros2msg` schemas, chunks closed and
//! flushed at least every [`RecorderOptions::mcap_flush`](super::RecorderOptions::mcap_flush)),
//! and a reader that tolerates a recording cut short.

use super::sample::{ControllerSample, PlantSample, TelemetrySample};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path as StdPath;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use crate::experiment::trace::TimeBase;

/// Why a sample could not be written to the MCAP file.
#[derive(Debug, thiserror::Error)]
pub enum McapWriteError {
    /// A sample could not be encoded as CDR.
    #[error("cannot encode a telemetry sample: {0}")]
    Encode(#[source] cdr::Error),
    /// The MCAP file could not be written.
    #[error("cannot write the MCAP file: {0}")]
    Mcap(#[source] mcap::McapError),
}

/// How a recording stamps its messages' log times: the run's [`TimeBase`], whose epoch a run on
/// a bus sets when the rig sends `Start` ([`McapClock::start`]); shared between the rig's
/// supervision and the recorder's thread.
#[derive(Debug, Clone)]
pub struct McapClock {
    epoch_unix_ns: Arc<AtomicU64>,
    wall_per_sim_s: f64,
}

impl PartialEq for McapClock {
    fn eq(&self, other: &Self) -> bool {
        self.time_base() == other.time_base()
    }
}

impl Default for McapClock {
    fn default() -> Self {
        Self::simulated()
    }
}

impl McapClock {
    /// Simulated time as the log time ([`TimeBase::SIMULATED`]).
    pub fn simulated() -> Self {
        McapClock {
            epoch_unix_ns: Arc::new(AtomicU64::new(0)),
            wall_per_sim_s: 1.0,
        }
    }

    /// A run on a bus at `wall_per_sim_s` wall seconds per simulated second, its epoch set by
    /// [`McapClock::start`].
    pub fn on_bus(wall_per_sim_s: f64) -> Self {
        McapClock {
            epoch_unix_ns: Arc::new(AtomicU64::new(0)),
            wall_per_sim_s,
        }
    }

    /// t = 0 is now, on CLOCK_REALTIME: the instant the rig sends `Start`.
    pub fn start(&self) {
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| u64::try_from(d.as_nanos()).unwrap_or(u64::MAX));
        self.epoch_unix_ns.store(now, Ordering::Release);
    }

    /// The time base as it is now.
    pub fn time_base(&self) -> TimeBase {
        TimeBase {
            epoch_unix_ns: self.epoch_unix_ns.load(Ordering::Acquire),
            wall_per_sim_s: self.wall_per_sim_s,
        }
    }
}

pub(super) struct McapSink {
    pub(super) writer: mcap::Writer<BufWriter<File>>,
    clock: McapClock,
    pub(super) plant: u16,
    pub(super) controller: u16,
    buf: Vec<u8>,
    flush_every: Duration,
    last_flush: Instant,
}

/// How an MCAP file's chunks are compressed.
#[derive(
    Debug,
    Clone,
    Copy,
    PartialEq,
    Eq,
    Default,
    serde::Serialize,
    serde::Deserialize,
    schemars::JsonSchema,
)]
#[serde(rename_all = "snake_case")]
pub enum McapCompression {
    /// Stored as written.
    None,
    /// zstd (the MCAP tools' default): about 2.4 times smaller for the rig's samples.
    #[default]
    Zstd,
}

impl McapSink {
    pub(super) fn create(
        path: &StdPath,
        run_id: &str,
        flush_every: Duration,
        compression: McapCompression,
        clock: McapClock,
    ) -> Result<Self, mcap::McapError> {
        let file = BufWriter::new(File::create(path)?);
        let mut writer = mcap::WriteOptions::new()
            .profile("")
            .compression(match compression {
                McapCompression::None => None,
                McapCompression::Zstd => Some(mcap::Compression::Zstd),
            })
            // zstd's fastest level on the recorder's own thread: no compression threads
            // beside the real-time loops, and a recording no slower than the simulation.
            .compression_level(1)
            .compression_threads(0)
            .create(file)?;
        let meta = BTreeMap::from([("run_id".to_string(), run_id.to_string())]);
        let mut channel = |name: &str, schema: &str, topic: &str| {
            let id = writer.add_schema(name, "ros2msg", schema.as_bytes())?;
            writer.add_channel(id, topic, "cdr", &meta)
        };
        let plant = channel(PlantSample::SCHEMA_NAME, PlantSample::MSG_SCHEMA, "/plant")?;
        let controller = channel(
            ControllerSample::SCHEMA_NAME,
            ControllerSample::MSG_SCHEMA,
            "/controller",
        )?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "ifoc_run".into(),
            metadata: meta.clone(),
        })?;
        // The header, schemas and channels reach the file at once: a recording cut at any
        // later point still starts with them.
        writer.flush()?;
        Ok(McapSink {
            writer,
            clock,
            plant,
            controller,
            buf: Vec::with_capacity(512),
            flush_every,
            last_flush: Instant::now(),
        })
    }

    /// Closes the open chunk and flushes the file once [`Self::flush_every`] has passed since
    /// the last time.
    pub(super) fn flush_if_due(&mut self) -> Result<(), McapWriteError> {
        if self.last_flush.elapsed() >= self.flush_every {
            self.writer.flush().map_err(McapWriteError::Mcap)?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    pub(super) fn write<T: TelemetrySample>(
        &mut self,
        channel_id: u16,
        s: &T,
    ) -> Result<(), McapWriteError> {
        self.buf.clear();
        cdr::serialize_into::<_, _, _, cdr::CdrLe>(&mut self.buf, s, cdr::Infinite)
            .map_err(McapWriteError::Encode)?;
        let header = mcap::records::MessageHeader {
            channel_id,
            // MCAP sequences are 32 bits; the full seq is in the message.
            sequence: s.seq() as u32,
            // The bus log's clock; the run time itself as the publish time.
            log_time: self.clock.time_base().stamp_ns(s.t()),
            publish_time: sim_time_ns(s.t()),
        };
        self.writer
            .write_to_known_channel(&header, &self.buf)
            .map_err(McapWriteError::Mcap)
    }
}

/// What a recording holds, read as far as it goes: [`read_mcap_tolerant`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct McapContents {
    /// Messages on `/plant`.
    pub plant: u64,
    /// Messages on `/controller`.
    pub controller: u64,
    /// Whether the file stops before its end (no footer: the recorder was killed). The counts
    /// are then those of every message before the cut.
    pub cut: bool,
}

/// Reads an MCAP recording from its start as far as it can: every message of every chunk
/// before a cut, without needing the summary or the footer (what a crash of the rig leaves).
pub fn read_mcap_tolerant(bytes: &[u8]) -> McapContents {
    let mut c = McapContents::default();
    let opts = mcap::read::Options::IgnoreEndMagic.into();
    let Ok(stream) = mcap::MessageStream::new_with_options(bytes, opts) else {
        c.cut = true;
        return c;
    };
    for m in stream {
        match m {
            Ok(m) if m.channel.topic == "/plant" => c.plant += 1,
            Ok(m) if m.channel.topic == "/controller" => c.controller += 1,
            Ok(_) => {}
            Err(_) => {
                c.cut = true;
                break;
            }
        }
    }
    // A whole file ends with the magic after its footer.
    c.cut |= !bytes.ends_with(mcap::MAGIC);
    c
}

/// Simulated time (s) as MCAP nanoseconds; negative and non-finite times as 0.
pub(super) fn sim_time_ns(t: f64) -> u64 {
    if t.is_finite() && t > 0.0 {
        (t * 1e9).round() as u64
    } else {
        0
    }
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::realtime::telemetry::test_support::*;
    use crate::realtime::telemetry::{
        cleanup, PlantPublisher, Recorder, RecorderOptions, TelemetryConfig,
    };
    use std::time::Duration;

    fn tolerant_message_count(bytes: &[u8]) -> usize {
        let c = read_mcap_tolerant(bytes);
        (c.plant + c.controller) as usize
    }

    #[test]
    fn a_recording_cut_short_keeps_every_chunk_closed_before_the_cut() {
        let dir = run_dir("cut");
        let _dir_left = Leftovers(dir.clone());
        let cfg = TelemetryConfig::new(&dir, "cut");
        let mcap_path = dir.join("telemetry.mcap");
        let opts = RecorderOptions {
            mcap: Some(mcap_path.clone()),
            // Every poll closes its chunk.
            mcap_flush: Duration::ZERO,
            ..RecorderOptions::default()
        };
        let mut rec = Recorder::open(&cfg, &opts).unwrap();
        let mut p = PlantPublisher::open(&cfg).unwrap();
        let mut seq = 0;
        let mut sizes = Vec::new();
        for _ in 0..3 {
            for _ in 0..100 {
                p.publish(&plant(seq, 1e-4)).unwrap();
                seq += 1;
            }
            while rec.poll().unwrap() > 0 {}
            sizes.push(std::fs::metadata(&mcap_path).unwrap().len() as usize);
        }
        // The rig killed here: no summary, no footer. Everything polled is in closed chunks.
        let cut = std::fs::read(&mcap_path).unwrap();
        assert!(
            !matches!(mcap::Summary::read(&cut), Ok(Some(_))),
            "no summary yet"
        );
        assert_eq!(tolerant_message_count(&cut), 300);
        // A cut in the middle of the last chunk loses at most that chunk (the reader streams a
        // chunk's messages, so it yields the whole ones before the cut).
        let half = tolerant_message_count(&cut[..(sizes[1] + sizes[2]) / 2]);
        assert!((200..300).contains(&half), "{half} messages");
        assert_eq!(tolerant_message_count(&cut[..sizes[0]]), 100);
        // Without the periodic flush nothing would be on disk yet: the flush is what makes it.
        let lazy_path = dir.join("lazy.mcap");
        let lazy = RecorderOptions {
            mcap: Some(lazy_path.clone()),
            mcap_flush: Duration::from_secs(3600),
            ..RecorderOptions::default()
        };
        let lazy_cfg = TelemetryConfig::new(&dir, "cut-lazy");
        let mut lazy_rec = Recorder::open(&lazy_cfg, &lazy).unwrap();
        let mut lp = PlantPublisher::open(&lazy_cfg).unwrap();
        for k in 0..100 {
            lp.publish(&plant(k, 1e-4)).unwrap();
        }
        while lazy_rec.poll().unwrap() > 0 {}
        assert_eq!(
            tolerant_message_count(&std::fs::read(&lazy_path).unwrap()),
            0
        );
        // Finished, the file has its summary and every message.
        let done = lazy_rec.finish().unwrap();
        assert_eq!(done.counts.plant_received, 100);
        assert_eq!(mcap_samples(&lazy_path).0.len(), 100);
        let whole = read_mcap_tolerant(&std::fs::read(&lazy_path).unwrap());
        assert_eq!((whole.plant, whole.cut), (100, false));
        assert!(read_mcap_tolerant(&cut).cut);
        drop((p, lp, rec));
        cleanup(&dir).unwrap();
    }
}
