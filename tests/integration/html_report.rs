//! `report.html` of a campaign folder and of a run folder, opened in a real browser: headless
//! Chromium driven by Selenium (`scripts/crosscheck/html_witness.py`) from `file://`.
//!
//! A small in-process campaign (five cases, κ = 2 failing for want of a fold, one case named
//! with markup and a `</script>`) and a `rig sim` of a scenario named with markup. The witness
//! fails on a console message of level SEVERE or WARNING, on any request that is not to
//! `file://`, on a script run from user text; it checks that failing cases come first, that a
//! click on the κ header orders the rows by κ as numbers, that the filter and the result
//! selector show exactly the matching cases, that every artefact link is a file and that the
//! failing case's plot is embedded. Two tampered copies (a script added to the campaign page,
//! an image from the network added to the run page) show the witness failing when it must.
//! Chromium that cannot be started fails the test.

use ifoc_tests::{python, repo_root, rig, temp_dir};
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Output};

const HOSTILE: &str =
    "</script><script>window.__xss=1</script><img src=x onerror=\"window.__xss=2\">";

fn witness(campaign: &Path, run: &Path) -> Output {
    Command::new(python())
        .arg(repo_root().join("scripts/crosscheck/html_witness.py"))
        .arg("--campaign")
        .arg(campaign)
        .arg("--run")
        .arg(run)
        .args([
            "--filter",
            "k1",
            "--sort-param",
            "kappa",
            "--hostile",
            HOSTILE,
        ])
        .output()
        .expect("run html_witness.py")
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        let t = to.join(e.file_name());
        if e.file_type().unwrap().is_dir() {
            copy_dir(&e.path(), &t);
        } else {
            std::fs::copy(e.path(), t).unwrap();
        }
    }
}

/// The page's text with the SVG namespace (a name, never fetched) taken out: what is left may
/// name no web address.
fn assert_no_web_address(html: &str, what: &str) {
    let rest = html.replace("xmlns=\"http://www.w3.org/2000/svg\"", "");
    for needle in ["http:", "https:", "<link", "@import", "url(", "<script src"] {
        assert!(!rest.contains(needle), "{what} holds {needle:?}");
    }
}

#[test]
fn campaign_and_run_pages_work_in_headless_chromium() {
    let dir = temp_dir("html-report");
    let base = repo_root().join("scenarios/fig4_kappa4_ramp.toml");
    let c = dir.join("c.toml");
    std::fs::write(
        &c,
        format!(
            "name = \"html <b>witness</b>\"\nbase = {:?}\n\n[[case]]\nname = \"k10\"\nkappa = 10.0\n\n[[case]]\nname = \"k4.5\"\nkappa = 4.5\n\n[[case]]\nname = \"k2\"\nkappa = 2.0\n\n[[case]]\nname = {HOSTILE:?}\nkappa = 5.0\n\n[[case]]\nname = \"k3.5\"\nkappa = 3.5\nu2_0 = 4.5\n",
            base.to_str().unwrap()
        ),
    )
    .unwrap();
    let camp = dir.join("campaign");
    let out = rig(&[
        "campaign",
        c.to_str().unwrap(),
        "--out",
        camp.to_str().unwrap(),
        "--quiet",
    ]);
    assert_eq!(
        out.status.code(),
        Some(1),
        "κ = 2 fails: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A scenario whose name is markup.
    let text = std::fs::read_to_string(&base).unwrap();
    let s = dir.join("s.toml");
    std::fs::write(
        &s,
        text.replacen(
            "name = \"fig4_kappa4_ramp\"",
            "name = \"fig4 <i>x</i> </script><script>window.__xss=3</script>\"",
            1,
        ),
    )
    .unwrap();
    let run = dir.join("run");
    let out = rig(&["sim", s.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    assert!(
        out.status.success(),
        "rig sim: {}",
        String::from_utf8_lossy(&out.stderr)
    );

    // What the files say before any browser: one page each, self-contained, the markup escaped.
    let page = std::fs::read_to_string(camp.join("report.html")).unwrap();
    assert_no_web_address(&page, "the campaign page");
    assert_eq!(
        page.matches("<script").count(),
        3,
        "the two JSON blocks and the table's script, nothing from user text"
    );
    assert!(!page.contains(HOSTILE) && !page.contains("<b>witness"));
    assert!(
        page.contains("<h1>campaign html &lt;b&gt;witness&lt;/b&gt;</h1>"),
        "the campaign's name escaped"
    );
    let run_page = std::fs::read_to_string(run.join("report.html")).unwrap();
    assert_no_web_address(&run_page, "the run page");
    assert!(!run_page.contains("<script") && run_page.contains("&lt;i&gt;x&lt;/i&gt;"));
    let hidden: Vec<String> = std::fs::read_dir(&camp)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.ends_with(".part"))
        .collect();
    assert!(hidden.is_empty(), "body files left behind: {hidden:?}");
    // Kept (failing) cases are whole run folders with their own page; passing ones are not.
    assert!(camp.join("cases/k2/report.html").exists());
    assert!(!camp.join("cases/k10/report.html").exists());

    let w = witness(&camp, &run);
    assert!(
        w.status.success(),
        "html_witness.py (exit {:?}): {}",
        w.status.code(),
        String::from_utf8_lossy(&w.stderr)
    );
    let seen: Value = serde_json::from_slice(&w.stdout).unwrap();
    println!("{seen}");
    let cp = &seen["campaign"];
    assert_eq!(cp["verdict"], "failed");
    assert_eq!(cp["initial_order"][0], "k2", "the failing case first: {cp}");
    assert_eq!(
        cp["sorted_ascending"],
        serde_json::json!(["2", "3.5", "4.5", "5", "10"]),
        "κ as numbers (as text, 10 would come first)"
    );
    assert_eq!(cp["filtered"], serde_json::json!(["k10"]));
    assert_eq!(
        (cp["passed_shown"].as_u64(), cp["failing_shown"].as_u64()),
        (Some(4), Some(1))
    );
    assert_eq!(cp["embedded_plots"], 1, "k2's plot, kept, is embedded");
    assert_eq!(seen["run"]["verdict"], "passed");
    assert_eq!(seen["run"]["expectations"], 1);

    // The witness is not blind: a script added to the campaign page, or an image from the
    // network added to the run page, fails it.
    let bad = dir.join("tampered-campaign");
    copy_dir(&camp, &bad);
    let p = bad.join("report.html");
    let t = std::fs::read_to_string(&p).unwrap().replacen(
        "</body>",
        "<script>window.__xss = 1;</script></body>",
        1,
    );
    std::fs::write(&p, t).unwrap();
    let w = witness(&bad, &run);
    let err = String::from_utf8_lossy(&w.stderr);
    assert_eq!(w.status.code(), Some(1), "{err}");
    assert!(err.contains("a script from user text ran"), "{err}");

    let bad = dir.join("tampered-run");
    copy_dir(&run, &bad);
    let p = bad.join("report.html");
    let t = std::fs::read_to_string(&p).unwrap().replacen(
        "</body>",
        "<img src=\"http://127.0.0.1:9/x.png\"></body>",
        1,
    );
    std::fs::write(&p, t).unwrap();
    let w = witness(&camp, &bad);
    let err = String::from_utf8_lossy(&w.stderr);
    assert_eq!(w.status.code(), Some(1), "{err}");
    assert!(
        err.contains("run report.html: ")
            && (err.contains("left file://") || err.contains("SEVERE")),
        "{err}"
    );
}
