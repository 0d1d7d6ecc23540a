//! The Zenoh session of one host, and who it admits.

use super::*;

/// The Zenoh id of host `name`: fixed by its name, so that a run's peers are known in advance.
pub fn zenoh_id(name: &str) -> String {
    blake3::hash(format!("swp-host:{name}").as_bytes()).to_hex()[..32].to_string()
}

/// The Zenoh session of host `me` of a hosts file: it listens on its own endpoint only, the
/// world's host connects to every other host's, nothing is discovered (no scouting, no
/// gossip), and Zenoh's access control admits messages from the file's hosts only (by their
/// Zenoh ids, [`zenoh_id`]), so that a run only talks to the hosts its file names.
pub fn session(file: &HostsFile, me: u32) -> Result<zenoh::Session, BridgeError> {
    let endpoints = file.endpoints();
    let names = file.names();
    let me = me as usize;
    let connect: Vec<&String> = if me == 0 {
        endpoints[1..].iter().collect()
    } else {
        Vec::new()
    };
    let json = |v: &[&String]| serde_json::to_string(v).expect("strings encode");
    let peers: Vec<String> = names
        .iter()
        .enumerate()
        .filter(|&(k, _)| k != me)
        .map(|(_, n)| zenoh_id(n))
        .collect();
    let acl = serde_json::json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [{
            "id": "run",
            "messages": [
                "put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "liveliness_query", "declare_liveliness_subscriber",
            ],
            "flows": ["egress", "ingress"],
            "permission": "allow",
            "key_exprs": ["swp/**"],
        }],
        "subjects": [{ "id": "hosts", "zids": peers }],
        "policies": [{ "rules": ["run"], "subjects": ["hosts"] }],
    });
    let mut c = zenoh::Config::default();
    let settings = [
        ("mode", "\"peer\"".to_string()),
        ("id", format!("\"{}\"", zenoh_id(&names[me]))),
        ("listen/endpoints", json(&[&endpoints[me]])),
        ("connect/endpoints", json(&connect)),
        ("scouting/multicast/enabled", "false".into()),
        ("scouting/gossip/enabled", "false".into()),
        ("access_control", acl.to_string()),
        (
            "connect/retry",
            "{ period_init_ms: 200, period_max_ms: 1000, period_increase_factor: 2 }".into(),
        ),
    ];
    for (key, value) in settings {
        c.insert_json5(key, &value)
            .map_err(|e| BridgeError::Zenoh {
                what: format!("config {key} = {value}"),
                source: e,
            })?;
    }
    zenoh::open(c).wait().map_err(|e| BridgeError::Host {
        host: names[me].clone(),
        detail: format!("opening a Zenoh session on {}: {e}", endpoints[me]),
    })
}
