//! One host against two: ticks per second and input latency of lock-step runs of N = 8 and 64
//! robots, all on the world's host, or half of them on a second simulated host (its own
//! network, IPC and mount namespaces, over a veth pair). The two are interleaved, three times
//! each, in one invocation; figures are printed, never asserted.
//!
//! `cargo bench -p tests --bench hosts` (as root: it makes network namespaces).

use serde_json::Value;
use std::path::Path;
use std::time::Duration;
use tests::sim::{Sim, say};

fn main() {
    let base = Path::new(env!("CARGO_TARGET_TMPDIR"));
    say("N   hosts  ticks/s   µs per tick  input latency p50 / p99 µs (by host)");
    for (n, ticks) in [(8usize, 4000u32), (64, 1000)] {
        let second = format!("{}-{}", n / 2, n - 1);
        let sim = match Sim::new(&format!("b{n}"), &[&second], base) {
            Ok(mut s) => {
                if let Err(e) = s.start_hosts(&[]) {
                    say(&format!("cannot start the host agent: {e}"));
                    return;
                }
                s
            }
            Err(why) => {
                say(&format!(
                    "SKIPPED: network namespaces are not permitted here ({why})"
                ));
                return;
            }
        };
        let duration = (ticks as f64 * 0.005).to_string();
        let n_arg = n.to_string();
        let args = [
            "-n",
            &n_arg,
            "--duration",
            &duration,
            "--set",
            "obstacle_offset=16",
            "--mode",
            "tunable",
        ];
        for round in 0..3 {
            for hosts in [1, 2] {
                let out = sim.dir.path().join(format!("r{round}-h{hosts}"));
                let (ok, err) = if hosts == 1 {
                    sim.run_on(&out, &args, Duration::from_secs(600))
                } else {
                    sim.run(&out, &args, Duration::from_secs(600))
                };
                if !ok {
                    say(&format!("N = {n}, {hosts} host(s) failed: {err}"));
                    continue;
                }
                let s: Value = serde_json::from_str(
                    &std::fs::read_to_string(out.join("summary.json")).expect("summary"),
                )
                .expect("summary parses");
                let m = &s["modes"]["tunable"];
                let f = &m["faults"];
                let tps = m["ticks_per_s"].as_f64().unwrap_or(0.0);
                let lat = |l: &Value| format!("{} / {}", l["p50_us"], l["p99_us"]);
                let by_host = f["input_latency_by_host"]
                    .as_object()
                    .map(|o| {
                        o.iter()
                            .map(|(h, l)| format!("h{h} {}", lat(l)))
                            .collect::<Vec<_>>()
                            .join(", ")
                    })
                    .unwrap_or_default();
                say(&format!(
                    "{n:<3} {hosts:<6} {tps:<9.0} {:<12.0} {} {}",
                    1e6 / tps.max(1e-9),
                    lat(&f["input_latency"]),
                    if by_host.is_empty() {
                        String::new()
                    } else {
                        format!("({by_host})")
                    }
                ));
            }
        }
    }
}
