//! The documentation's table of the scenario's fields (docs/model.md) against the code: every
//! field of a scenario has its row, no row names another, and each row's paper-64 value is the
//! embedded preset's.

use protocol::Scenario;
use serde_json::Value;

/// The rows of model.md's field table: (field, the paper-64 column).
fn rows() -> Vec<(String, String)> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/model.md");
    let text = std::fs::read_to_string(path).unwrap();
    text.lines()
        .filter_map(|l| {
            // Cells between the pipes that are not escaped (`\|` within a formula).
            let l = l.replace("\\|", "");
            let cells: Vec<&str> = l
                .trim()
                .strip_prefix('|')?
                .strip_suffix('|')?
                .split('|')
                .collect();
            let field = cells.first()?.trim().strip_prefix('`')?.strip_suffix('`')?;
            Some((field.to_string(), cells.last()?.trim().to_string()))
        })
        .collect()
}

#[test]
fn every_scenario_field_has_its_row_with_the_presets_value() {
    let rows = rows();
    let documented: Vec<&str> = rows.iter().map(|(f, _)| f.as_str()).collect();
    let fields: Vec<&str> = Scenario::field_names().iter().map(String::as_str).collect();
    let mut a = documented.clone();
    let mut b = fields.clone();
    a.sort_unstable();
    b.sort_unstable();
    assert_eq!(a, b, "the table's fields against the scenario's");

    let preset = serde_json::to_value(Scenario::preset("paper-64").unwrap()).unwrap();
    for (field, shown) in &rows {
        let value = preset.get(field.as_str());
        let matches = match (shown.as_str(), value) {
            ("absent", v) => v.is_none_or(Value::is_null),
            (s, Some(Value::String(v))) => {
                s.strip_prefix('`').and_then(|s| s.strip_suffix('`')) == Some(v)
            }
            (s, Some(Value::Bool(v))) => s.parse::<bool>().ok() == Some(*v),
            (s, Some(Value::Number(v))) => s.parse::<f64>().ok() == v.as_f64(),
            _ => false,
        };
        assert!(
            matches,
            "model.md shows {field} = {shown}; paper-64 has {value:?}"
        );
    }
}
