//! `topics echo` and `topics hz`: a tap on one topic of a live run, woken by the run's tick,
//! that yields its messages decoded as JSON.

use super::*;

/// Subscribes to one topic and wakes on the run's tick; yields decoded messages as JSON.
pub struct Tap<'a> {
    topic: Topic,
    robot: Option<usize>,
    insp: &'a Inspector,
    state: Option<
        iceoryx2::port::subscriber::Subscriber<
            ipc::Service,
            [shm::SnapshotEntry],
            shm::SnapshotHeader,
        >,
    >,
    alpha: Option<
        iceoryx2::port::subscriber::Subscriber<
            ipc::Service,
            [protocol::ScaleBroadcast],
            shm::AlphaHeader,
        >,
    >,
    /// One subscriber per input group.
    input: Vec<iceoryx2::port::subscriber::Subscriber<ipc::Service, shm::Uplink, ()>>,
}

/// What waiting on a tap gave.
pub enum Next {
    Messages(Vec<Value>),
    /// Nothing within the timeout; the run may have ended.
    Idle,
    /// SIGINT or SIGTERM.
    Stopped,
}

impl<'a> Tap<'a> {
    pub fn new(
        insp: &'a Inspector,
        topic: Topic,
        robot: Option<usize>,
    ) -> Result<Self, InspectError> {
        let s = &insp.services;
        let (mut state, mut alpha, mut input) = (None, None, Vec::new());
        match topic {
            Topic::State => {
                state = Some(
                    s.state
                        .subscriber_builder()
                        .create()
                        .map_err(port("state subscriber"))?,
                );
            }
            Topic::Alpha => {
                alpha = Some(
                    s.alpha
                        .subscriber_builder()
                        .create()
                        .map_err(port("alpha subscriber"))?,
                );
            }
            Topic::Input => {
                input = s
                    .inputs()
                    .map(|(_, g)| g.subscriber_builder().create())
                    .collect::<Result<_, _>>()
                    .map_err(port("input subscriber"))?;
            }
        }
        Ok(Self {
            topic,
            robot,
            insp,
            state,
            alpha,
            input,
        })
    }

    fn base(&self) -> serde_json::Map<String, Value> {
        let mut m = serde_json::Map::new();
        m.insert("run".into(), json!(self.insp.entry.run_id));
        m.insert("service".into(), json!(self.topic.name()));
        m
    }

    /// Every message visible now, decoded.
    pub fn drain(&self) -> Result<Vec<Value>, InspectError> {
        let mut out = Vec::new();
        if let Some(sub) = &self.state {
            while let Some(s) = sub.receive().map_err(port("receiving"))? {
                let robots: Vec<Value> = s
                    .payload()
                    .iter()
                    .enumerate()
                    .filter(|(i, _)| self.robot.is_none_or(|r| r == *i))
                    .map(|(i, e)| {
                        json!({
                            "robot": i,
                            "state": e.state,
                            "sensed": e.sensed,
                            "status": if e.up() { "up" } else { "down" },
                            "owner": e.owner,
                        })
                    })
                    .collect();
                let mut m = self.base();
                m.insert("header".into(), json!(*s.user_header()));
                m.insert("robots".into(), json!(robots));
                out.push(Value::Object(m));
            }
        }
        if let Some(sub) = &self.alpha {
            while let Some(s) = sub.receive().map_err(port("receiving"))? {
                let b: Vec<&protocol::ScaleBroadcast> = s
                    .payload()
                    .iter()
                    .filter(|b| self.robot.is_none_or(|r| r == b.sender as usize))
                    .collect();
                if b.is_empty() {
                    continue;
                }
                let mut m = self.base();
                m.insert("header".into(), json!(*s.user_header()));
                m.insert("broadcasts".into(), json!(b));
                out.push(Value::Object(m));
            }
        }
        for sub in &self.input {
            while let Some(s) = sub.receive().map_err(port("receiving"))? {
                let u = *s.payload();
                if self.robot.is_some_and(|r| r != u.robot as usize) {
                    continue;
                }
                let mut m = self.base();
                m.insert("uplink".into(), json!(u));
                out.push(Value::Object(m));
            }
        }
        Ok(out)
    }

    /// Waits up to `timeout` for messages. The inputs of a tick are in once the next tick is
    /// issued, so every topic wakes on the run's tick.
    pub fn next(&self, timeout: Duration) -> Result<Next, InspectError> {
        let seen = self.insp.bell.tick();
        let now = self.drain()?;
        if !now.is_empty() {
            return Ok(Next::Messages(now));
        }
        if !self.insp.wait_tick(seen, timeout) {
            return Ok(Next::Stopped);
        }
        let msgs = self.drain()?;
        Ok(if msgs.is_empty() {
            Next::Idle
        } else {
            Next::Messages(msgs)
        })
    }
}

/// A message as `key: value` lines.
pub fn text(v: &Value) -> String {
    fn walk(prefix: &str, v: &Value, out: &mut String) {
        match v {
            Value::Object(m) => {
                for (k, x) in m {
                    let p = if prefix.is_empty() {
                        k.clone()
                    } else {
                        format!("{prefix}.{k}")
                    };
                    walk(&p, x, out);
                }
            }
            Value::Array(a) if a.iter().all(|x| !x.is_object() && !x.is_array()) => {
                let items: Vec<String> = a.iter().map(Value::to_string).collect();
                out.push_str(&format!("{prefix}: [{}]\n", items.join(", ")));
            }
            Value::Array(a) => {
                for (i, x) in a.iter().enumerate() {
                    walk(&format!("{prefix}[{i}]"), x, out);
                }
            }
            other => out.push_str(&format!("{prefix}: {other}\n")),
        }
    }
    let mut out = String::new();
    walk("", v, &mut out);
    out
}
