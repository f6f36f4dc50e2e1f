//! JSON Schemas (draft 2020-12) of every JSON document the rig writes, generated from the types
//! it serializes them from (`schemars`): `rig schema` prints or writes them, `docs/schemas/`
//! holds them as shipped, and the tests validate real outputs against them with an independent
//! validator (Python's `jsonschema`).

use schemars::{JsonSchema, Schema, SchemaGenerator};
use serde_json::{json, Value};

/// One document the rig writes, and its schema.
pub struct Doc {
    /// The schema's name: the file `docs/schemas/<name>.schema.json`.
    pub name: &'static str,
    /// Where the rig writes such a document.
    pub written_by: &'static str,
    /// The schema.
    pub schema: Schema,
}

fn root<T: JsonSchema>(name: &str, written_by: &str) -> Schema {
    let mut g = SchemaGenerator::default();
    let mut s = g.root_schema_for::<T>();
    annotate(&mut s, name, written_by);
    s
}

fn annotate(s: &mut Schema, name: &str, written_by: &str) {
    if let Some(o) = s.as_object_mut() {
        o.insert(
            "$id".into(),
            json!(format!(
                "https://ifoc-rig.invalid/schemas/{name}.schema.json"
            )),
        );
        let title = o
            .get("title")
            .and_then(Value::as_str)
            .unwrap_or(name)
            .to_string();
        o.insert("title".into(), json!(title));
        o.insert("$comment".into(), json!(format!("written by {written_by}")));
    }
}

/// The run report: its `extra` is the in-process run's figures or the bus run's, whichever
/// mode wrote it.
fn run_report() -> Schema {
    let mut g = SchemaGenerator::default();
    let mut s = g.root_schema_for::<crate::experiment::checks::RunReport>();
    let sim = g.subschema_for::<crate::cli::run_folder::SimFigures>();
    let bus = g.subschema_for::<crate::realtime::supervise::BusRunFigures>();
    let defs = g.take_definitions(true);
    if let Some(o) = s.as_object_mut() {
        if let Some(Value::Object(d)) = o.get_mut("$defs") {
            for (k, v) in defs {
                d.entry(k).or_insert(v);
            }
        }
        if let Some(extra) = o
            .get_mut("properties")
            .and_then(|p| p.get_mut("extra"))
            .and_then(Value::as_object_mut)
        {
            let description = extra.get("description").cloned();
            extra.clear();
            if let Some(d) = description {
                extra.insert("description".into(), d);
            }
            extra.insert(
                "anyOf".into(),
                json!([sim.as_value().clone(), bus.as_value().clone()]),
            );
        }
    }
    annotate(
        &mut s,
        "report",
        "`rig sim` and `rig run` (report.json, and `--json`); each campaign case's report.json",
    );
    s
}

/// Every document, in a fixed order.
pub fn all() -> Vec<Doc> {
    use crate::experiment::nodes::{ControllerSetup, PlantSetup};
    let doc = |name, written_by, schema| Doc {
        name,
        written_by,
        schema,
    };
    vec![
        doc(
            "report",
            "`rig sim`, `rig run`: report.json (and `--json`)",
            run_report(),
        ),
        doc(
            "campaign",
            "`rig campaign`: campaign.json (and `--json`)",
            root::<crate::cli::campaign::CampaignFile>(
                "campaign",
                "`rig campaign`: campaign.json (and `--json`)",
            ),
        ),
        doc(
            "manifest",
            "`rig campaign`, `rig campaign merge`: manifest.json",
            root::<crate::cli::campaign::Manifest>(
                "manifest",
                "`rig campaign`, `rig campaign merge`: manifest.json",
            ),
        ),
        doc(
            "case-list",
            "`rig campaign list --json`: each line",
            root::<crate::cli::campaign::ListedCase>(
                "case-list",
                "`rig campaign list --json`: each line",
            ),
        ),
        doc(
            "case",
            "`rig campaign`: each line of results.jsonl",
            root::<crate::cli::campaign::CaseSummary>(
                "case",
                "`rig campaign`: each line of results.jsonl",
            ),
        ),
        doc(
            "prediction",
            "`rig predict --json`",
            root::<ifoc_theory::Prediction>("prediction", "`rig predict --json`"),
        ),
        doc(
            "plant-setup",
            "`rig resolve`, `rig run`: plant.json (what the plant process is given)",
            root::<PlantSetup>(
                "plant-setup",
                "`rig resolve`, `rig run`: plant.json (what the plant process is given)",
            ),
        ),
        doc(
            "controller-setup",
            "`rig resolve`, `rig run`: controller.json (what the controller process is given)",
            root::<ControllerSetup>(
                "controller-setup",
                "`rig resolve`, `rig run`: controller.json (what the controller process is given)",
            ),
        ),
        doc(
            "node-summary",
            "the `plant` and `controller` processes: their last line on standard output",
            root::<crate::realtime::node_process::NodeSummary>(
                "node-summary",
                "the `plant` and `controller` processes: their last line on standard output",
            ),
        ),
        doc(
            "sweep",
            "`rig sweep --json`",
            root::<crate::experiment::sweep::SweepReport>("sweep", "`rig sweep --json`"),
        ),
        doc(
            "bench-check",
            "`rig bench check --json`",
            root::<crate::realtime::device::CheckReport>("bench-check", "`rig bench check --json`"),
        ),
        doc(
            "bench-hold",
            "`rig bench hold --json`",
            root::<crate::realtime::device::HoldReport>("bench-hold", "`rig bench hold --json`"),
        ),
    ]
}

/// The schema named `name`, pretty-printed with a final newline (as `docs/schemas/` holds it).
pub fn text(doc: &Doc) -> String {
    let mut t = serde_json::to_string_pretty(doc.schema.as_value()).expect("a schema serializes");
    t.push('\n');
    t
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped schemas are the generated ones: a type that changes changes its schema in
    /// `docs/schemas/` in the same commit (`rig schema --out docs/schemas` writes them).
    #[test]
    fn the_shipped_schemas_are_the_generated_ones() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/schemas");
        for d in all() {
            let path = dir.join(format!("{}.schema.json", d.name));
            let shipped = std::fs::read_to_string(&path)
                .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            assert!(
                shipped == text(&d),
                "{} is not the generated schema: run `rig schema --out docs/schemas`",
                path.display()
            );
        }
    }

    /// Every schema is a draft 2020-12 document of an object, and a report's `extra` is one of
    /// the two modes' figures, not free-form.
    #[test]
    fn every_schema_describes_an_object() {
        for d in all() {
            let v = d.schema.as_value();
            assert_eq!(
                v["$schema"], "https://json-schema.org/draft/2020-12/schema",
                "{}",
                d.name
            );
            assert_eq!(v["type"], "object", "{}", d.name);
        }
        let r = run_report();
        let extra = &r.as_value()["properties"]["extra"];
        assert_eq!(extra["anyOf"].as_array().map(Vec::len), Some(2), "{extra}");
    }
}
