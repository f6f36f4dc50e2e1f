#!/usr/bin/env python3
"""Reads a JUnit XML file with junitparser (the reader CI tools' plugins are tested against)
and prints what it found as JSON: per suite its name, counts, timestamp, hostname and
properties, and per test case its name, class name, time and results (Failure, Error, Skipped:
type, message, text).

    junit_witness.py junit.xml
"""
import json
import sys

from junitparser import JUnitXml


def main():
    xml = JUnitXml.fromfile(sys.argv[1])
    suites = []
    for s in xml:
        cases = []
        for c in s:
            cases.append({
                "name": c.name,
                "classname": c.classname,
                "time": c.time,
                "results": [
                    {"kind": type(r).__name__, "type": r.type, "message": r.message, "text": r.text}
                    for r in c.result
                ],
                "system_out": c.system_out,
            })
        suites.append({
            "name": s.name,
            "tests": s.tests,
            "failures": s.failures,
            "errors": s.errors,
            "timestamp": s.timestamp,
            "hostname": s.hostname,
            "properties": {p.name: p.value for p in s.properties()},
            "cases": cases,
        })
    print(json.dumps({"suites": suites}))


if __name__ == "__main__":
    main()
