//! `launch clean`: remove the shared memory of runs whose processes are all gone.

use super::Executable;
use protocol::shm::{RunEntry, RunId};

#[derive(Debug, Clone, clap::Args)]
pub struct Clean {
    /// Only list what would be removed.
    #[arg(long)]
    pub dry_run: bool,
}

/// Files younger than this may belong to a run that is starting: they are never stale.
const SETTLE: std::time::Duration = std::time::Duration::from_secs(2);

/// The namespaces on this machine with no live node, no running registered world and no file
/// touched in the last 2 s, and their files.
pub fn stale() -> Vec<(RunId, Vec<std::path::PathBuf>)> {
    let young = |p: &std::path::PathBuf| {
        std::fs::metadata(p)
            .and_then(|m| m.modified())
            .is_ok_and(|t| t.elapsed().is_ok_and(|age| age < SETTLE))
    };
    // A registered world that still runs protects its namespace even if listing its nodes
    // comes back empty.
    let registered: Vec<String> = RunEntry::all()
        .into_iter()
        .filter(RunEntry::world_process_alive)
        .map(|e| e.prefix)
        .collect();
    RunId::on_disk()
        .into_iter()
        .filter(|r| !registered.contains(&r.prefix()) && r.live_nodes() == 0)
        .map(|r| {
            let files = r.leftovers();
            (r, files)
        })
        .filter(|(_, f)| !f.is_empty() && !f.iter().any(young))
        .collect()
}

impl Executable for Clean {
    fn execute(self) -> anyhow::Result<()> {
        let live = RunId::on_disk().len() - stale().len();
        let mut files = 0;
        for (run, paths) in stale() {
            files += paths.len();
            for p in &paths {
                println!(
                    "{} {}",
                    if self.dry_run { "stale" } else { "removed" },
                    p.display()
                );
            }
            if !self.dry_run {
                run.remove_leftovers();
            }
        }
        for e in RunEntry::all().into_iter().filter(|e| !e.is_alive()) {
            if !self.dry_run {
                RunEntry::unregister(&e.run_id);
            }
            println!(
                "{} registry entry of run {}",
                if self.dry_run { "stale" } else { "removed" },
                e.run_id
            );
        }
        println!(
            "{files} stale file(s) {}; {live} namespace(s) with live processes left alone",
            if self.dry_run { "found" } else { "removed" }
        );
        Ok(())
    }
}
