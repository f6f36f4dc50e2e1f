//! What the plot tests share: temporary folders, reading an SVG back, its texts, the drives.

use plotters::style::RGBColor;
use std::path::{Path, PathBuf};

/// A fresh directory under the system temp dir, unique to this test and process.
pub(super) fn tmp_dir(name: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    let dir = std::env::temp_dir().join(format!(
        "ifoc-rig-plot-{}-{name}-{nanos}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Reads a written plot and checks that it looks like an SVG document.
pub(super) fn read_svg(path: &Path) -> String {
    assert!(path.is_file(), "{} was not written", path.display());
    let s = std::fs::read_to_string(path).unwrap();
    let head = s.trim_start();
    assert!(
        head.starts_with("<svg") || head.starts_with("<?xml"),
        "not SVG: {}",
        &s[..s.len().min(80)]
    );
    assert!(s.trim_end().ends_with("</svg>"), "truncated SVG");
    s
}

/// The contents of the SVG's `<text>` elements, trimmed and unescaped.
pub(super) fn texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            let body = &t[t.find('>')? + 1..];
            let end = body.find("</text>")?;
            Some(
                body[..end]
                    .trim()
                    .replace("&lt;", "<")
                    .replace("&gt;", ">")
                    .replace("&amp;", "&"),
            )
        })
        .collect()
}

/// Asserts that each of `what` is the whole content of some `<text>` element.
pub(super) fn assert_texts(svg: &str, what: &[&str]) {
    let all = texts(svg);
    for w in what {
        assert!(
            all.iter().any(|t| t == w),
            "no text element {w:?} in {all:?}"
        );
    }
}

pub(super) fn assert_has(svg: &str, what: &[&str]) {
    for w in what {
        assert!(svg.contains(w), "missing {w:?}");
    }
}

pub(super) use ifoc_theory::examples::{hopf_drive, paper};

/// How many `<polyline>`/`<line>` elements are stroked in `colour`.
pub(super) fn stroked(svg: &str, colour: RGBColor) -> usize {
    stroked_elements(svg, colour).count()
}

/// The `<polyline>`/`<line>` elements stroked in `colour`.
pub(super) fn stroked_elements(svg: &str, colour: RGBColor) -> impl Iterator<Item = &str> {
    let hex = format!(
        "stroke=\"#{:02X}{:02X}{:02X}\"",
        colour.0, colour.1, colour.2
    );
    svg.split('<')
        .filter(move |e| (e.starts_with("polyline") || e.starts_with("line")) && e.contains(&hex))
}

/// The number of points of a `<polyline>` element.
pub(super) fn polyline_points(element: &str) -> usize {
    element.split("points=\"").nth(1).map_or(0, |p| {
        p[..p.find('"').unwrap_or(0)].split_whitespace().count()
    })
}

/// How many elements `<tag …>` are filled in `colour`.
pub(super) fn filled(svg: &str, tag: &str, colour: RGBColor) -> usize {
    let hex = format!("fill=\"#{:02X}{:02X}{:02X}\"", colour.0, colour.1, colour.2);
    svg.split('<')
        .filter(|e| e.starts_with(tag) && e.contains(&hex))
        .count()
}

/// Display pixels per unit of the SVG's drawn coordinates: the root's `width` over the width of
/// its `viewBox` (1/`SCALE` for the plots here).
pub(super) fn display_scale(svg: &str) -> f64 {
    let root = &svg[..svg.find('>').unwrap()];
    let attr = |name: &str| -> String {
        let at = root.find(&format!(" {name}=\"")).unwrap() + name.len() + 3;
        root[at..at + root[at..].find('"').unwrap()].to_owned()
    };
    let width: f64 = attr("width").parse().unwrap();
    let view: Vec<f64> = attr("viewBox")
        .split_whitespace()
        .map(|v| v.parse().unwrap())
        .collect();
    width / view[2]
}

/// The points of a `<polyline>` element of `svg` in display pixels (see [`display_scale`]).
pub(super) fn polyline_xy(svg: &str, element: &str) -> Vec<(f64, f64)> {
    let k = display_scale(svg);
    element.split("points=\"").nth(1).map_or(Vec::new(), |p| {
        p[..p.find('"').unwrap_or(0)]
            .split_whitespace()
            .map(|xy| {
                let (x, y) = xy.split_once(',').unwrap();
                (k * x.parse::<f64>().unwrap(), k * y.parse::<f64>().unwrap())
            })
            .collect()
    })
}

/// The longest `<polyline>` stroked in `colour`, in display pixels.
pub(super) fn longest_polyline(svg: &str, colour: RGBColor) -> Vec<(f64, f64)> {
    stroked_elements(svg, colour)
        .map(|e| polyline_xy(svg, e))
        .max_by_key(Vec::len)
        .unwrap_or_default()
}

/// The largest distance (display pixels) of `pts` from their least-squares line y = a + b x.
pub(super) fn max_off_line(pts: &[(f64, f64)]) -> f64 {
    let n = pts.len() as f64;
    let (mx, my) = pts
        .iter()
        .fold((0.0, 0.0), |(sx, sy), (x, y)| (sx + x / n, sy + y / n));
    let (sxy, sxx) = pts.iter().fold((0.0, 0.0), |(a, b), (x, y)| {
        (a + (x - mx) * (y - my), b + (x - mx).powi(2))
    });
    let slope = sxy / sxx;
    pts.iter()
        .map(|(x, y)| (y - my - slope * (x - mx)).abs())
        .fold(0.0, f64::max)
}
