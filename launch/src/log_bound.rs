//! A bound on what the Foxglove server logs about its clients. Its SDK logs an error for every
//! message a client sends that it cannot read, and for every connection whose handshake fails,
//! so one client could write a line to the run's standard error per packet. Of each such
//! statement, [`LogBound`] lets [`BURST`] events through per [`WINDOW`] and counts the rest; the
//! next one let through is preceded by how many were held back, and [`Held::report`] says what
//! was still held back at the end.

use std::collections::HashMap;
use std::io::Write;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use tracing::callsite::Identifier;
use tracing::{Event, Subscriber};
use tracing_subscriber::fmt::MakeWriter;
use tracing_subscriber::fmt::format::Writer;
use tracing_subscriber::fmt::time::{FormatTime, SystemTime};
use tracing_subscriber::layer::{Context, Layer};

/// Events of one statement let through per window.
pub const BURST: u32 = 3;
/// The window.
pub const WINDOW: Duration = Duration::from_secs(10);

/// Whether an event's target is the Foxglove SDK's (its crate or one of its modules).
fn bounded(target: &str) -> bool {
    target
        .strip_prefix("foxglove")
        .is_some_and(|rest| rest.is_empty() || rest.starts_with("::"))
}

/// One statement's window.
struct Seen {
    target: &'static str,
    since: Instant,
    let_through: u32,
    held: u64,
}

/// The statements seen, and where the counts are written (where the log goes: a layer cannot
/// log through tracing while it decides on an event).
struct Shared<W> {
    statements: Mutex<HashMap<Identifier, Seen>>,
    writer: W,
}

impl<W: for<'w> MakeWriter<'w>> Shared<W> {
    /// One line in the log's own form: `<time>  WARN launch::log_bound: <what>`.
    fn note(&self, what: &str) {
        let mut time = String::new();
        let _ = SystemTime.format_time(&mut Writer::new(&mut time));
        let _ = writeln!(
            self.writer.make_writer(),
            "{time}  WARN launch::log_bound: {what}"
        );
    }
}

/// The layer; it decides for every layer of the subscriber.
pub struct LogBound<W>(Arc<Shared<W>>);

/// What the layer holds back, to report at the end.
pub struct Held<W>(Arc<Shared<W>>);

impl<W: for<'w> MakeWriter<'w>> LogBound<W> {
    /// The layer, writing its counts with `writer`.
    pub fn new(writer: W) -> Self {
        Self(Arc::new(Shared {
            statements: Mutex::default(),
            writer,
        }))
    }

    /// The handle that reports what is still held back.
    pub fn held(&self) -> Held<W> {
        Held(self.0.clone())
    }

    /// Whether `event` goes through now, and how many of its statement were held back before it.
    fn admit(&self, event: &Event<'_>) -> (bool, u64) {
        let meta = event.metadata();
        let mut statements = (self.0.statements.lock()).unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        let seen = statements.entry(meta.callsite()).or_insert(Seen {
            target: meta.target(),
            since: now,
            let_through: 0,
            held: 0,
        });
        if now.duration_since(seen.since) >= WINDOW {
            seen.since = now;
            seen.let_through = 0;
        }
        if seen.let_through >= BURST {
            seen.held += 1;
            return (false, 0);
        }
        seen.let_through += 1;
        (true, std::mem::take(&mut seen.held))
    }
}

impl<S: Subscriber, W: for<'w> MakeWriter<'w> + 'static> Layer<S> for LogBound<W> {
    fn event_enabled(&self, event: &Event<'_>, _: Context<'_, S>) -> bool {
        let target = event.metadata().target();
        if !bounded(target) {
            return true;
        }
        let (through, held) = self.admit(event);
        if held > 0 {
            (self.0).note(&format!(
                "{held} more messages of {target} like the next were held back"
            ));
        }
        through
    }
}

impl<W: for<'w> MakeWriter<'w>> Held<W> {
    /// Writes, for every statement, how many of its messages are held back still.
    pub fn report(&self) {
        let statements = (self.0.statements.lock()).unwrap_or_else(|p| p.into_inner());
        for seen in statements.values().filter(|s| s.held > 0) {
            let (held, target) = (seen.held, seen.target);
            (self.0).note(&format!("{held} more messages of {target} were held back"));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tracing_subscriber::layer::SubscriberExt;

    /// What a subscriber wrote.
    #[derive(Clone, Default)]
    struct Written(Arc<Mutex<Vec<u8>>>);

    impl<'w> MakeWriter<'w> for Written {
        type Writer = Self;
        fn make_writer(&'w self) -> Self {
            self.clone()
        }
    }

    impl Write for Written {
        fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
            self.0.lock().unwrap().extend_from_slice(buf);
            Ok(buf.len())
        }
        fn flush(&mut self) -> std::io::Result<()> {
            Ok(())
        }
    }

    fn lines(w: &Written) -> Vec<String> {
        let text = String::from_utf8(w.0.lock().unwrap().clone()).unwrap();
        text.lines().map(str::to_string).collect()
    }

    #[test]
    fn a_flood_of_the_sdks_errors_is_cut_to_a_burst_and_a_count_and_others_pass() {
        let written = Written::default();
        let bound = LogBound::new(written.clone());
        let held = bound.held();
        let w = written.clone();
        let fmt = tracing_subscriber::fmt::layer()
            .with_ansi(false)
            .with_writer(w);
        let subscriber = tracing_subscriber::registry().with(bound).with(fmt);
        tracing::subscriber::with_default(subscriber, || {
            for i in 0..1000 {
                tracing::error!(target: "foxglove::websocket::connected_client", "invalid message {i}");
                tracing::error!(target: "foxglovexyz", "not the SDK's {i}");
            }
            tracing::error!(target: "foxglove", "another statement");
            held.report();
        });
        let got = lines(&written);
        let sdk: Vec<_> = got
            .iter()
            .filter(|l| l.contains("invalid message"))
            .collect();
        assert_eq!(sdk.len(), BURST as usize, "{sdk:?}");
        assert_eq!(
            got.iter().filter(|l| l.contains("not the SDK's")).count(),
            1000
        );
        assert_eq!(
            got.iter()
                .filter(|l| l.contains("another statement"))
                .count(),
            1
        );
        let report: Vec<_> = got.iter().filter(|l| l.contains("held back")).collect();
        assert_eq!(report.len(), 1, "{report:?}");
        assert!(
            report[0].contains("997 more messages of foxglove::websocket::connected_client"),
            "{report:?}"
        );
    }

    #[test]
    fn the_next_message_let_through_says_how_many_were_held_back() {
        let written = Written::default();
        let bound = LogBound::new(written.clone());
        let w = written.clone();
        let fmt = tracing_subscriber::fmt::layer()
            .with_ansi(false)
            .with_writer(w);
        let shared = bound.0.clone();
        let subscriber = tracing_subscriber::registry().with(bound).with(fmt);
        tracing::subscriber::with_default(subscriber, || {
            for round in 0..2 {
                for i in 0..10 {
                    tracing::error!(target: "foxglove::x", "round {round} message {i}");
                }
                // The window runs out.
                for seen in shared.statements.lock().unwrap().values_mut() {
                    seen.since -= WINDOW;
                }
            }
        });
        let got = lines(&written);
        let held: Vec<_> = got.iter().filter(|l| l.contains("held back")).collect();
        assert_eq!(held.len(), 1, "{got:?}");
        assert!(held[0].contains("7 more messages of foxglove::x like the next"));
        let at = got.iter().position(|l| l.contains("held back")).unwrap();
        assert!(got[at + 1].contains("round 1 message 0"), "{got:?}");
    }
}
