//! The documentation against the code: every field of a scenario has its row in docs/model.md's
//! table, no row names another, and each row's paper-64 value is the embedded preset's; every
//! key of a run's summary.json is named in docs/outputs.md.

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

/// Whether `word` stands in `text` as a word of its own (not inside a longer name).
fn names(text: &str, word: &str) -> bool {
    let part = |c: char| c.is_ascii_alphanumeric() || c == '_';
    text.match_indices(word).any(|(at, _)| {
        let before = text[..at].chars().next_back();
        let after = text[at + word.len()..].chars().next();
        !before.is_some_and(part) && !after.is_some_and(part)
    })
}

/// Every key of `value` and below (but not the keys of maps keyed by a robot's or a host's
/// index), with the path it was found at.
fn keys(value: &Value, path: &str, out: &mut Vec<(String, String)>) {
    match value {
        Value::Object(map) => {
            for (k, v) in map {
                if k.parse::<u64>().is_err() {
                    out.push((k.clone(), path.to_string()));
                }
                keys(v, &format!("{path}.{k}"), out);
            }
        }
        Value::Array(items) => items
            .iter()
            .for_each(|v| keys(v, &format!("{path}[]"), out)),
        _ => {}
    }
}

#[test]
fn every_key_of_a_runs_summary_is_described_in_outputs_md() {
    let dir = tempfile::tempdir().unwrap();
    let args = ["-n", "8", "--set", "obstacle_offset=16", "--duration", "40"];
    let mut summary = tests::in_process(dir.path(), &args);
    // The scenario's fields are model.md's table (the test above).
    summary.as_object_mut().unwrap().remove("scenario");
    let guarded = &summary["modes"]["guarded"];
    assert!(
        guarded["energy"]["tanks"].is_object(),
        "guarded mode has tanks"
    );
    assert!(summary["comparison"]["barycenter_deviation"].is_object());
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/outputs.md");
    let doc = std::fs::read_to_string(path).unwrap();
    let mut found = Vec::new();
    keys(&summary, "", &mut found);
    let missing: Vec<_> = found.iter().filter(|(k, _)| !names(&doc, k)).collect();
    assert!(
        missing.is_empty(),
        "outputs.md does not name these keys: {missing:?}"
    );

    // And the CSV files' columns are the ones the page gives, in order.
    let flat = doc.replace('\n', " ");
    for file in ["trajectory.csv", "contacts.csv", "energy.csv"] {
        let text = std::fs::read_to_string(dir.path().join("tunable").join(file)).unwrap();
        let header = text.lines().next().unwrap();
        assert!(
            flat.contains(&format!("`<mode>/{file}` (`{header}`)")),
            "outputs.md does not give {file}'s columns as {header}"
        );
    }
}
