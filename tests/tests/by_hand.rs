//! The `world` and `agent` programs started by hand, as a user would in separate terminals.

use protocol::shm::RunId;
use protocol::{Mode, ScenarioArgs, ScenarioOptions};
use std::process::{Command, Stdio};

#[test]
fn world_and_agents_started_by_hand_reproduce_the_in_process_run() {
    let id = tests::run_id("hand");
    let scenario = ["-n", "3", "--duration", "10", "--set", "obstacle_offset=16"];
    let world = Command::new(tests::bin("world"))
        .args(["--run-id", &id, "--mode", "tunable"])
        .args(scenario)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let agents: Vec<_> = (0..3)
        .map(|i| {
            Command::new(tests::bin("agent"))
                .args([
                    "--run-id",
                    &id,
                    "--mode",
                    "tunable",
                    "--robot",
                    &i.to_string(),
                ])
                .args(scenario)
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let out = world.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    for a in agents {
        let o = a.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(
            o.stderr.is_empty(),
            "agent warned: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    let args = ScenarioArgs {
        robots: Some(3),
        options: ScenarioOptions {
            duration: Some(10.0),
            sets: vec!["obstacle_offset=16".into()],
            ..ScenarioOptions::default()
        },
    };
    let reference =
        launch::inprocess::run_mode(&args.build().unwrap(), Mode::Tunable, None, 20).unwrap();
    let line = String::from_utf8_lossy(&out.stdout);
    assert!(
        line.contains(&reference.summary.trajectory_hash),
        "world printed {line}, in-process hash {}",
        reference.summary.trajectory_hash
    );
    let run = RunId::new(&id).unwrap();
    assert!(
        run.leftovers().is_empty(),
        "the world left {:?}",
        run.leftovers()
    );
}
