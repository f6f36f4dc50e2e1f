#!/usr/bin/env python3
"""Validates JSON documents the rig wrote against its JSON Schemas, with the `jsonschema`
library (draft 2020-12), independently of the Rust types the schemas were generated from.

    schema_witness.py SCHEMA.json DOC.json [DOC.json ...]
    schema_witness.py --lines SCHEMA.json DOC.jsonl     each line a document

Prints one JSON object: per file the documents checked and the first errors (path and
message); exit status 1 if any document does not validate.
"""
import argparse
import json
import sys

from jsonschema import Draft202012Validator


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--lines", action="store_true")
    ap.add_argument("schema")
    ap.add_argument("docs", nargs="+")
    a = ap.parse_args()
    with open(a.schema) as f:
        schema = json.load(f)
    Draft202012Validator.check_schema(schema)
    v = Draft202012Validator(schema)
    out, bad = {}, 0
    for path in a.docs:
        with open(path) as f:
            docs = [json.loads(l) for l in f if l.strip()] if a.lines else [json.load(f)]
        errors = []
        for i, d in enumerate(docs):
            for e in v.iter_errors(d):
                if len(errors) < 10:
                    where = "/".join(str(p) for p in e.absolute_path)
                    errors.append(f"document {i}: /{where}: {e.message[:300]}")
        bad += len(errors)
        out[path] = {"documents": len(docs), "errors": errors}
    print(json.dumps(out))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
