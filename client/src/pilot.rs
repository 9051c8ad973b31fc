//! `irl pilot JOB --scripted`: a scripted person in the mixed-initiative
//! loop (JobService.Pilot). It watches the job's policy fly uav-landing
//! live, takes the controls when the craft drifts off the pad track and
//! gives them back once it is on it again; what it flies joins the job's
//! expert data. For tests and benchmarks, and as the example of the API a
//! teleop rig would use.

use irl_core::envs::uav_pilot::{Intervener, PilotParams, ScriptedPilot};
use irl_proto::v1 as pb;
use tokio::sync::mpsc;

use crate::cli::Pilot;
use crate::remote::{Remote, connect, describe};

/// The seconds one uav-landing step stands for.
const STEP_SECONDS: f64 = 0.1;

/// `irl pilot`.
pub(crate) async fn command(args: &Pilot, remote: &Remote) -> anyhow::Result<()> {
    let mut client = connect(remote).await?;
    let (inputs, rx) = mpsc::channel(64);
    let start = pb::PilotStart {
        job_id: args.job_id.clone(),
        clock_speed: args.clock_speed,
        seed: args.seed,
        who: "scripted pilot".into(),
        episodes: args.episodes,
    };
    inputs.send(pb::PilotInput { msg: Some(pb::pilot_input::Msg::Start(start)) }).await?;
    let mut frames = client
        .pilot(tokio_stream::wrappers::ReceiverStream::new(rx))
        .await
        .map_err(|s| anyhow::anyhow!("pilot: {}", describe(&s)))?
        .into_inner();
    let mut watcher = Intervener::new(args.take_over_at, args.hand_back_at);
    let mut pilot = ScriptedPilot::new(PilotParams::default(), args.seed);
    let (mut holding, mut flown_steps) = (false, 0u64);
    while let Some(frame) = frames.message().await.map_err(|s| anyhow::anyhow!("pilot: {}", describe(&s)))? {
        if frame.episode_end {
            flown_steps += frame.human_steps as u64;
            report(&frame, args.json);
            continue;
        }
        if frame.observation.len() != irl_core::envs::uav_landing::OBS_DIM {
            anyhow::bail!("the scripted pilot flies uav-landing: this job's observations have {} numbers", frame.observation.len());
        }
        if frame.step == 0 {
            watcher.start_episode();
            pilot.start_episode();
        }
        // The pilot always watches (its reaction delay needs the frames).
        let command = pilot.act(&frame.observation);
        let holds = watcher.holds(&frame.observation);
        if holds || holding {
            let action = if holds { command.to_vec() } else { vec![] };
            let control = pb::PilotControl { take: holds, action, episode: frame.episode };
            inputs.send(pb::PilotInput { msg: Some(pb::pilot_input::Msg::Control(control)) }).await?;
        }
        holding = holds;
    }
    let seconds = flown_steps as f64 * STEP_SECONDS / args.clock_speed;
    if args.json {
        println!("{}", serde_json::json!({ "human_steps": flown_steps, "human_seconds": seconds }));
    } else {
        println!("the pilot held the controls for {flown_steps} steps, {seconds:.1} s of its time");
    }
    Ok(())
}

fn report(end: &pb::PilotFrame, json: bool) {
    let metric = |name: &str| end.episode_metrics.get(name).copied();
    if json {
        let line = serde_json::json!({
            "episode": end.episode, "steps": end.step, "human_steps": end.human_steps, "return": end.episode_return,
            "success": metric("success"), "touchdown_error": metric("touchdown_error"),
            "intervention_steps": end.intervention_steps, "policy_version": end.policy_version,
        });
        println!("{line}");
    } else {
        println!(
            "episode {}: {} steps, {} flown by the pilot; return {:.2}, success {}, touchdown error {} m; the job holds {} intervention steps",
            end.episode,
            end.step,
            end.human_steps,
            end.episode_return,
            metric("success").map_or("-".into(), |v| format!("{v}")),
            metric("touchdown_error").map_or("-".into(), |v| format!("{v:.3}")),
            end.intervention_steps
        );
    }
}
