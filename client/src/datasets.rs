//! `irl demos import --from minari|imitation` and `irl demos export --to
//! minari|imitation`: the datasets people already have, through the Python
//! package's irl.datasets (`python -m irl.datasets`).
//!
//! Why Python: Minari's layouts (HDF5, and Arrow partitioned by episode)
//! are whatever minari's own storage classes write, and those users have
//! minari installed already; reading them with minari itself keeps irl in
//! step with its releases, and keeps libhdf5 out of the irl binary.
//! imitation's folders are an Arrow stream that pyarrow reads.
//!
//! An import is written to a temporary file next to `--out`, loaded back
//! here with the server's own checks (`Demos::load`) and, when irl knows the
//! env, checked against its spaces; only then is it renamed into place, so
//! a refused import leaves nothing behind.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, bail};
use irl_core::demos::Demos;
use irl_core::space::Space;
use serde_json::json;

use crate::cli::{ExportFormat, ImportFormat, MinariFormat};

/// What an import reads and where it writes.
pub(crate) struct ImportRequest<'a> {
    pub(crate) format: ImportFormat,
    pub(crate) source: &'a Path,
    pub(crate) env: Option<&'a str>,
    pub(crate) out: &'a Path,
    pub(crate) python: &'a Path,
}

/// Imports a Minari dataset or imitation's folder into a demo file.
pub(crate) fn import(request: &ImportRequest) -> anyhow::Result<()> {
    let format = match request.format {
        ImportFormat::Minari => "minari",
        ImportFormat::Imitation => "imitation",
        ImportFormat::Csv => unreachable!("CSV is read in Rust (csv_import)"),
    };
    if let Some(folder) = request.out.parent().filter(|f| !f.as_os_str().is_empty() && !f.is_dir()) {
        bail!("--out: the folder {} does not exist", folder.display());
    }
    let env_spaces = request.env.and_then(known_spaces);
    if request.format == ImportFormat::Imitation && request.env.is_none() {
        bail!("--from imitation needs --env: imitation's folders do not name their environment");
    }
    let partial = partial_path(request.out);
    let mut args: Vec<String> = vec!["import".into(), "--from".into(), format.into(), path_arg(request.source)];
    args.extend(["--out".into(), path_arg(&partial)]);
    if let Some(env) = request.env {
        args.extend(["--env".into(), env.into()]);
    }
    if let (ImportFormat::Imitation, Some((obs, act))) = (request.format, &env_spaces) {
        args.extend(["--spaces".into(), json!({"observation_space": obs, "action_space": act}).to_string()]);
    }
    let result = run_python(request.python, &args).and_then(|printed| {
        let demos = Demos::load(&partial).map_err(|e| anyhow::anyhow!("{}: as imported: {e}", request.source.display()))?;
        if let Some((obs, act)) = &env_spaces {
            check_spaces(&demos, obs, act, request.source)?;
        }
        std::fs::rename(&partial, request.out).with_context(|| format!("writing {}", request.out.display()))?;
        Ok(printed)
    });
    if result.is_err() {
        let _ = std::fs::remove_file(&partial);
    }
    print!("{}", result?.replace(&path_arg(&partial), &path_arg(request.out)));
    Ok(())
}

/// What an export writes.
pub(crate) struct ExportRequest<'a> {
    pub(crate) file: &'a Path,
    pub(crate) to: ExportFormat,
    pub(crate) dataset_id: Option<&'a str>,
    pub(crate) root: Option<&'a Path>,
    pub(crate) data_format: MinariFormat,
    pub(crate) out: Option<&'a Path>,
    pub(crate) python: &'a Path,
}

/// Writes a demo file as a Minari dataset or imitation's folder.
pub(crate) fn export(request: &ExportRequest) -> anyhow::Result<()> {
    // Options of the other format would be ignored: refused instead.
    match request.to {
        ExportFormat::Minari if request.out.is_some() => bail!("--out is imitation's; a Minari dataset goes to --root/--dataset-id"),
        ExportFormat::Imitation if request.dataset_id.is_some() || request.root.is_some() => {
            bail!("--dataset-id and --root are Minari's; imitation's folder goes to --out")
        }
        _ => {}
    }
    // The server's checks first: a file it would refuse is not exported.
    Demos::load(request.file).map_err(|e| {
        let file = request.file.display().to_string();
        if e.to_string().contains(&file) { anyhow::anyhow!("{e}") } else { anyhow::anyhow!("{file}: {e}") }
    })?;
    let mut args = vec!["export".into(), path_arg(request.file), "--to".into()];
    match request.to {
        ExportFormat::Minari => {
            args.extend(["minari".into(), "--dataset-id".into(), request.dataset_id.unwrap_or_default().into()]);
            let format = if request.data_format == MinariFormat::Arrow { "arrow" } else { "hdf5" };
            args.extend(["--data-format".into(), format.into()]);
            if let Some(root) = request.root {
                args.extend(["--root".into(), path_arg(root)]);
            }
        }
        ExportFormat::Imitation => args.extend(["imitation".into(), "--out".into(), path_arg(request.out.unwrap_or(Path::new("")))]),
    }
    print!("{}", run_python(request.python, &args)?);
    Ok(())
}

/// The spaces of an env irl simulates itself; None for one it does not
/// know (an env served by a Python worker: gymnasium names its spaces).
fn known_spaces(env: &str) -> Option<(Space, Space)> {
    let probe = irl_core::envs::make(env, &Default::default()).ok()?;
    Some((probe.observation_space().clone(), probe.action_space().clone()))
}

fn check_spaces(demos: &Demos, obs: &Space, act: &Space, source: &Path) -> anyhow::Result<()> {
    let env = &demos.env_id;
    let (have, want) = (demos.observation_space.flat_dim(), obs.flat_dim());
    if have != want {
        bail!("{}: observations have {have} numbers, {env}'s {want}", source.display());
    }
    let (have, want) = (demos.action_space.describe(), act.describe());
    if have != want {
        bail!("{}: actions are {have}, {env}'s are {want}", source.display());
    }
    Ok(())
}

fn partial_path(out: &Path) -> PathBuf {
    let mut name = out.file_name().unwrap_or_default().to_os_string();
    name.push(".importing");
    out.with_file_name(name)
}

fn path_arg(path: &Path) -> String {
    path.to_string_lossy().into_owned()
}

/// Runs `python -m irl.datasets ARGS`; its standard output, or its own
/// words of refusal (it exits 2 with `irl.datasets: ...`).
fn run_python(python: &Path, args: &[String]) -> anyhow::Result<String> {
    let output = Command::new(python)
        .args(["-m", "irl.datasets"])
        .args(args)
        .output()
        .with_context(|| format!("running {} (the Python with the irl package: --python or IRL_PYTHON)", python.display()))?;
    let stderr = String::from_utf8_lossy(&output.stderr);
    if output.status.success() {
        return Ok(String::from_utf8_lossy(&output.stdout).into_owned());
    }
    if stderr.contains("No module named 'irl'") || stderr.contains("No module named irl\n") {
        bail!(
            "{} has no irl package: pip install './python[datasets]' from irl's repository (or point --python / IRL_PYTHON at a Python that has it)",
            python.display()
        );
    }
    match stderr.lines().find_map(|line| line.strip_prefix("irl.datasets: ")) {
        Some(refusal) => bail!("{refusal}"),
        None => bail!("python -m irl.datasets failed ({}):\n{stderr}", output.status),
    }
}
