//! Dead processes: a killed agent is found, braked and restarted, in lock-step and in real
//! time; a killed world takes its agents with it.

use super::*;

/// Lock-step (paced, so that kills land mid-run): without restarts, the world finds the dead
/// agent, brakes its robot and drops its edges, and the run completes.
#[test]
fn a_killed_agent_is_found_and_its_robot_braked() {
    let _one = tests::serial();
    let (dir, id, run, child) = paced16(
        "kill-never",
        "tunable",
        &["--restart-policy", "never"],
        1500,
    );
    let killed = kill9(agent_pid(&run, 3));
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let s = tests::summary(dir.path());
    let m = &s["modes"]["tunable"];
    assert_stable(m, baseline(SIXTEEN, "tunable"));
    let down = events(m, "down", 3);
    assert_eq!(down.len(), 1, "{:#}", m["faults"]);
    assert!(down[0]["detail"].as_str().unwrap().contains("process dead"));
    let detected = down[0]["unix_ms"].as_u64().unwrap() - killed;
    println!("detected robot 3's death {detected} ms after kill -9");
    assert!(detected < 2000, "detection took {detected} ms");
    assert_eq!(events(m, "exited", 3).len(), 1);
    assert!(events(m, "restarted", 3).is_empty());
    let down_at = down[0]["tick"].as_u64().unwrap();
    assert_eq!(
        m["faults"]["down_robot_ticks"].as_u64().unwrap(),
        m["ticks"].as_u64().unwrap() - down_at
    );
    assert!(m["energy"]["status_change"].as_f64().unwrap() != 0.0);
    tests::assert_clean(&id, &["tunable"]);
}

/// Guarded mode with restarts: one agent, then two at once, are killed; each is restarted,
/// rejoins with an empty tank and is taken back by its neighbours.
#[test]
fn killed_agents_are_restarted_and_taken_back() {
    let _one = tests::serial();
    let (dir, id, run, child) = paced16("kill-restart", "guarded", &[], 1500);
    kill9(agent_pid(&run, 3));
    std::thread::sleep(Duration::from_millis(1000));
    let (a, b) = (agent_pid(&run, 7), agent_pid(&run, 11));
    kill9(a);
    kill9(b);
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let s = tests::summary(dir.path());
    let m = &s["modes"]["guarded"];
    assert_stable(m, baseline(SIXTEEN, "guarded"));
    for robot in [3, 7, 11] {
        for kind in ["exited", "restarted", "down", "up"] {
            assert_eq!(
                events(m, kind, robot).len(),
                1,
                "robot {robot} {kind}: {}",
                serde_json::to_string(&m["faults"]["events"]).unwrap()
            );
        }
        let down = events(m, "down", robot)[0]["tick"].as_u64().unwrap();
        let up = events(m, "up", robot)[0]["tick"].as_u64().unwrap();
        assert!(up > down, "robot {robot} up at {up}, down at {down}");
    }
    let tanks = &m["energy"]["tanks"];
    // A robot that dies while it publishes leaves its share of the last step's scale change
    // unreported; its tank, lost with it, held that energy.
    let lost = m["faults"]["tank_lost"].as_f64().unwrap();
    assert!(
        tanks["unpaid_max"].as_f64().unwrap() <= lost + 1e-9,
        "{tanks:#}"
    );
    tests::assert_clean(&id, &["guarded"]);
}

/// Real time: a killed agent is found within the same bound, its robot held until then.
#[test]
fn real_time_finds_a_killed_agent() {
    let _one = tests::serial();
    let dir = tempfile::tempdir().unwrap();
    let id = tests::run_id("kill-rt");
    let run = format!("{id}-tunable");
    let short = [
        "-n",
        "16",
        "--duration",
        "20",
        "--set",
        "obstacle_offset=16",
    ];
    let child = launch(
        dir.path(),
        &id,
        &[
            &short[..],
            &["--mode", "tunable", "--sync", "realtime", "--rate", "1000"],
            &["--restart-policy", "never"],
        ]
        .concat(),
    );
    tests::wait_live(&run);
    // The agent is found first: on a loaded machine, its search must not eat into the run.
    let pid = agent_pid(&run, 5);
    std::thread::sleep(Duration::from_millis(1500));
    let killed = kill9(pid);
    let (status, err) = finish(child, Duration::from_secs(60));
    assert!(status.success(), "{err}");
    let m = &tests::summary(dir.path())["modes"]["tunable"];
    assert_eq!(m["complete"], true);
    assert!(m["min_pair_distance"].as_f64().unwrap() > DELTA_S);
    let down = events(m, "down", 5);
    assert_eq!(down.len(), 1, "{:#}", m["faults"]);
    let detected = down[0]["unix_ms"].as_u64().unwrap() - killed;
    println!("real time: detected robot 5's death {detected} ms after kill -9");
    assert!(detected < 2000, "detection took {detected} ms");
    let latency = &m["faults"]["input_latency"];
    assert!(latency["samples"].as_u64().unwrap() > 0, "{latency:#}");
    tests::assert_clean(&id, &["tunable"]);
}

/// Killing the world: the agents notice and exit by themselves, and launch says what failed.
#[test]
fn a_killed_world_takes_its_agents_with_it() {
    let _one = tests::serial();
    let (_dir, id, run, child) = paced16("kill-world", "tunable", &[], 1000);
    let world = *tests::world_processes(&run)
        .first()
        .expect("the world process");
    let killed = Instant::now();
    kill9(world);
    let (status, err) = finish(child, Duration::from_secs(30));
    assert!(!status.success());
    assert!(err.contains("the world of tunable failed"), "{err}");
    assert!(
        err.contains("SIGKILL") || err.contains("signal: 9"),
        "{err}"
    );
    println!(
        "launch reported the dead world after {:?}",
        killed.elapsed()
    );
    tests::assert_clean(&id, &["tunable"]);
}
