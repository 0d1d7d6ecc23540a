//! `launch topics list|echo|hz`: the services of live runs, their decoded messages, their rates.

use super::Executable;
use crate::inspect::{self, Inspector, Next, Tap, Topic};
use anyhow::Context;
use clap::{Subcommand, ValueEnum};
use std::io::Write as _;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, clap::Args)]
pub struct Topics {
    #[command(subcommand)]
    pub verb: TopicsVerb,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    Text,
    Json,
}

#[derive(Debug, Clone, Subcommand)]
pub enum TopicsVerb {
    /// Every service of every live run (or of --run): pattern, type, ports, rate.
    List {
        /// A live run's id (or a unique prefix of it).
        #[arg(long)]
        run: Option<String>,
        /// Seconds over which rates are measured.
        #[arg(long, default_value = "0.5", value_parser = seconds, allow_negative_numbers = true)]
        window: Duration,
        #[arg(long, value_enum, default_value = "text")]
        format: Format,
    },
    /// Decoded messages of a service (world/state, swarm/alpha, agent/input).
    Echo {
        /// The service, with or without its run prefix.
        service: String,
        /// A live run's id (or a unique prefix of it).
        #[arg(long)]
        run: Option<String>,
        /// Only this robot's part of each message.
        #[arg(long)]
        robot: Option<usize>,
        /// Print one message and exit.
        #[arg(long, conflicts_with = "count")]
        once: bool,
        /// Exit after this many messages.
        #[arg(long, value_parser = clap::value_parser!(u64).range(1..))]
        count: Option<u64>,
        #[arg(long, value_enum, default_value = "text")]
        format: Format,
    },
    /// The measured rate of a service, with min, max and std dev of the period.
    Hz {
        /// The service, with or without its run prefix.
        service: String,
        /// A live run's id (or a unique prefix of it).
        #[arg(long)]
        run: Option<String>,
        /// Number of periods the statistics cover.
        #[arg(long, default_value_t = 1000, value_parser = clap::value_parser!(u64).range(1..))]
        window: u64,
        /// Stop after this many seconds (default: until Ctrl-C or the run's end).
        #[arg(long, value_parser = seconds, allow_negative_numbers = true)]
        duration: Option<Duration>,
    },
}

fn pick(service: &str, run: &Option<String>) -> anyhow::Result<(Inspector, Topic)> {
    let (prefix, topic) = Topic::parse(service)?;
    let entry = inspect::select(run.as_deref().or(prefix))?;
    let insp = Inspector::attach(entry).context("attaching to the run")?;
    Ok((insp, topic))
}

impl Executable for Topics {
    fn execute(self) -> anyhow::Result<()> {
        match self.verb {
            TopicsVerb::List {
                run,
                window,
                format,
            } => list(run, window, format),
            TopicsVerb::Echo {
                service,
                run,
                robot,
                once,
                count,
                format,
            } => echo(
                &service,
                &run,
                robot,
                if once {
                    Some(1)
                } else {
                    count.map(|c| c as usize)
                },
                format,
            ),
            TopicsVerb::Hz {
                service,
                run,
                window,
                duration,
            } => hz(&service, &run, window, duration),
        }
    }
}

/// A positive number of seconds, as a `Duration`.
fn seconds(s: &str) -> Result<Duration, String> {
    protocol::program::positive_seconds(s).map(Duration::from_secs_f64)
}

/// `topics list`: every service of the selected runs, with its ports and rate.
fn list(run: Option<String>, window: Duration, format: Format) -> anyhow::Result<()> {
    let entries = inspect::select_many(run.as_deref())?;
    let mut rows = Vec::new();
    for e in entries {
        let insp = Inspector::attach(e)?;
        rows.extend(inspect::list_services(&insp, window)?);
    }
    let mut out = crate::output::stdout();
    match format {
        Format::Json => writeln!(out, "{}", serde_json::to_string_pretty(&rows)?)?,
        Format::Text => {
            writeln!(
                out,
                "{:<44} {:<18} {:<48} {:>4} {:>4} {:>10}",
                "SERVICE", "PATTERN", "TYPE", "PUB", "SUB", "RATE Hz"
            )?;
            for r in rows {
                let rate = r.rate_hz.map_or("-".to_string(), |h| format!("{h:.1}"));
                writeln!(
                    out,
                    "{:<44} {:<18} {:<48} {:>4} {:>4} {:>10}",
                    r.service, r.pattern, r.message_type, r.publishers, r.subscribers, rate
                )?;
            }
        }
    }
    Ok(())
}

/// `topics echo`: the messages of one service, up to `limit`.
fn echo(
    service: &str,
    run: &Option<String>,
    robot: Option<usize>,
    limit: Option<usize>,
    format: Format,
) -> anyhow::Result<()> {
    let (insp, topic) = pick(service, run)?;
    let tap = Tap::new(&insp, topic, robot)?;
    let mut printed = 0;
    let mut out = crate::output::stdout();
    loop {
        match tap.next(Duration::from_millis(500))? {
            Next::Stopped => return Ok(()),
            Next::Idle => {
                if !insp.entry.is_alive() {
                    eprintln!("the run {} has ended", insp.entry.run_id);
                    return Ok(());
                }
            }
            Next::Messages(msgs) => {
                for m in msgs {
                    match format {
                        Format::Json => writeln!(out, "{m}")?,
                        Format::Text => writeln!(out, "{}---", inspect::text(&m))?,
                    }
                    printed += 1;
                    if limit.is_some_and(|l| printed >= l) {
                        return Ok(());
                    }
                }
            }
        }
    }
}

/// `topics hz`: the rate of one service over the last `window` messages, every second.
fn hz(
    service: &str,
    run: &Option<String>,
    window: u64,
    duration: Option<Duration>,
) -> anyhow::Result<()> {
    let (insp, topic) = pick(service, run)?;
    let tap = Tap::new(&insp, topic, None)?;
    let started = Instant::now();
    let mut last: Option<Instant> = None;
    let mut periods: std::collections::VecDeque<f64> = Default::default();
    let mut report = Instant::now();
    let mut out = crate::output::stdout();
    loop {
        if duration.is_some_and(|d| started.elapsed() >= d) {
            return Ok(());
        }
        match tap.next(Duration::from_millis(200))? {
            Next::Stopped => return Ok(()),
            Next::Idle if !insp.entry.is_alive() => {
                eprintln!("the run {} has ended", insp.entry.run_id);
                return Ok(());
            }
            Next::Idle => {}
            Next::Messages(msgs) => {
                let now = Instant::now();
                for _ in msgs {
                    if let Some(l) = last {
                        periods.push_back((now - l).as_secs_f64());
                        if periods.len() as u64 > window {
                            periods.pop_front();
                        }
                    }
                    last = Some(now);
                }
            }
        }
        if report.elapsed() >= Duration::from_secs(1) && !periods.is_empty() {
            report = Instant::now();
            let n = periods.len() as f64;
            let mean = periods.iter().sum::<f64>() / n;
            let var = periods.iter().map(|p| (p - mean).powi(2)).sum::<f64>() / n;
            let (min, max) = periods
                .iter()
                .fold((f64::INFINITY, 0.0f64), |(a, b), &p| (a.min(p), b.max(p)));
            writeln!(
                out,
                "average rate: {:.3} Hz\n\tmin: {min:.6}s max: {max:.6}s std dev: {:.6}s window: {}",
                1.0 / mean.max(1e-12),
                var.sqrt(),
                periods.len()
            )?;
        }
    }
}
