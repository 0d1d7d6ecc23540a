//! Progress bars on stderr (only on a terminal): per mode, in simulated time, with ticks per second.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use protocol::{Mode, Scenario};
use std::io::IsTerminal;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

/// One bar per mode; inert when quiet or when stderr is not a terminal.
#[derive(Clone)]
pub struct Progress {
    bars: Vec<(Mode, ProgressBar)>,
    dt: f64,
    done: Arc<AtomicBool>,
}

impl Progress {
    pub fn new(scenario: &Scenario, modes: &[Mode], quiet: bool) -> Self {
        let show = !quiet && std::io::stderr().is_terminal();
        let multi = MultiProgress::with_draw_target(if show {
            ProgressDrawTarget::stderr()
        } else {
            ProgressDrawTarget::hidden()
        });
        let style = ProgressStyle::with_template(
            "{prefix:>8} [{bar:40.cyan/blue}] {msg} ({per_sec}, eta {eta})",
        )
        .expect("a valid template")
        .progress_chars("=> ");
        let bars = modes
            .iter()
            .map(|&m| {
                let b = multi.add(ProgressBar::new(scenario.ticks()));
                b.set_style(style.clone());
                b.set_prefix(m.as_str());
                (m, b)
            })
            .collect();
        Self {
            bars,
            dt: scenario.dt,
            done: Arc::new(AtomicBool::new(!show)),
        }
    }

    /// Whether anything is drawn.
    pub fn visible(&self) -> bool {
        !self.done.load(Ordering::Relaxed)
    }

    /// Mode `mode` has reached `tick`.
    pub fn set(&self, mode: Mode, tick: u64) {
        if let Some((_, b)) = self.bars.iter().find(|(m, _)| *m == mode) {
            b.set_position(tick);
            b.set_message(format!(
                "t = {:.1} / {:.1} s",
                tick as f64 * self.dt,
                b.length().unwrap_or(0) as f64 * self.dt
            ));
        }
    }

    pub fn finish(&self) {
        self.done.store(true, Ordering::Relaxed);
        for (_, b) in &self.bars {
            b.finish_and_clear();
        }
    }

    /// Follows the live runs `<base>-<mode>` by reading the latest snapshot tick, until finished.
    pub fn follow(&self, base: String) -> Option<std::thread::JoinHandle<()>> {
        if !self.visible() {
            return None;
        }
        let me = self.clone();
        Some(std::thread::spawn(move || {
            let mut taps: Vec<(Mode, crate::inspect::Inspector)> = Vec::new();
            while me.visible() {
                for (mode, _) in &me.bars {
                    if taps.iter().any(|(m, _)| m == mode) {
                        continue;
                    }
                    let id = format!("{base}-{mode}");
                    if let Some(e) = protocol::shm::RunEntry::live()
                        .into_iter()
                        .find(|e| e.run_id == id)
                        && let Ok(insp) = crate::inspect::Inspector::attach(e)
                    {
                        taps.push((*mode, insp));
                    }
                }
                for (mode, insp) in &taps {
                    if let Some(tick) = insp.latest_tick() {
                        me.set(*mode, tick);
                    }
                }
                std::thread::sleep(Duration::from_millis(200));
            }
        }))
    }
}
