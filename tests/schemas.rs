//! `schemas/*.json` and the Arrow schemas built in `src/artifact/schema.rs` say the same thing, column by column.

use gas_etl::artifact::schema::{self, Elem, ExtraColumn, type_name};

fn json(id: &str) -> serde_json::Value {
    let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("schemas")
        .join(format!("{id}.json"));
    serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap()
}

/// Compare, replacing the width letters of the JSON (D, A, Q, …) by the widths used here.
fn same(id: &str, arrow: &arrow_schema::Schema, widths: &[(&str, usize)]) {
    let doc = json(id);
    assert_eq!(doc["id"], id);
    let cols = doc["columns"].as_array().unwrap();
    let fields = arrow.fields();
    let mut fi = 0;
    for c in cols {
        let name = c["name"].as_str().unwrap();
        let Some(f) = fields.get(fi).filter(|f| f.name() == name) else {
            assert!(
                !c["required"].as_bool().unwrap(),
                "{id}: required column {name} missing from the Arrow schema"
            );
            continue;
        };
        let mut ty = c["type"].as_str().unwrap().to_string();
        for (letter, w) in widths {
            ty = ty.replace(&format!(", {letter}>"), &format!(", {w}>"));
        }
        assert_eq!(type_name(f.data_type()), ty, "{id}: column {name}");
        assert_eq!(
            f.is_nullable(),
            c["nullable"].as_bool().unwrap(),
            "{id}: nullability of {name}"
        );
        fi += 1;
    }
    assert_eq!(
        fi,
        fields.len(),
        "{id}: the Arrow schema has columns the JSON does not document"
    );
}

#[test]
fn every_table_matches_its_json_schema() {
    let extras = [
        ExtraColumn {
            name: "qpos".into(),
            elem: Elem::F32,
            width: 5,
        },
        ExtraColumn {
            name: "qvel".into(),
            elem: Elem::F32,
            width: 6,
        },
        ExtraColumn {
            name: "button_states".into(),
            elem: Elem::I64,
            width: 2,
        },
    ];
    let w = [("D", 3), ("A", 4), ("Q", 5), ("V", 6), ("B", 2), ("O", 7)];
    same(
        "transitions.v1",
        &schema::transitions(Elem::F32, 3, 4, &extras, true),
        &w,
    );
    same(
        "transitions.v1",
        &schema::transitions(Elem::F32, 3, 4, &[], false),
        &w,
    );
    same("embeddings.v1", &schema::embeddings(3), &w);
    same("te.v1", &schema::te(), &w);
    same("nodes.v2", &schema::nodes(3, None, false), &w);
    same("nodes.v2", &schema::nodes(3, Some(7), true), &w);
    same("nodes.v2", &schema::nodes(3, None, true), &w);
    same("members.v1", &schema::members(), &w);
    same("edges.v1", &schema::edges(), &w);
    same("paths.v1", &schema::paths(), &w);
    same("eval.v2", &schema::eval(), &w);
    same("trajectories.v5", &schema::trajectories(), &w);
    same("tdr_metrics.v2", &schema::tdr_metrics(), &w);
    same("policy_metrics.v1", &schema::policy_metrics(), &w);
    same("sweep_results.v1", &schema::sweep_results(&[]), &w);
}
