//! `irl env trace` prints gymnasium-style JSON lines; bad actions are refused
//! with their index named, never a panic.

use irl_tests::*;

#[test]
fn trace_prints_reset_then_steps_and_stops_at_episode_end() {
    let tmp = TempDir::new("trace");
    // Always pushing right topples CartPole within a few dozen steps.
    let actions = write(tmp.path(), "actions.json", &format!("[{}]", vec!["1"; 200].join(",")));
    let out = ok(irl(&["env", "trace", "--env", "CartPole-v1", "--seed", "3", "--actions", actions.to_str().unwrap()]), "trace");
    let lines: Vec<serde_json::Value> = out.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(lines[0].as_object().unwrap().len(), 1, "first line is the reset observation only");
    assert_eq!(lines[0]["obs"].as_array().unwrap().len(), 4);
    let last = lines.last().unwrap();
    assert_eq!(last["terminated"], true);
    assert!(lines.len() > 5 && lines.len() < 200, "{} lines", lines.len());
    assert!(lines[1..lines.len() - 1].iter().all(|l| l["terminated"] == false && l["reward"] == 1.0));

    let limited = ok(irl(&["env", "trace", "--env", "CartPole-v1", "--seed", "3", "--actions", actions.to_str().unwrap(), "--steps", "2"]), "trace --steps");
    assert_eq!(limited.lines().count(), 3);

    let torques = write(tmp.path(), "torques.json", "[[0.5], [3.0]]");
    let pendulum = ok(irl(&["env", "trace", "--env", "Pendulum-v1", "--option", "g=9.81", "--seed", "1", "--actions", torques.to_str().unwrap()]), "pendulum");
    assert_eq!(pendulum.lines().count(), 3);
}

#[test]
fn bad_actions_and_options_are_named() {
    let tmp = TempDir::new("trace-bad");
    let cases = [
        ("CartPole-v1", "[0, 2]", "actions[1]"),
        ("CartPole-v1", "[[0.5]]", "actions[0]"),
        ("Pendulum-v1", "[[0.1], [0.1, 0.2]]", "actions[1]"),
        ("Pendulum-v1", "not json", "JSON array"),
    ];
    for (env, text, needle) in cases {
        let actions = write(tmp.path(), "a.json", text);
        let stderr = fails(irl(&["env", "trace", "--env", env, "--actions", actions.to_str().unwrap()]), text);
        assert!(stderr.contains(needle) && !stderr.contains("panicked"), "{text}: {stderr}");
    }
    let actions = write(tmp.path(), "a.json", "[0]");
    let stderr = fails(irl(&["env", "trace", "--env", "CartPole-v1", "--option", "gravity=1", "--actions", actions.to_str().unwrap()]), "bad option");
    assert!(stderr.contains("gravity") && stderr.contains("sutton_barto_reward"), "{stderr}");
    let stderr = fails(irl(&["env", "trace", "--env", "LunarLander-v9", "--actions", actions.to_str().unwrap()]), "unknown env");
    assert!(stderr.contains("CartPole-v1") && stderr.contains("Pendulum-v1"), "{stderr}");
}
