//! `launch bench --sweep`: a study's cases per second on one core and on every core, in the same
//! invocation, and the process's memory over a study several times longer.

use super::memory::proc_kb;
use crate::sweep::{self, Axis, Base, Study};
use protocol::Mode;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::sync::atomic::AtomicBool;

/// The figures of the sweep benchmark.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepBench {
    pub machine: super::MachineInfo,
    pub cores: usize,
    /// Cases of each timed study (a case runs every mode of the base scenario).
    pub cases: usize,
    pub modes: Vec<Mode>,
    pub cases_per_s_one_job: f64,
    pub cases_per_s_all_jobs: f64,
    /// (cases/s on all cores) / (cases/s on one) / cores.
    pub parallel_efficiency: f64,
    /// The process's resident set after the first study, and after a study `longer` times
    /// as long on every core, bytes.
    pub rss_after_first: u64,
    pub rss_after_longer: u64,
    pub longer: usize,
    pub peak_rss: u64,
}

/// A study of `cases` seeds of `base` into `dir`, on `jobs` jobs: cases per second.
fn timed(
    base: &Base,
    cases: usize,
    first_seed: usize,
    jobs: usize,
    dir: &Path,
) -> anyhow::Result<f64> {
    let study = Study {
        base: base.clone(),
        axes: vec![Axis::parse(&format!(
            "seed={first_seed}-{}",
            first_seed + cases - 1
        ))?],
        modes: vec![Mode::Nominal, Mode::Tunable],
    };
    // A study of its own each time: a directory left by an earlier bench would be resumed.
    if dir.exists() {
        std::fs::remove_dir_all(dir)?;
    }
    let stop = AtomicBool::new(false);
    let opts = sweep::RunOptions {
        jobs,
        shard: None,
        quiet: true,
        stop: &stop,
    };
    let o = sweep::run(sweep::check(&study)?, dir, opts)?;
    Ok(o.run_now as f64 / o.wall_s.max(1e-9))
}

/// Runs the benchmark's studies under `dir`.
pub fn sweep_bench(base: &Base, cases: usize, dir: &Path) -> anyhow::Result<SweepBench> {
    let cores = std::thread::available_parallelism().map_or(1, usize::from);
    let rss = || proc_kb("/proc/self/status".into(), "VmRSS:");
    let one = timed(base, cases, 1, 1, &dir.join("one-job"))?;
    let all = timed(base, cases, 1, cores, &dir.join("all-jobs"))?;
    let rss_after_first = rss();
    let longer = 5;
    timed(base, longer * cases, 1_000, cores, &dir.join("longer"))?;
    Ok(SweepBench {
        machine: super::MachineInfo::read(),
        cores,
        cases,
        modes: vec![Mode::Nominal, Mode::Tunable],
        cases_per_s_one_job: one,
        cases_per_s_all_jobs: all,
        parallel_efficiency: all / one.max(1e-9) / cores as f64,
        rss_after_first,
        rss_after_longer: rss(),
        longer,
        peak_rss: proc_kb("/proc/self/status".into(), "VmHWM:"),
    })
}

/// The benchmark's table.
pub fn sweep_table(b: &SweepBench) -> String {
    let mb = |v: u64| v as f64 / (1 << 20) as f64;
    format!(
        "sweep: {} cases ({} each), {} cores\n  cases/s on 1 job        {:>10.2}\n  cases/s on {} jobs       {:>10.2}\n  parallel efficiency     {:>9.1} %\n  RSS after the study     {:>8.1} MB\n  RSS after {}× as many   {:>8.1} MB (peak {:.1} MB)\n",
        b.cases,
        b.modes
            .iter()
            .map(|m| m.as_str())
            .collect::<Vec<_>>()
            .join(" + "),
        b.cores,
        b.cases_per_s_one_job,
        b.cores,
        b.cases_per_s_all_jobs,
        100.0 * b.parallel_efficiency,
        mb(b.rss_after_first),
        b.longer,
        mb(b.rss_after_longer),
        mb(b.peak_rss)
    )
}
