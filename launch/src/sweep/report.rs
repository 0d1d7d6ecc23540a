//! report.md of a study: what was swept, the figures, a table aggregated over seeds, and the
//! cases where the paper's qualitative claims fail.

use super::aggregate::{Claims, DEVIATION_MAX_PCT, RATIO_MIN, Spread, groups};
use super::{SweepError, SweepFile};
use std::fmt::Write;
use std::path::{Path, PathBuf};

fn spread(s: Option<Spread>, fmt: fn(f64) -> String) -> String {
    s.map_or("-".into(), |s| {
        format!("{} [{} – {}]", fmt(s.median), fmt(s.q1), fmt(s.q3))
    })
}

fn sci(v: f64) -> String {
    format!("{v:.2e}")
}

fn fixed(v: f64) -> String {
    format!("{v:.3}")
}

/// Writes `dir/report.md`; returns its path.
pub fn write(f: &SweepFile, dir: &Path) -> Result<PathBuf, SweepError> {
    let path = dir.join("report.md");
    std::fs::write(&path, markdown(f, dir)).map_err(|source| SweepError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok(path)
}

fn markdown(f: &SweepFile, dir: &Path) -> String {
    let mut md = heading(f);
    md.push_str("## Figures\n\n");
    md.push_str(&figures(dir));
    md.push_str("## Over seeds: median [interquartile range]\n\n");
    md.push_str(&table(f));
    let _ = writeln!(
        md,
        "\n## Where the paper's claims fail\n\nA row fails a claim when its cost ratio nominal / mode is below {RATIO_MIN}, its barycentre deviation reaches {DEVIATION_MAX_PCT} %, two robots or a robot and the obstacle come closer than δ_s, or its passivity slack is below 0 by more than the ledger's residual.\n"
    );
    md.push_str(&failures(f));
    md
}

/// The title, the modes, the base scenario and the axes.
fn heading(f: &SweepFile) -> String {
    let s = &f.base_scenario;
    let mut md = String::new();
    let _ = writeln!(md, "# Study over {}: {} cases\n", s.name, f.cases);
    let modes: Vec<&str> = f.study.modes.iter().map(|m| m.as_str()).collect();
    let _ = writeln!(md, "Modes: {}. Base: {}.\n", modes.join(", "), base_line(f));
    for a in &f.study.axes {
        let _ = writeln!(md, "- `{}` ∈ {{{}}}", a.field, a.values.join(", "));
    }
    md.push_str("\nEach case runs in process; `sweep.csv` gives every row and the `launch run` line that reproduces it.\n\n");
    md
}

/// Every PNG of `dir/figures`, in the order of their names.
fn figures(dir: &Path) -> String {
    let mut md = String::new();
    if let Ok(entries) = std::fs::read_dir(dir.join("figures")) {
        let mut pngs: Vec<PathBuf> = entries
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "png"))
            .collect();
        pngs.sort();
        for p in pngs {
            let rel = p.strip_prefix(dir).unwrap_or(&p);
            let _ = writeln!(md, "![{0}]({0})\n", rel.display());
        }
    }
    md
}

/// One row per group of cases that differ only by seed.
fn table(f: &SweepFile) -> String {
    let mut md = String::new();
    let axes: Vec<&str> = (f.study.axes.iter())
        .map(|a| a.field.as_str())
        .filter(|a| *a != "seed")
        .collect();
    let mut head = axes.iter().map(|a| format!("`{a}`")).collect::<Vec<_>>();
    head.extend(
        [
            "mode",
            "runs",
            "cost ratio nominal / mode",
            "barycentre deviation %",
            "min distance",
            "passivity slack min",
            "runs failing a claim",
        ]
        .map(String::from),
    );
    let _ = writeln!(md, "| {} |", head.join(" | "));
    let _ = writeln!(md, "|{}", " --- |".repeat(head.len()));
    for g in groups(&f.rows) {
        let mut cells: Vec<String> = g.values.iter().map(|(_, v)| v.clone()).collect();
        cells.extend([
            g.mode.as_str().to_string(),
            g.rows.len().to_string(),
            spread(g.ratio(), sci),
            spread(g.deviation(), fixed),
            g.min_distance().map_or("-".into(), fixed),
            g.slack_min().map_or("-".into(), sci),
            g.failures().to_string(),
        ]);
        let _ = writeln!(md, "| {} |", cells.join(" | "));
    }
    md
}

/// Each row that fails a claim, with the claims it fails; or that none does.
fn failures(f: &SweepFile) -> String {
    let mut md = String::new();
    for r in &f.rows {
        let failed = Claims::failed(r);
        if failed.is_empty() {
            continue;
        }
        let values: Vec<String> = r.axes.iter().map(|(k, v)| format!("{k}={v}")).collect();
        let what: Vec<String> = failed
            .iter()
            .map(|(c, v)| format!("{} ({v})", c.describe()))
            .collect();
        let _ = writeln!(
            md,
            "- case {} ({}), {}: {}",
            r.case,
            values.join(" "),
            r.mode,
            what.join("; ")
        );
    }
    if md.is_empty() {
        md.push_str("None: every row holds every claim.\n");
    }
    md
}

fn base_line(f: &SweepFile) -> String {
    let b = &f.study.base;
    let mut parts = vec![format!("preset {}", b.preset)];
    if let Some(p) = &b.scenario {
        parts.push(format!("scenario {}", p.display()));
    }
    parts.extend(b.sets.iter().map(|s| format!("`{s}`")));
    if let Some(d) = b.duration {
        parts.push(format!("{d} s"));
    }
    parts.join(", ")
}
