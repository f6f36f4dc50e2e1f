//! `rig can convert IN OUT`: a CAN log from one format into another (candump, ASC, BLF), and
//! the reading of any of them for `rig can decode`.
//!
//! Nothing is dropped silently: what the input holds that is not a CAN frame, and what the
//! target format cannot hold, is counted and reported on standard error; frames lost (a cut
//! last line, an object cut off) make the exit code 1. The output is written to a temporary
//! file beside OUT and renamed onto it only when whole, so a failed conversion leaves no half
//! file under OUT's name; IN is never overwritten.

use crate::experiment::bus::BusEvent;
use crate::realtime::candump::{LoggedFrame, OtherFrames};
use crate::realtime::canlog::{self, Channel, Format, Frame, LogRead};
use anyhow::{anyhow, bail, Context, Result};
use std::path::{Path, PathBuf};

/// Reads the log at `path`, in `format` or else the one its extension (or its content) shows.
pub fn read_log(path: &Path, format: Option<Format>) -> Result<(Format, LogRead)> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let format = match format {
        Some(f) => f,
        None => Format::of_file(path, &bytes).ok_or_else(|| {
            anyhow!(
                "{}: neither its extension (.log, .asc, .blf) nor its content shows a candump, ASC or BLF log; name its format with --from",
                path.display()
            )
        })?,
    };
    Ok((format, canlog::read(format, &bytes)))
}

/// The frames of a log that `rig can decode` judges (classic standard-id data frames and error
/// frames), and the others counted.
pub fn rig_frames(log: &LogRead) -> (Vec<LoggedFrame>, OtherFrames) {
    let mut other = OtherFrames::default();
    let mut frames = Vec::with_capacity(log.records.len());
    for r in &log.records {
        let event = match r.frame {
            Frame::Data {
                id,
                extended: false,
                data,
            } => ifoc_protocol::Frame::from_payload(id, data.as_slice()).map(BusEvent::Frame),
            Frame::Error { class, .. } => Some(BusEvent::ErrorFrame(class)),
            Frame::Data { .. } => {
                other.extended += 1;
                None
            }
            Frame::Remote { .. } => {
                other.remote += 1;
                None
            }
            Frame::Fd { .. } => {
                other.fd += 1;
                None
            }
        };
        if let Some(event) = event {
            frames.push(LoggedFrame {
                t_us: r.t_ns / 1000,
                iface: match &r.channel {
                    Channel::Name(s) => s.clone(),
                    Channel::Number(n) => format!("can{}", n.saturating_sub(1)),
                },
                event,
            });
        }
    }
    (frames, other)
}

/// Prints on standard error what a reader skipped, by kind.
pub fn report_skipped(path: &Path, log: &LogRead) {
    for (k, n) in &log.skipped {
        let what = if k.frame {
            "frames lost"
        } else {
            "not CAN frames"
        };
        eprintln!("{}: {n} × {} skipped ({what})", path.display(), k.kind);
    }
}

fn same_file(a: &Path, b: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (std::fs::metadata(a), std::fs::metadata(b)) {
        (Ok(x), Ok(y)) => x.dev() == y.dev() && x.ino() == y.ino(),
        _ => false,
    }
}

/// The temporary file a conversion writes before it renames it onto `out`.
fn temp_beside(out: &Path) -> Result<PathBuf> {
    let name = out
        .file_name()
        .ok_or_else(|| anyhow!("{}: not a file name", out.display()))?;
    let dir = match out.parent() {
        Some(d) if !d.as_os_str().is_empty() => d.to_path_buf(),
        _ => PathBuf::from("."),
    };
    Ok(dir.join(format!(
        ".{}.{}.part",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// Converts `input` to `output`; returns the exit code (1 if frames were lost).
pub fn convert(
    input: &Path,
    output: &Path,
    from: Option<Format>,
    to: Option<Format>,
) -> Result<u8> {
    let to = match to {
        Some(f) => f,
        None => Format::from_extension(output).ok_or_else(|| {
            anyhow!(
                "{}: its extension names no format (.log, .asc, .blf); name it with --to",
                output.display()
            )
        })?,
    };
    if same_file(input, output) {
        bail!(
            "{} is the input {}: refusing to overwrite it",
            output.display(),
            input.display()
        );
    }
    let (from, log) = read_log(input, from)?;
    if let Some(e) = &log.error {
        bail!(
            "{}: {e} (read as {}; {} frames read before it; nothing written to {})",
            input.display(),
            from.name(),
            log.records.len(),
            output.display()
        );
    }
    let tmp = temp_beside(output)?;
    let result = (|| -> std::io::Result<canlog::Written> {
        let mut f = std::fs::File::create(&tmp)?;
        let w = canlog::write(to, &log.records, &mut f)?;
        f.sync_all()?;
        Ok(w)
    })()
    .and_then(|w| std::fs::rename(&tmp, output).map(|()| w));
    let written = match result {
        Ok(w) => w,
        Err(e) => {
            let _ = std::fs::remove_file(&tmp);
            return Err(anyhow!(e))
                .with_context(|| format!("cannot write {} ({})", output.display(), tmp.display()));
        }
    };
    report_skipped(input, &log);
    for (k, n) in &written.details {
        eprintln!("{}: {n} frames: {k}", output.display());
    }
    if !written.channels.is_empty() {
        let map: Vec<String> = written
            .channels
            .iter()
            .map(|(a, b)| format!("{a} → {b}"))
            .collect();
        eprintln!("{}: channels {}", output.display(), map.join(", "));
    }
    let lost = log.frames_skipped();
    let skipped: Vec<String> = log
        .skipped
        .iter()
        .map(|(k, n)| format!("{n} {}", k.kind))
        .collect();
    crate::outln!(
        "{} ({}) → {} ({}): {} frames read, {} written, {} lost; skipped: {}",
        input.display(),
        from.name(),
        output.display(),
        to.name(),
        log.records.len(),
        written.frames,
        lost,
        if skipped.is_empty() {
            "none".to_string()
        } else {
            skipped.join(", ")
        }
    )?;
    Ok(crate::experiment::exit::of_check(lost == 0))
}
