#!/usr/bin/env python3
"""Opens a campaign folder's and a run folder's report.html in headless Chromium (Selenium,
Debian's chromium and chromium-driver) from file:// and checks them as a reader would use them.

    html_witness.py --campaign DIR --run DIR --filter TEXT --sort-param KEY --hostile NAME

Both pages: no console message of level SEVERE or WARNING, no request to anything but file://
(the DevTools network log and the page's own resource entries), no script run from user text
(`window.__xss` stays undefined, no dialog opened).

Campaign page (expected values read from campaign.json): failing cases (failed, not valid, not
run) come first; a click on the header of the numeric parameter KEY orders the rows by it as
numbers (ascending, then descending on a second click) and changes the order; typing TEXT in the
filter shows exactly the cases whose name contains it; the result selector shows the passed or
the failing ones only; the case named NAME is shown literally; each artefact link resolves to a
file on disk; each failing case whose folder kept timeseries.svg has its plot embedded.

Run page (expected values read from report.json): the verdict, one row per expectation, the
time-series plot inline as SVG, the scenario's name shown literally, links to existing files.

Prints what it saw as JSON on standard output; exits 1 on the first failed check, 2 if Chromium
cannot be started (never a skip).
"""
import argparse
import json
import os
import pathlib
import shutil
import sys
import tempfile
import urllib.parse

from selenium import webdriver
from selenium.common.exceptions import NoAlertPresentException, WebDriverException
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import Select, WebDriverWait


class CheckFailed(Exception):
    pass


def check(cond, what):
    if not cond:
        raise CheckFailed(what)


def start_browser(profile_dir):
    binary = os.environ.get("IFOC_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    driver_path = (os.environ.get("IFOC_CHROMEDRIVER") or shutil.which("chromedriver")
                   or "/usr/bin/chromedriver")
    o = webdriver.ChromeOptions()
    o.binary_location = binary
    for a in ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--no-first-run", "--disable-extensions", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", f"--user-data-dir={profile_dir}"]:
        o.add_argument(a)
    o.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    # The driver's path given: Selenium Manager (which would download one) is not used.
    return webdriver.Chrome(service=Service(driver_path), options=o)


def open_page(d, path):
    url = pathlib.Path(path).resolve().as_uri()
    d.get_log("performance")  # what came before (the browser's start) is not the page's
    d.get(url)
    WebDriverWait(d, 30).until(lambda d: d.execute_script("return document.readyState") == "complete")
    return url


def no_dialog(d):
    try:
        a = d.switch_to.alert
        text = a.text
        a.dismiss()
        raise CheckFailed(f"a dialog was opened by the page: {text!r}")
    except NoAlertPresentException:
        pass


def page_hygiene(d, label):
    """Console, requests and injected scripts, after everything on the page was used."""
    no_dialog(d)
    check(d.execute_script("return typeof window.__xss") == "undefined",
          f"{label}: a script from user text ran (window.__xss = {d.execute_script('return window.__xss')!r})")
    logs = d.get_log("browser")
    bad = [e for e in logs if e.get("level") in ("SEVERE", "WARNING")]
    check(not bad, f"{label}: console messages of level SEVERE/WARNING: {bad}")
    urls = []
    for e in d.get_log("performance"):
        m = json.loads(e["message"])["message"]
        # Requests of the page's documents (the browser's own, such as its new-tab page made
        # at start-up, are not the page's).
        if m.get("method") == "Network.requestWillBeSent" and \
                m["params"].get("documentURL", "").startswith("file://"):
            urls.append(m["params"]["request"]["url"])
    entries = d.execute_script(
        "return performance.getEntries().filter(e => e.name && (e.entryType === 'resource' || e.entryType === 'navigation')).map(e => e.name)")
    for u in urls + entries:
        check(u.startswith("file://") or u.startswith("data:") or u.startswith("about:"),
              f"{label}: a request left file://: {u}")
    check(any(u.startswith("file://") for u in urls),
          f"{label}: the network log saw no request at all (the check would be blind): {urls}")
    return {"console": len(logs), "requests": urls, "resource_entries": entries}


def rows(d):
    return d.execute_script("""
        return Array.from(document.querySelectorAll('#cases tbody tr')).map(tr => {
          const cell = k => { const td = tr.querySelector('td[data-key="' + k + '"]'); return td ? td.textContent : null; };
          return { status: tr.dataset.status, index: Number(tr.dataset.index), name: cell('name'),
                   cells: Object.fromEntries(Array.from(tr.cells).map(td => [td.dataset.key, td.textContent])),
                   links: Array.from(tr.querySelectorAll('td[data-key="files"] a')).map(a => ({text: a.textContent, href: a.href})) };
        });""")


def number(text):
    return None if text in ("–", "", None) else float(text)


def file_of(href):
    u = urllib.parse.urlparse(href)
    check(u.scheme == "file", f"artefact link not a file: {href}")
    return pathlib.Path(urllib.parse.unquote(u.path))


def campaign_checks(d, folder, filter_text, sort_param, hostile):
    folder = pathlib.Path(folder)
    summary = json.loads((folder / "campaign.json").read_text())
    expected = {r["case"]["name"]: r for r in summary["results"]}
    names = list(expected) + list(summary["not_run"])
    n_failing = summary["cases"] - summary["passed"]
    open_page(d, folder / "report.html")
    seen = {}

    # The title and the verdict, user text literal.
    h1 = d.find_element(By.TAG_NAME, "h1")
    check(h1.text == f"campaign {summary['name']}", f"title shows {h1.text!r}, not the campaign's name literally")
    check(not h1.find_elements(By.XPATH, "./*"), "markup in the campaign's name became elements")
    verdict = d.find_element(By.ID, "verdict").get_attribute("data-verdict")
    want = ("aborted" if summary["aborted"] else "interrupted" if summary["interrupted"]
            else "passed" if n_failing == 0 else "failed")
    check(verdict == want, f"verdict {verdict}, expected {want}")
    seen["verdict"] = verdict

    r0 = rows(d)
    check(len(r0) == len(names), f"{len(r0)} rows shown, the campaign has {len(names)} cases")
    statuses = [r["status"] for r in r0]
    k = sum(1 for s in statuses if s != "pass")
    check(k == n_failing, f"{k} rows not passed, campaign.json says {n_failing}")
    check(all(s != "pass" for s in statuses[:k]) and all(s == "pass" for s in statuses[k:]),
          f"failing cases are not first: {statuses}")
    for r in r0:
        if r["name"] in expected:
            check((r["status"] == "pass") == expected[r["name"]]["passed"],
                  f"{r['name']!r}: shown {r['status']}, campaign.json passed={expected[r['name']]['passed']}")
    seen["initial_order"] = [r["name"] for r in r0]
    seen["initial_status"] = statuses

    # The hostile name, as text.
    check(hostile in [r["name"] for r in r0], f"the case named {hostile!r} is not shown literally")
    check(not d.find_elements(By.CSS_SELECTOR, "#cases tbody img, #cases tbody script, #cases tbody b"),
          "user text became elements in the table")

    # Artefacts: every link resolves to a file; failing kept cases have their plot embedded.
    for r in r0:
        for a in r["links"]:
            if a["text"].startswith("plot"):
                frag = urllib.parse.urlparse(a["href"]).fragment
                check(d.execute_script("return !!document.querySelector('#' + CSS.escape(arguments[0]) + ' svg')", frag),
                      f"{r['name']!r}: plot link to #{frag}, which holds no SVG")
                continue
            p = file_of(a["href"])
            check(p.is_file(), f"{r['name']!r}: link {a['href']} is no file")
            check(p.resolve().is_relative_to((folder / "cases").resolve()), f"link outside cases/: {p}")
        if r["status"] != "pass" and r["name"] in expected:
            case_dir = folder / "cases" / expected[r["name"]]["case"]["folder"]
            texts = [a["text"] for a in r["links"]]
            check("report.json" in texts and "summary.md" in texts, f"{r['name']!r}: links {texts}")
            if (case_dir / "timeseries.svg").exists():
                check("timeseries.svg" in texts and "trace.csv" in texts,
                      f"{r['name']!r} kept its plot and trace, links {texts}")
                check(any(t.startswith("plot") for t in texts), f"{r['name']!r}: plot not embedded ({texts})")
    seen["embedded_plots"] = d.execute_script("return document.querySelectorAll('details.plot svg').length")

    # Sort by a numeric parameter: ascending as numbers, missing values last, then descending.
    key = f"param:{sort_param}"
    th = d.find_element(By.CSS_SELECTOR, f'#cases th[data-key="{key}"]')
    check(th.get_attribute("data-type") == "number", f"{sort_param} column is not numeric")
    th.click()
    r1 = rows(d)
    vals = [number(r["cells"][key]) for r in r1]
    present = [v for v in vals if v is not None]
    check(present == sorted(present), f"ascending by {sort_param}: {vals}")
    check(all(v is None for v in vals[len(present):]), f"missing values not last: {vals}")
    check([r["name"] for r in r1] != seen["initial_order"], "a click on the header did not change the order")
    check(th.get_attribute("aria-sort") == "ascending", "header not marked ascending")
    seen["sorted_ascending"] = [r["cells"][key] for r in r1]
    th.click()
    r2 = rows(d)
    vals = [number(r["cells"][key]) for r in r2]
    present = [v for v in vals if v is not None]
    check(present == sorted(present, reverse=True), f"descending by {sort_param}: {vals}")
    seen["sorted_descending"] = [r["cells"][key] for r in r2]

    # The filter box: exactly the names containing the text.
    box = d.find_element(By.ID, "filter")
    box.send_keys(filter_text)
    r3 = rows(d)
    want_names = sorted(n for n in names if filter_text.lower() in n.lower())
    check(0 < len(want_names) < len(names), f"filter {filter_text!r} should match some cases, not all: {want_names}")
    check(sorted(r["name"] for r in r3) == want_names, f"filter {filter_text!r}: shown {[r['name'] for r in r3]}, expected {want_names}")
    seen["filtered"] = [r["name"] for r in r3]
    box.clear()
    d.execute_script("arguments[0].dispatchEvent(new Event('input'))", box)
    check(len(rows(d)) == len(names), "clearing the filter does not show every case again")

    # The result selector.
    sel = Select(d.find_element(By.ID, "result"))
    sel.select_by_value("pass")
    r4 = rows(d)
    check(len(r4) == summary["passed"] and all(r["status"] == "pass" for r in r4),
          f"passed only: {[(r['name'], r['status']) for r in r4]}")
    sel.select_by_value("failing")
    r5 = rows(d)
    check(len(r5) == n_failing and all(r["status"] != "pass" for r in r5),
          f"failing only: {[(r['name'], r['status']) for r in r5]}")
    seen["passed_shown"] = len(r4)
    seen["failing_shown"] = len(r5)
    seen["page"] = page_hygiene(d, "campaign report.html")
    return seen


def run_checks(d, folder):
    folder = pathlib.Path(folder)
    report = json.loads((folder / "report.json").read_text())
    open_page(d, folder / "report.html")
    seen = {}
    verdict = d.find_element(By.ID, "verdict").get_attribute("data-verdict")
    valid = report["validity"]["complete"] and report["validity"]["diverged"] is None
    want = "invalid" if not valid else "passed" if report["passed"] else "failed"
    check(verdict == want, f"run verdict {verdict}, expected {want}")
    seen["verdict"] = verdict
    h1 = d.find_element(By.TAG_NAME, "h1")
    name = report["scenario"]["name"]
    check(h1.text == f"{name} ({report['mode']})", f"title {h1.text!r}, not the scenario's name literally")
    check(not h1.find_elements(By.XPATH, "./*"), "markup in the scenario's name became elements")
    n = len(d.find_elements(By.CSS_SELECTOR, "#expectations tr[data-pass]"))
    check(n == len(report["expectations"]), f"{n} expectation rows, report.json has {len(report['expectations'])}")
    check(d.execute_script("return !!document.querySelector('#plot > svg')"), "no inline SVG plot")
    for p in d.execute_script("return Array.from(document.querySelectorAll('.links a')).map(a => a.href)"):
        check(file_of(p).is_file(), f"link {p} is no file")
    seen["links"] = d.execute_script("return Array.from(document.querySelectorAll('.links a')).map(a => a.textContent)")
    seen["expectations"] = n
    seen["page"] = page_hygiene(d, "run report.html")
    return seen


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", required=True)
    ap.add_argument("--run", required=True)
    ap.add_argument("--filter", required=True)
    ap.add_argument("--sort-param", required=True)
    ap.add_argument("--hostile", required=True)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="ifoc-html-witness-") as profile:
        try:
            d = start_browser(profile)
        except WebDriverException as e:
            print(f"html_witness: cannot start headless Chromium: {e}", file=sys.stderr)
            sys.exit(2)
        try:
            out = {"browser": d.capabilities.get("browserVersion"),
                   "campaign": campaign_checks(d, a.campaign, a.filter, a.sort_param, a.hostile),
                   "run": run_checks(d, a.run)}
        except CheckFailed as e:
            print(f"html_witness: {e}", file=sys.stderr)
            sys.exit(1)
        finally:
            d.quit()
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
