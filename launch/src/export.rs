//! `launch export`: a run's recordings as an MCAP file for Foxglove. Each mode gets a 3-D scene
//! (`foxglove.SceneUpdate`, JSON with jsonschema: robots as spheres, the contact robots
//! highlighted, the obstacle with its δ_s and δ_d shells, edges within R as lines) and plottable
//! channels for α, cost, energy and the barycentre. The recording is replayed through the world,
//! so every figure is the run's own.

use agent::cost;
use mcap::records::MessageHeader;
use mcap::{WriteOptions, Writer};
use nalgebra::Vector3;
use protocol::Mode;
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;
use world::World;

/// Why an export failed.
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error(transparent)]
    RunLog(#[from] world::runlog::RunLogError),
    #[error("writing {path}: {reason}")]
    Mcap { path: String, reason: String },
    #[error("{0}: no recording (<mode>/run.log) found")]
    NoRecording(String),
}

const SCENE_SCHEMA: &str = include_str!("schemas/foxglove.SceneUpdate.json");

/// The plottable channels: topic suffix, schema name and the numeric fields of each message.
const SCALARS: &[(&str, &str, &[&str])] = &[
    (
        "alpha",
        "swarm.Alpha",
        &["t", "min", "max", "contact_robots", "contact_alpha"],
    ),
    ("cost", "swarm.Cost", &["t", "samples", "max", "mean"]),
    (
        "energy",
        "swarm.Energy",
        &[
            "t",
            "h_s",
            "supplied",
            "dissipated",
            "injected",
            "passivity_margin",
        ],
    ),
    ("barycenter", "swarm.Barycenter", &["t", "x", "y", "z"]),
];

fn scalar_schema(name: &str, fields: &[&str]) -> String {
    let props: serde_json::Map<String, Value> = fields
        .iter()
        .map(|f| (f.to_string(), json!({"type": "number"})))
        .collect();
    json!({"title": name, "type": "object", "properties": props}).to_string()
}

fn time(t: f64) -> Value {
    let ns = (t * 1e9).round() as u64;
    json!({"sec": ns / 1_000_000_000, "nsec": ns % 1_000_000_000})
}

fn v3(x: [f64; 3]) -> Value {
    json!({"x": x[0], "y": x[1], "z": x[2]})
}

fn sphere(at: [f64; 3], diameter: f64, rgba: [f64; 4]) -> Value {
    json!({
        "pose": {"position": v3(at), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
        "size": v3([diameter; 3]),
        "color": {"r": rgba[0], "g": rgba[1], "b": rgba[2], "a": rgba[3]},
    })
}

/// The scene of one tick.
fn scene(world: &World) -> Value {
    let s = world.scenario();
    let t = time(world.time());
    let mut robots = Vec::new();
    for (st, se) in world.states().iter().zip(world.sensed()) {
        let rgba = if se.contact() {
            [0.9, 0.1, 0.1, 1.0]
        } else {
            [0.2, 0.4, 0.9, 1.0]
        };
        robots.push(sphere(st.x, 2.0, rgba));
    }
    let mut points = Vec::new();
    let xs = world.states();
    for i in 0..xs.len() {
        for j in i + 1..xs.len() {
            if (Vector3::from(xs[i].x) - Vector3::from(xs[j].x)).norm() <= s.range {
                points.push(v3(xs[i].x));
                points.push(v3(xs[j].x));
            }
        }
    }
    let o = world.obstacle();
    let identity =
        json!({"position": v3([0.0; 3]), "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}});
    let entity = |id: &str, spheres: Vec<Value>, lines: Vec<Value>| {
        json!({"timestamp": t, "frame_id": "world", "id": id, "lifetime": {"sec": 0, "nsec": 0},
               "frame_locked": false, "spheres": spheres, "lines": lines})
    };
    json!({"deletions": [], "entities": [
        entity("robots", robots, vec![]),
        entity("edges", vec![], vec![json!({"type": 2, "pose": identity, "thickness": 0.15,
            "scale_invariant": false, "points": points,
            "color": {"r": 0.5, "g": 0.5, "b": 0.5, "a": 0.6}, "colors": [], "indices": []})]),
        entity("obstacle", vec![
            sphere(o, 1.0, [0.1, 0.1, 0.1, 1.0]),
            sphere(o, 2.0 * s.delta_s, [0.9, 0.2, 0.2, 0.25]),
            sphere(o, 2.0 * s.delta_d, [0.9, 0.6, 0.2, 0.12]),
        ], vec![]),
    ]})
}

/// Message counts per topic of an export.
pub type Counts = BTreeMap<String, u64>;

/// Writes `file` from the recordings in `dir`, one message per channel every `every` ticks.
pub fn export_mcap(dir: &Path, file: &Path, every: u64) -> Result<Counts, ExportError> {
    let path = file.display().to_string();
    let err = |e: mcap::McapError| ExportError::Mcap {
        path: path.clone(),
        reason: e.to_string(),
    };
    let out = File::create(file).map_err(|e| ExportError::Mcap {
        path: path.clone(),
        reason: e.to_string(),
    })?;
    let mut w = Writer::with_options(BufWriter::new(out), WriteOptions::new().compression(None))
        .map_err(err)?;
    let scene_schema = w
        .add_schema(
            "foxglove.SceneUpdate",
            "jsonschema",
            SCENE_SCHEMA.as_bytes(),
        )
        .map_err(err)?;
    let mut scalar_ids = Vec::new();
    for (_, name, fields) in SCALARS {
        let id = w
            .add_schema(name, "jsonschema", scalar_schema(name, fields).as_bytes())
            .map_err(err)?;
        scalar_ids.push(id);
    }
    let mut counts = Counts::new();
    let mut found = false;
    for mode in Mode::ALL {
        let log = dir.join(mode.as_str()).join("run.log");
        if !log.exists() {
            continue;
        }
        found = true;
        let meta = BTreeMap::new();
        let topic = |s: &str| format!("/{mode}/{s}");
        let scene_ch = w
            .add_channel(scene_schema, &topic("scene"), "json", &meta)
            .map_err(err)?;
        let mut scalar_ch = Vec::new();
        for ((suffix, _, _), id) in SCALARS.iter().zip(&scalar_ids) {
            scalar_ch.push(
                w.add_channel(*id, &topic(suffix), "json", &meta)
                    .map_err(err)?,
            );
        }
        let mut seq = 0u32;
        let mut mcap_err: Option<ExportError> = None;
        let every = every.max(1);
        world::runlog::replay_observed(&log, &crate::inprocess::ReferenceLaw, |world, frame| {
            let last = world.tick() + 1 == world.ticks();
            if world.tick() % every != 0 && !last {
                return Ok(());
            }
            let s = world.scenario();
            let t = world.time();
            let ns = (t * 1e9).round() as u64;
            let p = agent::ControlParams::new(s);
            let contact: Vec<usize> = (0..world.states().len())
                .filter(|&i| world.sensed()[i].contact())
                .collect();
            let own = |i: usize| world.scales().own(i).map_or(s.alpha_0, |x| x.alpha);
            let costs: Vec<f64> = contact
                .iter()
                .map(|&i| cost(own(i), frame.inputs[i].s_norm, &p))
                .collect();
            let all: Vec<f64> = (0..world.states().len()).map(own).collect();
            let l = world.ledger();
            let b = {
                let n = world.states().len() as f64;
                world.states().iter().fold([0.0; 3], |a, st| {
                    [a[0] + st.x[0] / n, a[1] + st.x[1] / n, a[2] + st.x[2] / n]
                })
            };
            let msgs = [
                (scene_ch, scene(world)),
                (scalar_ch[0], json!({"t": t,
                    "min": all.iter().copied().fold(f64::INFINITY, f64::min),
                    "max": all.iter().copied().fold(f64::NEG_INFINITY, f64::max),
                    "contact_robots": contact.len(),
                    "contact_alpha": contact.first().map(|&i| own(i))})),
                (scalar_ch[1], json!({"t": t, "samples": costs.len(),
                    "max": costs.iter().copied().reduce(f64::max),
                    "mean": (!costs.is_empty()).then(|| costs.iter().sum::<f64>() / costs.len() as f64)})),
                (scalar_ch[2], json!({"t": t, "h_s": l.h(), "supplied": l.supplied(),
                    "dissipated": l.dissipated(), "injected": l.injected(),
                    "passivity_margin": l.h0() + l.supplied()})),
                (scalar_ch[3], json!({"t": t, "x": b[0], "y": b[1], "z": b[2]})),
            ];
            for (ch, msg) in msgs {
                let header = MessageHeader {
                    channel_id: ch,
                    sequence: seq,
                    log_time: ns,
                    publish_time: ns,
                };
                if let Err(e) = w.write_to_known_channel(&header, msg.to_string().as_bytes()) {
                    mcap_err.get_or_insert(err(e));
                    return Err(std::io::Error::other("mcap write failed"));
                }
            }
            seq += 1;
            Ok(())
        })
        .map_err(|e| mcap_err.take().unwrap_or(ExportError::RunLog(e)))?;
        counts.insert(topic("scene"), seq as u64);
        for (suffix, _, _) in SCALARS {
            counts.insert(topic(suffix), seq as u64);
        }
    }
    if !found {
        return Err(ExportError::NoRecording(dir.display().to_string()));
    }
    w.finish().map_err(err)?;
    Ok(counts)
}
