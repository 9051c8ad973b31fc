//! uav-landing from the command line: the teleop view flown through a
//! pseudo-terminal (tmux), the scripted pilot's demo set, CSV pilot logs
//! (bad ones refused with row and column, nothing half-written), and
//! cloning the pilot.

use std::process::Command;
use std::time::{Duration, Instant};

use irl_tests::*;

fn tmux(args: &[&str]) -> String {
    let out = Command::new("tmux").args(args).output().expect("tmux is installed (scripts/setup.sh)");
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A tmux server of its own (-L), so tests never touch a user's sessions.
struct Tmux {
    socket: String,
}

impl Tmux {
    fn start(label: &str, command: &str) -> Self {
        let socket = format!("irl-test-{label}-{}", std::process::id());
        let t = Self { socket };
        tmux(&["-L", &t.socket, "new-session", "-d", "-s", "t", "-x", "110", "-y", "40"]);
        tmux(&["-L", &t.socket, "set-option", "-t", "t", "remain-on-exit", "on"]);
        t.keys(&[command, "Enter"]);
        t
    }
    fn keys(&self, keys: &[&str]) {
        let mut args = vec!["-L", &self.socket, "send-keys", "-t", "t"];
        args.extend_from_slice(keys);
        tmux(&args);
    }
    fn screen(&self) -> String {
        tmux(&["-L", &self.socket, "capture-pane", "-p", "-t", "t"])
    }
    fn wait_for(&self, what: &str, timeout: Duration, check: impl Fn(&str) -> bool) -> String {
        let started = Instant::now();
        loop {
            let screen = self.screen();
            if check(&screen) {
                return screen;
            }
            assert!(started.elapsed() < timeout, "timed out waiting for {what}; screen:\n{screen}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

impl Drop for Tmux {
    fn drop(&mut self) {
        tmux(&["-L", &self.socket, "kill-server"]);
    }
}

fn demo_info(path: &std::path::Path) -> String {
    ok(irl(&["demos", "info", path.to_str().unwrap()]), "demos info")
}

#[test]
fn teleop_shows_the_flight_takes_keys_and_keeps_only_completed_episodes() {
    let tmp = TempDir::new("teleop");
    let out = tmp.path().join("flown.safetensors");
    // Twice real time: an episode takes 3-5 s of wall time.
    let command = format!("{} demos teleop --episodes 3 --option clock_speed=2 --out {}", bin("irl").display(), out.display());
    let term = Tmux::start("teleop", &command);
    let screen = term.wait_for("the teleop view", Duration::from_secs(10), |s| s.contains("uav-landing teleop  episode 1/3"));
    assert!(screen.contains("altitude") && screen.contains("to pad") && screen.contains('O') && screen.contains('+'), "{screen}");

    // Holding "up" (repeats) leans forward: the pitch command shows it.
    term.keys(&["Up", "Up", "Up"]);
    term.wait_for("the pitch command", Duration::from_secs(2), |s| s.contains("pitch +0.6"));

    // The first episode ends by itself (the descent controller lands it) and
    // is saved at once.
    term.wait_for("episode 2", Duration::from_secs(20), |s| s.contains("episode 2/3  kept 1"));
    assert!(demo_info(&out).contains("episodes: 1,"));

    // Quitting mid-episode keeps the completed one only.
    term.keys(&["q"]);
    let screen = term.wait_for("the exit message", Duration::from_secs(5), |s| s.contains("kept 1 completed episodes"));
    assert!(!screen.contains("panicked"), "{screen}");
    let info = demo_info(&out);
    assert!(info.contains("episodes: 1,") && info.contains("success: mean") && info.contains("touchdown_error: mean"), "{info}");
}

#[test]
fn teleop_refuses_an_unclocked_simulator() {
    let tmp = TempDir::new("teleop-clock");
    let out = tmp.path().join("x.safetensors");
    let stderr = fails(irl(&["demos", "teleop", "--option", "clock_speed=0", "--out", out.to_str().unwrap()]), "clock_speed 0");
    assert!(stderr.contains("clock_speed"), "{stderr}");
    assert!(!out.exists());
}

const COLUMNS: &str =
    "episode,x,y,z,vx,vy,vz,roll,pitch,yaw,roll_rate,pitch_rate,yaw_rate,pad_dx,pad_dy,pad_radius,roll_rate_command,pitch_rate_command";

fn csv_row(episode: &str, k: usize) -> String {
    let z = 3.0 - 0.3 * k as f64;
    format!("{episode},0.5,-0.2,{z},0.1,0,-0.3,0,0,0,0,0,0,-0.5,0.2,0.5,0.1,-0.1")
}

#[test]
fn csv_logs_import_and_bad_ones_are_refused_with_row_and_column() {
    let tmp = TempDir::new("csv");
    let mut rows = vec![COLUMNS.to_string()];
    rows.extend((0..4).map(|k| csv_row("flight-1", k)));
    rows.extend((0..3).map(|k| csv_row("flight-2", k)));
    let good = write(tmp.path(), "good.csv", &(rows.join("\n") + "\n"));
    let out = tmp.path().join("good.safetensors");
    ok(irl(&["demos", "import", "--csv", good.to_str().unwrap(), "--out", out.to_str().unwrap()]), "import");
    // 2 episodes; each one's last row is its final observation: 3 + 2 steps.
    assert!(demo_info(&out).contains("episodes: 2, steps: 5"), "{}", demo_info(&out));

    let with = |row: usize, column: &str, value: &str| -> String {
        let names: Vec<&str> = COLUMNS.split(',').collect();
        let c = names.iter().position(|n| *n == column).unwrap();
        let mut lines = rows.clone();
        let mut cells: Vec<String> = lines[row].split(',').map(String::from).collect();
        cells[c] = value.to_string();
        lines[row] = cells.join(",");
        lines.join("\n") + "\n"
    };
    let misnamed_vy =
        [COLUMNS.replace(",vy,", ",vy_typo,")].into_iter().chain(rows[1..].iter().cloned()).collect::<Vec<_>>().join("\n") + "\n";
    let cases = [
        ("not-a-number", with(3, "vx", "fast"), vec!["row 3", "'vx'", "'fast'"]),
        ("nan", with(2, "pitch", "NaN"), vec!["row 2", "'pitch'", "finite"]),
        ("infinite", with(5, "roll_rate_command", "inf"), vec!["row 5", "'roll_rate_command'"]),
        ("missing-column", misnamed_vy, vec!["missing columns: vy"]),
        (
            "resumed-episode",
            rows.iter().cloned().chain([csv_row("flight-1", 9)]).collect::<Vec<_>>().join("\n") + "\n",
            vec!["row 8", "'episode'", "flight-1"],
        ),
        ("empty-cell", with(1, "z", ""), vec!["row 1", "'z'"]),
    ];
    for (label, text, needles) in cases {
        let csv = write(tmp.path(), &format!("{label}.csv"), &text);
        let target = tmp.path().join(format!("{label}.safetensors"));
        let stderr = fails(irl(&["demos", "import", "--csv", csv.to_str().unwrap(), "--out", target.to_str().unwrap()]), label);
        for needle in needles {
            assert!(stderr.contains(needle), "{label}: {needle} not in {stderr}");
        }
        assert!(!stderr.contains("panicked"), "{label}: {stderr}");
        assert!(!target.exists(), "{label}: a file was written");
    }
}

#[test]
fn the_scripted_pilot_lands_most_of_100_and_cloning_it_lands_more() {
    let tmp = TempDir::new("pilot");
    let demos = tmp.path().join("pilot.safetensors");
    let printed = ok(irl(&["demos", "pilot", "--episodes", "100", "--seed", "0", "--out", demos.to_str().unwrap()]), "pilot");
    // Seeds 0-99 (docs/ENVIRONMENTS.md): success rate 0.77, touchdown error 0.361 m.
    assert!(printed.contains("success rate 0.770") && printed.contains("touchdown error 0.361"), "{printed}");

    // BC from those 100 demos, evaluated on 200 unseen starts: the clone has
    // no reaction delay and no noise, so it lands more often and closer.
    let job = write(
        tmp.path(),
        "bc.toml",
        &format!(
            "name = \"bc-uav\"\nalgo = \"bc\"\nseed = 1\n[env]\nid = \"uav-landing\"\nclock_speed = 0.0\n[demos]\npath = \"{}\"\n[eval]\nfinal_episodes = 200\n",
            demos.display()
        ),
    );
    let out_dir = tmp.path().join("bc-out");
    ok(irl(&["run", job.to_str().unwrap(), "--out", out_dir.to_str().unwrap()]), "bc run");
    let summary = read_json(&out_dir.join("summary.json"));
    let (success, error) = (
        summary["final_episode_metrics"]["success"].as_f64().unwrap(),
        summary["final_episode_metrics"]["touchdown_error"].as_f64().unwrap(),
    );
    let (pilot_success, pilot_error) = (
        summary["expert_episode_metrics"]["success"].as_f64().unwrap(),
        summary["expert_episode_metrics"]["touchdown_error"].as_f64().unwrap(),
    );
    assert!((pilot_success - 0.77).abs() < 1e-9, "{summary}");
    assert!(success > pilot_success && error < pilot_error, "clone {success} / {error} m against pilot {pilot_success} / {pilot_error} m");
}

#[test]
fn gail_from_the_pilots_lands_more_often_and_closer_than_they_do() {
    let tmp = TempDir::new("gail-uav");
    let demos = tmp.path().join("pilot.safetensors");
    ok(irl(&["demos", "pilot", "--episodes", "100", "--seed", "0", "--out", demos.to_str().unwrap()]), "pilot");
    // The example job, cut to 30 iterations (seed 2 beat the pilots at
    // iteration 15 in docs/RESULTS.md), scored on 200 unseen starts.
    let example = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../examples/gail-uav-landing.toml")).unwrap();
    let job_text = example
        .replace("path = \"../runs/demos/uav-pilot-100.safetensors\"", &format!("path = \"{}\"", demos.display()))
        .replace("max_iterations = 150", "max_iterations = 30")
        .replace("seed = 1\n", "seed = 2\n");
    assert!(job_text.contains("max_iterations = 30") && job_text.contains(&demos.display().to_string()), "the example changed: {job_text}");
    let job = write(tmp.path(), "gail.toml", &job_text);
    let out_dir = tmp.path().join("out");
    ok(irl(&["run", job.to_str().unwrap(), "--out", out_dir.to_str().unwrap()]), "gail run");
    let summary = read_json(&out_dir.join("summary.json"));
    let metric = |table: &str, name: &str| summary[table][name].as_f64().unwrap();
    let (success, error) = (metric("final_episode_metrics", "success"), metric("final_episode_metrics", "touchdown_error"));
    let (pilot_success, pilot_error) = (metric("expert_episode_metrics", "success"), metric("expert_episode_metrics", "touchdown_error"));
    eprintln!("GAIL: success {success}, touchdown error {error} m; pilots {pilot_success}, {pilot_error} m");
    assert!(success > pilot_success && error < pilot_error, "GAIL {success} / {error} m against pilots {pilot_success} / {pilot_error} m");

    // The learning curves get a panel per episode metric: return, success,
    // touchdown error and the discriminator's loss, 480 + 3 x 320 pixels tall.
    let curves = tmp.path().join("curves.png");
    ok(irl(&["plot", "curves", out_dir.to_str().unwrap(), "--out", curves.to_str().unwrap()]), "plot curves");
    let png = std::fs::read(&curves).unwrap();
    let height = u32::from_be_bytes(png[20..24].try_into().unwrap());
    assert_eq!(height, 1440, "PNG height");
}

/// A PNG's width and height, from its IHDR chunk.
fn png_size(path: &std::path::Path) -> (u32, u32) {
    let bytes = std::fs::read(path).unwrap();
    assert_eq!(&bytes[1..4], b"PNG", "{} is no PNG", path.display());
    let at = |i: usize| u32::from_be_bytes(bytes[i..i + 4].try_into().unwrap());
    (at(16), at(20))
}

#[test]
fn demos_show_draws_a_camera_episode_as_a_strip_of_frames_and_refuses_a_file_without_one() {
    let tmp = TempDir::new("demos-show");
    let demos = tmp.path().join("camera.safetensors");
    let option = r#"camera={"width":32,"height":32}"#;
    ok(irl(&["demos", "pilot", "--episodes", "1", "--option", option, "--out", demos.to_str().unwrap()]), "pilot");
    let png = tmp.path().join("strip.png");
    ok(irl(&["demos", "show", demos.to_str().unwrap(), "--frames", "5", "--out", png.to_str().unwrap()]), "show");
    // Five 32-pixel frames drawn 4 times over (128 px), 6 px apart, a 24 px label band.
    assert_eq!(png_size(&png), (6 + 5 * (128 + 6), 6 + 128 + 24));
    let flat = tmp.path().join("flat.safetensors");
    ok(irl(&["demos", "pilot", "--episodes", "1", "--out", flat.to_str().unwrap()]), "pilot");
    let refused = fails(irl(&["demos", "show", flat.to_str().unwrap(), "--out", png.to_str().unwrap()]), "show a vector file");
    assert!(refused.contains("observes Box(15): no camera frames to show"), "{refused}");
    let too_many = fails(irl(&["demos", "show", demos.to_str().unwrap(), "--frames", "99", "--out", png.to_str().unwrap()]), "99 frames");
    assert!(too_many.contains("--frames 99: from 1 to 32"), "{too_many}");
}
