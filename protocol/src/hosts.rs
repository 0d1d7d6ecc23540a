//! Several hosts: the hosts file (which machine runs which robots, and where each one's bridge
//! listens) and the frames the bridges exchange over Zenoh. Inside a host, shared memory stays the
//! transport; between hosts, one bridge per host relays exactly the run's services.
//!
//! ```toml
//! [world]                           # the world's host: it runs every robot not named below
//! name = "base"
//! endpoint = "tcp/10.0.0.1:7447"
//!
//! [[host]]
//! name = "left"
//! endpoint = "tcp/10.0.0.2:7447"   # where `launch host --name left` listens
//! robots = "4-7"                    # ranges and single indices: "0-3,9"
//! ```

use crate::error::shown;
use crate::message::ScaleBroadcast;
use crate::shm::{AlphaHeader, SnapshotEntry, SnapshotHeader, Uplink};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A hosts file, as written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostsFile {
    /// The world's host.
    pub world: HostEntry,
    /// The other hosts, each with the robots it runs.
    #[serde(default, rename = "host")]
    pub hosts: Vec<HostEntry>,
}

/// One host of a hosts file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HostEntry {
    /// Its name: letters, digits, '-' and '_'.
    pub name: String,
    /// The Zenoh endpoint its bridge listens on, `tcp/<address>:<port>`.
    pub endpoint: String,
    /// The robots it runs (not on `[world]`, which runs the rest): "4-7,9".
    #[serde(default)]
    pub robots: Option<String>,
}

/// Why a hosts file cannot be used.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum HostsError {
    #[error("reading {path}: {detail}")]
    Read { path: String, detail: String },
    #[error("{path}: {detail}")]
    Parse { path: String, detail: String },
    #[error(
        "host '{}': name must be 1 to 32 letters, digits, '-' or '_'",
        shown(name)
    )]
    Name { name: String },
    #[error("host '{name}' is named twice")]
    Duplicate { name: String },
    #[error(
        "host '{host}': endpoint '{}' is not tcp/<address>:<port>",
        shown(value)
    )]
    Endpoint { host: String, value: String },
    #[error("host '{host}': endpoint '{}' is also host '{other}''s", shown(value))]
    SameEndpoint {
        host: String,
        other: String,
        value: String,
    },
    #[error("host '{host}': robots '{}': {detail}", shown(value))]
    Robots {
        host: String,
        value: String,
        detail: String,
    },
    #[error("robot {robot} is named by host '{first}' and by host '{second}'")]
    Twice {
        robot: usize,
        first: String,
        second: String,
    },
    #[error(
        "[world]: robots = '{}': the world's host runs every robot no [[host]] names",
        shown(value)
    )]
    WorldRobots { value: String },
    #[error("host '{host}' runs no robot (robots is missing or empty)")]
    NoRobots { host: String },
    #[error("no host named '{}' (hosts: {known})", shown(name))]
    Unknown { name: String, known: String },
}

/// A hosts file checked against a number of robots: host 0 is the world's.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostsPlan {
    /// Names, by host index.
    pub names: Vec<String>,
    /// Endpoints, by host index.
    pub endpoints: Vec<String>,
    /// The host index of each robot.
    pub host_of: Vec<u32>,
}

impl HostsFile {
    /// Reads a hosts file (TOML).
    pub fn read(path: &Path) -> Result<Self, HostsError> {
        let text = std::fs::read_to_string(path).map_err(|e| HostsError::Read {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses a hosts file's text; `path` names it in errors.
    pub fn parse(text: &str, path: &str) -> Result<Self, HostsError> {
        toml::from_str(text).map_err(|e| {
            let (path, detail) = crate::toml_error::one_line(path, text, &e);
            HostsError::Parse { path, detail }
        })
    }

    /// Checks the file against N robots.
    pub fn plan(&self, robots: usize) -> Result<HostsPlan, HostsError> {
        let all: Vec<&HostEntry> = std::iter::once(&self.world).chain(&self.hosts).collect();
        for (k, h) in all.iter().enumerate() {
            let ok = !h.name.is_empty()
                && h.name.len() <= 32
                && h.name
                    .chars()
                    .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
            if !ok {
                return Err(HostsError::Name {
                    name: h.name.clone(),
                });
            }
            if all[..k].iter().any(|o| o.name == h.name) {
                return Err(HostsError::Duplicate {
                    name: h.name.clone(),
                });
            }
            check_endpoint(&h.name, &h.endpoint)?;
            if let Some(o) = all[..k].iter().find(|o| o.endpoint == h.endpoint) {
                return Err(HostsError::SameEndpoint {
                    host: h.name.clone(),
                    other: o.name.clone(),
                    value: h.endpoint.clone(),
                });
            }
        }
        if let Some(r) = &self.world.robots {
            return Err(HostsError::WorldRobots { value: r.clone() });
        }
        let mut host_of = vec![0u32; robots];
        for (k, h) in self.hosts.iter().enumerate() {
            let value = h.robots.clone().unwrap_or_default();
            let named = parse_robots(&value, robots).map_err(|detail| HostsError::Robots {
                host: h.name.clone(),
                value: value.clone(),
                detail,
            })?;
            if named.is_empty() {
                return Err(HostsError::NoRobots {
                    host: h.name.clone(),
                });
            }
            for r in named {
                if host_of[r] != 0 {
                    return Err(HostsError::Twice {
                        robot: r,
                        first: all[host_of[r] as usize].name.clone(),
                        second: h.name.clone(),
                    });
                }
                host_of[r] = k as u32 + 1;
            }
        }
        Ok(HostsPlan {
            names: all.iter().map(|h| h.name.clone()).collect(),
            endpoints: all.iter().map(|h| h.endpoint.clone()).collect(),
            host_of,
        })
    }

    /// The index of host `name` (0 for the world's).
    pub fn index_of(&self, name: &str) -> Result<u32, HostsError> {
        std::iter::once(&self.world)
            .chain(&self.hosts)
            .position(|h| h.name == name)
            .map(|k| k as u32)
            .ok_or_else(|| HostsError::Unknown {
                name: name.to_string(),
                known: std::iter::once(&self.world)
                    .chain(&self.hosts)
                    .map(|h| h.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// Every host's endpoint, by index.
    pub fn endpoints(&self) -> Vec<String> {
        std::iter::once(&self.world)
            .chain(&self.hosts)
            .map(|h| h.endpoint.clone())
            .collect()
    }

    /// Every host's name, by index.
    pub fn names(&self) -> Vec<String> {
        std::iter::once(&self.world)
            .chain(&self.hosts)
            .map(|h| h.name.clone())
            .collect()
    }
}

impl HostsPlan {
    /// The robots host `host` runs, ascending.
    pub fn robots_of(&self, host: u32) -> Vec<usize> {
        (0..self.host_of.len())
            .filter(|&i| self.host_of[i] == host)
            .collect()
    }

    /// The hosts other than the world's that run at least one robot.
    pub fn remote_hosts(&self) -> Vec<u32> {
        (1..self.names.len() as u32)
            .filter(|&h| self.host_of.contains(&h))
            .collect()
    }
}

fn check_endpoint(host: &str, value: &str) -> Result<(), HostsError> {
    let bad = || HostsError::Endpoint {
        host: host.to_string(),
        value: value.to_string(),
    };
    let rest = value.strip_prefix("tcp/").ok_or_else(bad)?;
    let addr: std::net::SocketAddr = rest.parse().map_err(|_| bad())?;
    if addr.port() == 0 {
        return Err(bad());
    }
    Ok(())
}

/// "4-7,9" → [4, 5, 6, 7, 9], each below `robots`.
fn parse_robots(value: &str, robots: usize) -> Result<Vec<usize>, String> {
    let mut named = vec![false; robots];
    for part in value.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let index = |s: &str| -> Result<usize, String> {
            let r: usize = s
                .trim()
                .parse()
                .map_err(|_| format!("'{}' is not a robot index", shown(s)))?;
            if r >= robots {
                return Err(format!("robot {r} does not exist in a run of {robots}"));
            }
            Ok(r)
        };
        let (a, b) = match part.split_once('-') {
            Some((a, b)) => (index(a)?, index(b)?),
            None => (index(part)?, index(part)?),
        };
        if a > b {
            return Err(format!("'{part}' runs backwards"));
        }
        // Each robot at most once: the list never outgrows the run, however long the value.
        if let Some(r) = (a..=b).find(|&r| named[r]) {
            return Err(format!("robot {r} is named twice"));
        }
        named[a..=b].fill(true);
    }
    Ok((0..robots).filter(|&r| named[r]).collect())
}

/// What the world's host asks a host to run: one mode's agents for its robots.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StartRequest {
    pub protocol_version: u32,
    /// The mode's run id (`<run>-<mode>`).
    pub run_id: String,
    pub mode: crate::Mode,
    /// The resolved scenario, as TOML.
    pub scenario: String,
    /// The host's index in the hosts file, stamped on its robots' uplinks.
    pub host: u32,
    pub robots: Vec<u32>,
    /// Words of the first tick's neighbour lists: the host's publishers hold as many as the
    /// world's (twice these).
    pub near_words: u32,
    /// What to do with a failed agent (at most `max_restarts` restarts per robot).
    pub restart: RestartPolicy,
    pub max_restarts: u32,
    /// Extra arguments for single robots' agents.
    pub agent_args: Vec<(u32, Vec<String>)>,
}

/// A host's answer to a [`StartRequest`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum StartReply {
    /// The agents run: (robot, pid).
    Started(Vec<(u32, u32)>),
    Refused(String),
}

/// What a host reports of one run, several times a second: its heartbeat.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostStatus {
    pub host: u32,
    pub run_id: String,
    /// (robot, pid, running) of each of its robots.
    pub robots: Vec<(u32, u32, bool)>,
    /// Agents that exited or were restarted so far, in order.
    pub events: Vec<HostEvent>,
    /// (robot, pid) of every agent process that ended during the run so far.
    pub ended: Vec<(u32, u32)>,
    /// Every agent has exited and the host removed the run's shared memory.
    pub finished: bool,
    /// Agents that exited with a failure after the run's end.
    pub failed: Vec<String>,
}

/// What a supervisor does when an agent's process exits with a failure during a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum RestartPolicy {
    /// Leave the robot down (the world brakes it; its neighbours drop it).
    Never,
    /// Start the agent again; it rejoins from the current snapshot.
    OnFailure,
}

/// What a host's supervisor saw of one of its agents.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HostEventKind {
    /// The agent's process exited during the run.
    Exited,
    /// The host started the agent's process again.
    Restarted,
}

/// An agent of a host exited during the run, or was restarted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HostEvent {
    pub robot: u32,
    pub kind: HostEventKind,
    pub detail: String,
    pub unix_ms: u64,
}

/// What the world published since the bridge last looked, in the order agents need it: the α
/// relays come before the snapshots they belong to. The neighbour lists are not sent: agents
/// find their own in the snapshot.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Downlink {
    pub alpha: Vec<(AlphaHeader, Vec<ScaleBroadcast>)>,
    pub state: Vec<(SnapshotHeader, Vec<SnapshotEntry>)>,
}

impl Downlink {
    /// Nothing in it: the world's host only says that it lives.
    pub fn is_empty(&self) -> bool {
        self.alpha.is_empty() && self.state.is_empty()
    }
}

/// Agents' messages relayed from a host to the world's.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct UplinkBatch {
    pub uplinks: Vec<Uplink>,
}

/// Zenoh key expressions of a run's bridges.
pub mod keys {
    /// Where host `name` answers start requests.
    pub fn start(name: &str) -> String {
        format!("swp/host/{name}/start")
    }
    /// Where host `name` publishes the status of run `run`.
    pub fn status(name: &str, run: &str) -> String {
        format!("swp/host/{name}/status/{run}")
    }
    /// Where the world's host publishes what the world sends, for host `name`.
    pub fn down(run: &str, name: &str) -> String {
        format!("swp/run/{run}/down/{name}")
    }
    /// Where host `name` publishes its agents' messages.
    pub fn up(run: &str, name: &str) -> String {
        format!("swp/run/{run}/up/{name}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = r#"
        [world]
        name = "base"
        endpoint = "tcp/10.0.0.1:7447"
        [[host]]
        name = "left"
        endpoint = "tcp/10.0.0.2:7447"
        robots = "4-5, 7"
        [[host]]
        name = "right"
        endpoint = "tcp/10.0.0.3:7447"
        robots = "6"
    "#;

    #[test]
    fn a_hosts_file_assigns_every_robot_once() {
        let f = HostsFile::parse(FILE, "hosts.toml").unwrap();
        let p = f.plan(8).unwrap();
        assert_eq!(p.host_of, vec![0, 0, 0, 0, 1, 1, 2, 1]);
        assert_eq!(p.robots_of(1), vec![4, 5, 7]);
        assert_eq!(p.remote_hosts(), vec![1, 2]);
        assert_eq!(f.index_of("right").unwrap(), 2);
        assert!(matches!(
            f.index_of("up"),
            Err(HostsError::Unknown { known, .. }) if known == "base, left, right"
        ));
    }

    #[test]
    fn bad_hosts_files_name_the_field_and_the_value() {
        let f = HostsFile::parse(FILE, "hosts.toml").unwrap();
        assert!(matches!(
            f.plan(7),
            Err(HostsError::Robots { host, value, .. }) if host == "left" && value == "4-5, 7"
        ));
        let twice = FILE.replace("robots = \"6\"", "robots = \"5-6\"");
        let e = HostsFile::parse(&twice, "h").unwrap().plan(8).unwrap_err();
        assert_eq!(
            e.to_string(),
            "robot 5 is named by host 'left' and by host 'right'"
        );
        let bad = FILE.replace("tcp/10.0.0.3:7447", "udp/10.0.0.3:7447");
        let e = HostsFile::parse(&bad, "h").unwrap().plan(8).unwrap_err();
        assert!(e.to_string().contains("'udp/10.0.0.3:7447'"), "{e}");
        let unknown = FILE.replace("robots = \"6\"", "robot = \"6\"");
        let e = HostsFile::parse(&unknown, "h").unwrap_err().to_string();
        assert!(e.starts_with("h line 12: unknown field `robot`"), "{e}");
        assert!(!e.contains('\n'), "one line: {e}");
        let again = FILE.replace("robots = \"6\"", "robots = \"6, 6\"");
        let e = HostsFile::parse(&again, "h").unwrap().plan(8).unwrap_err();
        assert!(e.to_string().contains("robot 6 is named twice"), "{e}");
        // However long the value, the list stops at the first robot named again.
        let long = format!("robots = \"{}\"", "6-6,".repeat(1_000_000));
        let long = FILE.replace("robots = \"6\"", &long);
        let e = HostsFile::parse(&long, "h").unwrap().plan(8).unwrap_err();
        let e = e.to_string();
        assert!(e.contains("robot 6 is named twice"), "{e:.200}");
        assert!(e.len() < 200, "the value is cut: {e:.200}");
        assert!(e.contains("(4000000 characters)"), "{e}");
        let backwards = FILE.replace("\"6\"", "\"6-2\"");
        assert!(HostsFile::parse(&backwards, "h").unwrap().plan(8).is_err());
        let same = FILE.replace("10.0.0.3", "10.0.0.2");
        assert!(matches!(
            HostsFile::parse(&same, "h").unwrap().plan(8),
            Err(HostsError::SameEndpoint { .. })
        ));
    }
}
