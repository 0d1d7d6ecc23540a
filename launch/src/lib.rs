//! The user's entry point: resolves a scenario, runs it on a transport, writes and reports results.

pub mod bench;
pub mod command;
pub mod export;
pub mod figures;
#[cfg(feature = "hosts")]
pub mod hosts;
#[cfg(not(feature = "hosts"))]
#[path = "hosts_off.rs"]
pub mod hosts;
pub mod inprocess;
pub mod inspect;
pub mod limits;
pub mod log_bound;
pub mod multiprocess;
pub mod output;
pub mod program;
pub mod progress;
pub mod report;
pub mod republish;
pub mod seal;
pub mod supervisor;
pub mod sweep;
pub mod view;

pub use report::{RunSummary, Transport};
