//! The recording of an in-process run: the same `telemetry.mcap` (schemas, topics, zstd chunks)
//! and candump `bus.log` a run on a bus writes, from the engine's nodes and its bus, on simulated
//! time ([`TimeBase::SIMULATED`]).

use super::mcap::{McapClock, McapCompression, McapSink, McapWriteError};
use super::sample::{ControllerSample, PlantSample};
use crate::experiment::bus::BusEvent;
use crate::experiment::nodes::{ControllerNode, PlantNode};
use crate::experiment::scenario::ProfileCursor;
use crate::experiment::sim::Observer;
use crate::experiment::trace::TimeBase;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The interface name of the in-process bus in its log.
pub const SIM_IFACE: &str = "sim0";

/// Writes `telemetry.mcap` and `bus.log` of an in-process run as the engine steps
/// ([`crate::experiment::sim::simulate_observed`]). The first write error stops the
/// recording and is returned by [`SimRecording::finish`].
pub struct SimRecording {
    mcap: Option<McapSink>,
    log: Option<BufWriter<File>>,
    mcap_path: PathBuf,
    log_path: PathBuf,
    cursor: ProfileCursor,
    plant_seq: u64,
    controller_seq: u64,
    frames: u64,
    error: Option<anyhow::Error>,
}

/// What a recording wrote.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, schemars::JsonSchema)]
pub struct SimRecorded {
    /// Plant samples (`/plant`).
    pub plant: u64,
    /// Controller samples (`/controller`).
    pub controller: u64,
    /// Frames in the bus log.
    pub frames: u64,
}

impl SimRecording {
    /// Creates `telemetry.mcap` and `bus.log` in `dir`, for the run identity `run_id`.
    pub fn create(dir: &Path, run_id: &str) -> anyhow::Result<Self> {
        use anyhow::Context;
        let mcap_path = dir.join("telemetry.mcap");
        let log_path = dir.join("bus.log");
        let mcap = McapSink::create(
            &mcap_path,
            run_id,
            // Chunks closed by size alone: the same scenario gives the same file.
            Duration::MAX,
            McapCompression::Zstd,
            McapClock::simulated(),
        )
        .with_context(|| format!("cannot create {}", mcap_path.display()))?;
        let log = File::create(&log_path)
            .with_context(|| format!("cannot create {}", log_path.display()))?;
        Ok(SimRecording {
            mcap: Some(mcap),
            log: Some(BufWriter::with_capacity(1 << 16, log)),
            mcap_path,
            log_path,
            cursor: ProfileCursor::default(),
            plant_seq: 0,
            controller_seq: 0,
            frames: 0,
            error: None,
        })
    }

    /// The time base of the files: simulated time.
    pub fn time_base(&self) -> TimeBase {
        TimeBase::SIMULATED
    }

    fn fail(&mut self, e: anyhow::Error) {
        if self.error.is_none() {
            self.error = Some(e);
        }
        self.mcap = None;
        self.log = None;
    }

    fn write_mcap(&mut self, plant: Option<PlantSample>, controller: Option<ControllerSample>) {
        let Some(m) = self.mcap.as_mut() else { return };
        let r: Result<(), McapWriteError> = (|| {
            if let Some(p) = &plant {
                m.write(m.plant, p)?;
            }
            if let Some(c) = &controller {
                m.write(m.controller, c)?;
            }
            m.flush_if_due()
        })();
        if let Err(e) = r {
            let path = self.mcap_path.display().to_string();
            self.fail(anyhow::Error::new(e).context(path));
        }
    }

    /// Closes both files (the MCAP summary and footer, the log's last lines).
    pub fn finish(mut self) -> anyhow::Result<SimRecorded> {
        if let Some(e) = self.error.take() {
            return Err(e);
        }
        if let Some(mut m) = self.mcap.take() {
            m.writer
                .finish()
                .map_err(|e| anyhow::Error::new(e).context(self.mcap_path.display().to_string()))?;
        }
        if let Some(mut l) = self.log.take() {
            l.flush()
                .map_err(|e| anyhow::Error::new(e).context(self.log_path.display().to_string()))?;
        }
        Ok(SimRecorded {
            plant: self.plant_seq,
            controller: self.controller_seq,
            frames: self.frames,
        })
    }
}

impl Observer for SimRecording {
    fn wants_frames(&self) -> bool {
        true
    }

    fn plant_step(&mut self, t: f64, node: &PlantNode) {
        let mut s = PlantSample::of(node, t, 0, &mut self.cursor);
        s.seq = self.plant_seq;
        self.plant_seq += 1;
        self.write_mcap(Some(s), None);
    }

    fn controller_period(&mut self, t: f64, node: &ControllerNode) {
        let s = ControllerSample::of(node, t, self.controller_seq, 0);
        self.controller_seq += 1;
        self.write_mcap(None, Some(s));
    }

    fn frame(&mut self, t: f64, event: &BusEvent) {
        // As a bus run's monitor logs: data frames (error frames are counted in the report).
        let BusEvent::Frame(f) = event else { return };
        let Some(w) = self.log.as_mut() else { return };
        let t_us = TimeBase::SIMULATED.stamp_ns(t) / 1000;
        match crate::realtime::candump::write_frame(w, t_us, SIM_IFACE, f) {
            Ok(()) => self.frames += 1,
            Err(e) => {
                let path = self.log_path.display().to_string();
                self.fail(anyhow::Error::new(e).context(path));
            }
        }
    }
}
