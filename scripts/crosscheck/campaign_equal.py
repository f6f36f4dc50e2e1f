#!/usr/bin/env python3
"""Two campaign folders hold the same results: campaign.json, results.jsonl, the table of
summary.md, junit.xml and the case folders' files, but for what differs between two runs of the
same cases (wall times, start times, peak memory, hosts, and the folder's own path in the JUnit
attachments). Used to check that a merge of shards equals the campaign run whole.

Usage: campaign_equal.py A B   (exit 0 if equal, 1 with the first differences otherwise)
"""
import json
import os
import re
import sys
import xml.etree.ElementTree as ET


def campaign(d):
    with open(os.path.join(d, "campaign.json")) as f:
        c = json.load(f)
    for k in ("wall_s", "cases_per_s", "peak_rss_bytes"):
        c.pop(k, None)
    for r in c["results"]:
        r.pop("wall_s", None)
        r.pop("started", None)
    return c


def results(d):
    out = []
    with open(os.path.join(d, "results.jsonl")) as f:
        for line in f:
            r = json.loads(line)
            r.pop("wall_s", None)
            r.pop("started", None)
            out.append(r)
    return out


def table(d):
    with open(os.path.join(d, "summary.md")) as f:
        return [l for l in f.read().splitlines() if l.startswith("| ")]


def junit(d):
    root = ET.parse(os.path.join(d, "junit.xml")).getroot()
    prefix = d.rstrip("/") + "/"

    def norm(e):
        attrs = {k: v for k, v in e.attrib.items() if k not in ("time", "timestamp", "hostname")}
        text = (e.text or "").replace(prefix, "DIR/")
        return (e.tag, sorted(attrs.items()), text.strip(), [norm(c) for c in e])

    return norm(root)


def files(d):
    base = os.path.join(d, "cases")
    out = []
    for root, _, names in os.walk(base):
        for n in names:
            out.append(os.path.relpath(os.path.join(root, n), base))
    return sorted(out)


def main():
    a, b = sys.argv[1], sys.argv[2]
    bad = []
    for name, f in (("campaign.json", campaign), ("results.jsonl", results),
                    ("summary.md table", table), ("junit.xml", junit), ("case files", files)):
        x, y = f(a), f(b)
        if x != y:
            bad.append(name)
            xs = json.dumps(x, indent=1, sort_keys=True, default=str).splitlines()
            ys = json.dumps(y, indent=1, sort_keys=True, default=str).splitlines()
            for i, (p, q) in enumerate(zip(xs, ys)):
                if p != q:
                    print(f"{name}: first difference at line {i}:\n  {a}: {p}\n  {b}: {q}")
                    break
            else:
                print(f"{name}: {len(xs)} against {len(ys)} lines")
    c = campaign(a)
    if bad:
        print("NOT EQUAL: " + ", ".join(bad))
        return 1
    print(f"equal: {c['cases']} cases, {c['passed']} passed, "
          f"{len(files(a))} case files, junit.xml and summary.md alike")
    return 0


if __name__ == "__main__":
    sys.exit(main())
