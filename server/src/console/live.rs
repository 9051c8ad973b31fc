//! The console's live view: a Pilot session (the same as JobService.Pilot)
//! whose frames reach the browser as server-sent events, and whose controls
//! come back as POSTs naming the session by an unguessable key.

use std::collections::HashMap;
use std::sync::Arc;

use axum::Json;
use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::sse::{Event, KeepAlive, Sse};
use axum::response::{IntoResponse, Response};
use dashmap::DashMap;
use futures::StreamExt;
use irl_proto::v1 as pb;
use serde_json::json;
use tokio::sync::mpsc;

use super::Console;
use super::api::{Events, error, failed};

/// The live sessions of this console, by key: where their controls go.
pub(super) type LiveSessions = Arc<DashMap<String, mpsc::Sender<pb::PilotControl>>>;

/// Forgets its session when the browser's stream ends (the session then
/// ends too: its controls channel closes).
struct Registered {
    key: String,
    sessions: LiveSessions,
}

impl Drop for Registered {
    fn drop(&mut self) {
        self.sessions.remove(&self.key);
    }
}

fn frame_json(f: &pb::PilotFrame) -> serde_json::Value {
    json!({
        "episode": f.episode, "step": f.step, "observation": f.observation, "action": f.action, "human": f.human,
        "observation_labels": f.observation_labels, "action_labels": f.action_labels,
        "episode_end": f.episode_end, "episode_return": f.episode_return, "episode_metrics": f.episode_metrics,
        "human_steps": f.human_steps, "intervention_steps": f.intervention_steps, "policy_version": f.policy_version,
    })
}

/// Opens a live session of job `id`: a `session` event with its key, then
/// a `frame` event per step (an `failed` event if the session fails).
pub(super) async fn open(
    State(console): State<Console>,
    Path(id): Path<String>,
    Query(q): Query<HashMap<String, String>>,
) -> Result<Events, Response> {
    let number = |name: &str| q.get(name).and_then(|v| v.parse::<f64>().ok());
    let start = pb::PilotStart {
        job_id: id,
        clock_speed: number("clock_speed").unwrap_or(1.0),
        seed: number("seed").unwrap_or(0.0) as u64,
        who: q.get("who").cloned().unwrap_or_else(|| "console".into()),
        episodes: 0,
    };
    let (controls_tx, controls) = mpsc::channel(64);
    let (_, frames) = crate::pilot::open(console.api.jobs.clone(), &console.api.pilots, start, controls).await.map_err(failed)?;
    let key = format!("{:032x}", rand::random::<u128>());
    console.live.insert(key.clone(), controls_tx);
    let registered = Registered { key: key.clone(), sessions: console.live.clone() };
    let first = futures::stream::once(async move { Ok(Event::default().event("session").data(json!({ "key": key }).to_string())) });
    let frames = frames.map(move |frame| {
        let _held = &registered;
        Ok(match frame {
            Ok(f) => Event::default().event("frame").data(frame_json(&f).to_string()),
            Err(status) => Event::default().event("failed").data(json!({ "error": status.message() }).to_string()),
        })
    });
    let events = first.chain(frames).take_until(console.closing.clone().cancelled_owned());
    Ok(Sse::new(events.boxed()).keep_alive(KeepAlive::default()))
}

#[derive(serde::Deserialize)]
pub(super) struct Control {
    take: bool,
    #[serde(default)]
    action: Vec<f32>,
    /// The episode the browser shows (PilotControl.episode).
    #[serde(default)]
    episode: u32,
}

/// Takes or gives back the controls of the session `key`.
pub(super) async fn control(State(console): State<Console>, Path(key): Path<String>, Json(c): Json<Control>) -> Response {
    let Some(session) = console.live.get(&key).map(|s| s.clone()) else {
        return error(StatusCode::NOT_FOUND, "no live session of that key (it ended)");
    };
    if c.action.len() > 4096 {
        return error(StatusCode::BAD_REQUEST, "action: too long");
    }
    match session.try_send(pb::PilotControl { take: c.take, action: c.action, episode: c.episode }) {
        Ok(()) => StatusCode::NO_CONTENT.into_response(),
        Err(mpsc::error::TrySendError::Full(_)) => error(StatusCode::TOO_MANY_REQUESTS, "controls sent faster than the session takes them"),
        Err(mpsc::error::TrySendError::Closed(_)) => error(StatusCode::NOT_FOUND, "the live session ended"),
    }
}
