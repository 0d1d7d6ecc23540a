//! Property tests of the hosts file: no file makes its parser or its plan panic, every refusal
//! is one short line, and a plan that is made gives every robot to exactly one host.

use proptest::prelude::*;
use protocol::hosts::HostsFile;

fn name() -> impl Strategy<Value = String> {
    prop_oneof![
        8 => "[a-z][a-z0-9_-]{0,6}",
        1 => Just(String::new()),
        1 => "\\PC{0,40}",
    ]
}

fn endpoint() -> impl Strategy<Value = String> {
    prop_oneof![
        8 => (0u8..4, 0u16..3).prop_map(|(h, p)| format!("tcp/10.0.0.{h}:{}", 7447 + p)),
        1 => Just("tcp/10.0.0.1:0".to_string()),
        1 => Just("udp/10.0.0.1:7447".to_string()),
        1 => Just("tcp/[::1]:7447".to_string()),
        1 => "\\PC{0,20}",
    ]
}

/// One item of a robots list: an index, a range, or something that is neither.
fn item() -> impl Strategy<Value = String> {
    prop_oneof![
        4 => (0usize..24).prop_map(|r| r.to_string()),
        3 => (0usize..24, 0usize..24).prop_map(|(a, b)| format!("{a}-{b}")),
        1 => Just("18446744073709551616".to_string()),
        1 => Just("0-18446744073709551615".to_string()),
        1 => Just("-1".to_string()),
        1 => Just(" - ".to_string()),
        1 => "[0-9, -]{0,8}",
    ]
}

fn robots() -> impl Strategy<Value = Option<String>> {
    proptest::option::weighted(
        0.9,
        proptest::collection::vec(item(), 0..5).prop_map(|v| v.join(",")),
    )
}

fn host() -> impl Strategy<Value = (String, String, Option<String>)> {
    (name(), endpoint(), robots())
}

/// A hosts file's TOML, strings escaped as TOML basic strings.
fn file(
    world: &(String, String, Option<String>),
    hosts: &[(String, String, Option<String>)],
) -> String {
    let q = |s: &str| {
        let body: String = s
            .chars()
            .map(|c| match c {
                '"' | '\\' => format!("\\{c}"),
                c if c.is_control() => format!("\\u{:04X}", c as u32),
                c => c.to_string(),
            })
            .collect();
        format!("\"{body}\"")
    };
    let mut text = format!(
        "[world]\nname = {}\nendpoint = {}\n",
        q(&world.0),
        q(&world.1)
    );
    if let Some(r) = &world.2 {
        text.push_str(&format!("robots = {}\n", q(r)));
    }
    for (n, e, r) in hosts {
        text.push_str(&format!(
            "\n[[host]]\nname = {}\nendpoint = {}\n",
            q(n),
            q(e)
        ));
        if let Some(r) = r {
            text.push_str(&format!("robots = {}\n", q(r)));
        }
    }
    text
}

fn one_short_line(msg: &str) -> Result<(), TestCaseError> {
    prop_assert!(!msg.is_empty() && !msg.contains('\n'), "{msg:?}");
    prop_assert!(msg.chars().count() < 400, "{msg:?}");
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: std::env::var("PROPTEST_CASES").ok().and_then(|c| c.parse().ok()).unwrap_or(2000), failure_persistence: None, ..ProptestConfig::default() })]

    #[test]
    fn hosts_files_never_panic(
        world in (name(), endpoint(), proptest::option::weighted(0.1, "[0-9-]{0,4}")),
        hosts in proptest::collection::vec(host(), 0..4),
        junk in prop_oneof![9 => Just(String::new()), 1 => "\\PC{0,30}"],
        n in 0usize..24,
    ) {
        let mut text = file(&world, &hosts);
        text.push_str(&junk);
        let f = match HostsFile::parse(&text, "hosts.toml") {
            Ok(f) => f,
            Err(e) => return one_short_line(&e.to_string()),
        };
        match f.plan(n) {
            Ok(p) => {
                prop_assert_eq!(p.host_of.len(), n);
                let mut counted = vec![0; n];
                for h in 0..p.names.len() as u32 {
                    for r in p.robots_of(h) {
                        counted[r] += 1;
                        prop_assert_eq!(p.host_of[r], h);
                    }
                }
                prop_assert!(counted.iter().all(|&c| c == 1), "{counted:?}");
            }
            Err(e) => one_short_line(&e.to_string())?,
        }
    }
}
