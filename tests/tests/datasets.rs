//! `irl demos import --from minari|imitation` and `irl demos export --to
//! minari|imitation` against files the other side wrote itself: Minari
//! datasets made by the minari package (hdf5 and arrow, Discrete and Box
//! actions; tests/python/minari_files.py) and imitation's folders made by
//! imitation's own `serialize.save` (tests/fixtures/imitation, made once
//! with make.py there). Each import holds what the writer's own reader
//! reads; each export is read back by minari itself (every array to 1e-6)
//! or has the column types imitation wrote. Bad input is refused naming the
//! dataset, episode and field, and leaves no file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use irl_core::demos::Demos;
use irl_tests::*;
use serde_json::Value;

/// `irl demos ARGS` with minari's root at `root` and the suite's Python.
fn demos_cli(root: &Path, args: &[&str]) -> Output {
    Command::new(bin("irl"))
        .arg("demos")
        .args(args)
        .env("MINARI_DATASETS_PATH", root)
        .env("IRL_PYTHON", python())
        .output()
        .expect("run irl demos")
}

/// tests/python/minari_files.py ARGS, as JSON.
fn minari_files(root: &Path, args: &[&str]) -> Value {
    let output = Command::new(python())
        .arg(python_script("minari_files.py"))
        .args(args)
        .env("MINARI_DATASETS_PATH", root)
        .output()
        .expect("run minari_files.py");
    serde_json::from_str(&ok(output, &format!("minari_files.py {args:?}"))).unwrap()
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/imitation").join(name)
}

/// Asserts that `demos` holds the episodes a writer's reader reported
/// (steps, ending, sums of each array, first and last observation): the
/// observations with the final one, as Minari and imitation keep T+1.
fn assert_holds(demos: &Demos, expected: &[Value], what: &str) {
    assert_eq!(demos.episodes.len(), expected.len(), "{what}: episodes");
    for (k, (episode, want)) in demos.episodes.iter().zip(expected).enumerate() {
        let close = |have: f64, key: &str| {
            let want = want[key].as_f64().unwrap();
            assert!((have - want).abs() <= 1e-4 * want.abs().max(1.0), "{what}, episode {k}: {key} {have}, expected {want}");
        };
        assert_eq!(episode.env_rewards.len() as u64, want["steps"].as_u64().unwrap(), "{what}, episode {k}: steps");
        let ended = want.get("terminated").or(want.get("terminal")).unwrap();
        assert_eq!(episode.terminated, ended.as_bool().unwrap(), "{what}, episode {k}: terminated");
        let sum = |xs: &[f32]| xs.iter().map(|&x| x as f64).sum::<f64>();
        close(sum(&episode.observations) + sum(&episode.final_observation), "obs_sum");
        close(sum(&episode.actions), "acts_sum");
        close(sum(&episode.env_rewards), "rews_sum");
        if let Some(success) = want.get("success").and_then(Value::as_f64) {
            let metric = episode.episode_metrics.iter().find(|(name, _)| name == "success");
            assert_eq!(metric.map(|(_, v)| *v), Some(success), "{what}, episode {k}: the last is_success info");
        }
        let obs_dim = demos.obs_dim();
        let rows = [(&episode.observations[..obs_dim], "first_obs"), (&episode.final_observation[..], "last_obs")];
        for (row, key) in rows {
            let want: Vec<f32> = want[key].as_array().unwrap().iter().map(|x| x.as_f64().unwrap() as f32).collect();
            assert_eq!(row, &want[..], "{what}, episode {k}: {key}");
        }
    }
}

#[test]
fn minari_datasets_that_minari_wrote_import_and_export_back() {
    let tmp = TempDir::new("minari");
    let root = tmp.path().join("minari");
    let made = minari_files(&root, &["make"]);
    for (dataset_id, report) in made.as_object().unwrap() {
        let file = tmp.path().join(format!("{}.safetensors", dataset_id.replace('/', "-")));
        let printed = ok(demos_cli(&root, &["import", "--from", "minari", dataset_id, "--out", file.to_str().unwrap()]), "import");
        assert!(printed.contains(&format!("of {}", report["env_id"].as_str().unwrap())), "{printed}");
        let demos = Demos::load(&file).unwrap();
        assert_eq!(demos.env_id, report["env_id"].as_str().unwrap());
        assert_holds(&demos, report["episodes"].as_array().unwrap(), dataset_id);

        // Back to Minari in the other layout, and minari reads what it wrote.
        let layout = if dataset_id.contains("hdf5") { "arrow" } else { "hdf5" };
        let back_id = format!("back/{}-v0", dataset_id.split('/').nth(1).unwrap().trim_end_matches("-v0"));
        let args = ["export", file.to_str().unwrap(), "--to", "minari", "--dataset-id", &back_id, "--data-format", layout];
        ok(demos_cli(&root, &args), "export");
        let same = minari_files(&root, &["same", dataset_id, &back_id]);
        assert_eq!(same["episodes"].as_u64().unwrap() as usize, demos.episodes.len(), "{dataset_id}: {same}");
        assert!(same["max_error"].as_f64().unwrap() < 1e-6, "{dataset_id}: {same}");
        assert_eq!(same["env_id"], report["env_id"], "{dataset_id}: the env_spec written back");
    }
}

#[test]
fn a_demo_files_success_metric_goes_to_minari_and_back() {
    let tmp = TempDir::new("minari-success");
    let root = tmp.path().join("minari");
    let pilot = tmp.path().join("pilot.safetensors");
    ok(irl(&["demos", "pilot", "--episodes", "4", "--seed", "3", "--out", pilot.to_str().unwrap()]), "pilot");
    ok(demos_cli(&root, &["export", pilot.to_str().unwrap(), "--to", "minari", "--dataset-id", "irl/pilot-v0"]), "export");
    let back = tmp.path().join("back.safetensors");
    ok(demos_cli(&root, &["import", "--from", "minari", "irl/pilot-v0", "--out", back.to_str().unwrap()]), "import");
    let success = |file: &Path| -> Vec<f64> {
        let demos = Demos::load(file).unwrap();
        demos.episodes.iter().map(|e| e.episode_metrics.iter().find(|(n, _)| n == "success").map(|(_, v)| *v).unwrap()).collect()
    };
    assert_eq!(success(&back), success(&pilot));
}

#[test]
fn imitations_own_files_import_and_export_back() {
    let tmp = TempDir::new("imitation");
    let expected = read_json(&fixture("expected.json"));
    for name in ["cartpole", "pendulum"] {
        let env = expected[name]["env_id"].as_str().unwrap();
        let file = tmp.path().join(format!("{name}.safetensors"));
        let source = fixture(name);
        let args = ["import", "--from", "imitation", source.to_str().unwrap(), "--env", env, "--out", file.to_str().unwrap()];
        ok(demos_cli(tmp.path(), &args), "import");
        let demos = Demos::load(&file).unwrap();
        assert_holds(&demos, expected[name]["trajectories"].as_array().unwrap(), name);

        // Exported, it has imitation's column types, and reads back the same.
        let folder = tmp.path().join(format!("{name}-exported"));
        ok(demos_cli(tmp.path(), &["export", file.to_str().unwrap(), "--to", "imitation", "--out", folder.to_str().unwrap()]), "export");
        let schema = minari_files(tmp.path(), &["schema", source.to_str().unwrap(), folder.to_str().unwrap()]);
        assert_eq!(schema["same"], true, "{name}: {schema}");
        let again = tmp.path().join(format!("{name}-again.safetensors"));
        let args = ["import", "--from", "imitation", folder.to_str().unwrap(), "--env", env, "--out", again.to_str().unwrap()];
        ok(demos_cli(tmp.path(), &args), "import the export");
        assert_eq!(Demos::load(&again).unwrap(), demos, "{name}: the round trip");
    }
}

#[test]
fn bad_datasets_are_refused_naming_the_field_and_leave_no_file() {
    let tmp = TempDir::new("bad-datasets");
    let root = tmp.path().join("minari");
    let broken = minari_files(&root, &["broken"]);
    let out = tmp.path().join("out.safetensors");
    let out_arg = out.to_str().unwrap();
    let pendulum = fixture("pendulum");
    let cases: [(Vec<&str>, &str); 5] = [
        (
            vec!["import", "--from", "minari", broken["dataset_id"].as_str().unwrap(), "--out", out_arg],
            "episode 1: 8 actions for 9 rewards",
        ),
        (vec!["import", "--from", "minari", "made/none-v0", "--out", out_arg], "made/none-v0: neither a folder nor a dataset id"),
        (
            vec!["import", "--from", "imitation", pendulum.to_str().unwrap(), "--env", "CartPole-v1", "--out", out_arg],
            "trajectory 0: obs have 3 numbers, the observation space 4",
        ),
        (vec!["import", "--from", "imitation", pendulum.to_str().unwrap(), "--out", out_arg], "--from imitation needs --env"),
        (vec!["import", "--from", "imitation", root.to_str().unwrap(), "--env", "Pendulum-v1", "--out", out_arg], "no state.json"),
    ];
    for (args, says) in cases {
        let stderr = fails(demos_cli(&root, &args), &format!("{args:?}"));
        assert!(stderr.contains(says), "{args:?}: expected {says:?} in: {stderr}");
        assert!(!out.exists() && !tmp.path().join("out.safetensors.importing").exists(), "{args:?} left a file");
    }

    // A Minari dataset of CartPole imported as Pendulum: the spaces differ.
    let made = minari_files(&root, &["make"]);
    let id = made.as_object().unwrap().keys().find(|id| id.contains("cartpole")).unwrap().clone();
    let stderr =
        fails(demos_cli(&root, &["import", "--from", "minari", &id, "--env", "Pendulum-v1", "--out", out_arg]), "import as another env");
    assert!(stderr.contains("observations have 4 numbers, Pendulum-v1's 3"), "{stderr}");
    assert!(!out.exists(), "a refused import left {}", out.display());

    // An export to a folder that exists, or of a file that is no demo file.
    let folder = tmp.path().join("exists");
    std::fs::create_dir(&folder).unwrap();
    let good = tmp.path().join("good.safetensors");
    ok(demos_cli(&root, &["import", "--from", "minari", &id, "--out", good.to_str().unwrap()]), "import");
    let stderr = fails(
        demos_cli(&root, &["export", good.to_str().unwrap(), "--to", "imitation", "--out", folder.to_str().unwrap()]),
        "export over a folder",
    );
    assert!(stderr.contains("exists already"), "{stderr}");
    // A Python without the irl package (no site-packages at all): said so,
    // with what to install.
    let bare_python = write(tmp.path(), "bare-python", "#!/bin/sh\nexec python3 -I -S \"$@\"\n");
    std::fs::set_permissions(&bare_python, std::os::unix::fs::PermissionsExt::from_mode(0o755)).unwrap();
    let bare = Command::new(bin("irl"))
        .args(["demos", "export", good.to_str().unwrap(), "--to", "imitation", "--out", tmp.path().join("bare").to_str().unwrap()])
        .args(["--python", bare_python.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = fails(bare, "export with a Python that has no irl");
    assert!(stderr.contains("has no irl package: pip install './python[datasets]'"), "{stderr}");
    // A malformed dataset id, or one that climbs out of the root: refused
    // before minari makes a folder.
    for id in ["badid", "x/../../escape-v0"] {
        let stderr = fails(demos_cli(&root, &["export", good.to_str().unwrap(), "--to", "minari", "--dataset-id", id]), id);
        assert!(stderr.contains("--dataset-id") && stderr.contains("namespace/name-v0"), "{id}: {stderr}");
    }
    assert!(!root.join("badid").exists() && !tmp.path().join("escape-v0").exists(), "a refused id left a folder");
    let not_demos = write(tmp.path(), "notes.safetensors", "not a demo file");
    let stderr =
        fails(demos_cli(&root, &["export", not_demos.to_str().unwrap(), "--to", "minari", "--dataset-id", "x/y-v0"]), "export of no demos");
    assert!(stderr.contains("notes.safetensors"), "{stderr}");
}
