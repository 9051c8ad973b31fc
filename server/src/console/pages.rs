//! The console's pages: HTML rendered with what JobService says now;
//! assets/console.js keeps them live from the event streams.

use axum::extract::{Path, Query, State};
use axum::http::StatusCode;
use axum::response::{Html, IntoResponse, Response};
use irl_proto::v1 as pb;

use super::Console;
use super::api::{get_job, is_final, list_jobs, list_workers};

/// `text` safe inside HTML text and attribute values.
pub(super) fn escape(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    for c in text.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            c => out.push(c),
        }
    }
    out
}

/// `text` as one URL query value.
pub(super) fn url_encode(text: &str) -> String {
    text.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' | b'~' | b'/' => (b as char).to_string(),
            b => format!("%{b:02X}"),
        })
        .collect()
}

/// A whole page: the navigation, then `body`; `page` names it for the script.
fn layout(title: &str, page: &str, data: &str, body: &str) -> Html<String> {
    Html(format!(
        r#"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title} · irl</title><link rel="stylesheet" href="/assets/console.css"></head>
<body data-page="{page}" {data}>
<nav><a class="brand" href="/">irl</a><a href="/">Jobs</a><a href="/workers">Workers</a><a href="/submit">Submit a job</a>
<span id="live" class="live" title="live updates">●</span></nav>
<main>{body}</main>
<script src="/assets/console.js"></script></body></html>"#,
        title = escape(title),
    ))
}

fn unavailable(status: tonic::Status) -> Response {
    let code = if status.code() == tonic::Code::NotFound { StatusCode::NOT_FOUND } else { StatusCode::INTERNAL_SERVER_ERROR };
    (code, layout("Error", "error", "", &format!("<h1>Error</h1><p class=\"error\">{}</p>", escape(status.message())))).into_response()
}

fn state_name(info: &pb::JobInfo) -> String {
    super::api::job_json(info)["state"].as_str().unwrap_or("unknown").to_string()
}

/// One row of the jobs table (console.js renders the same from events).
fn job_row(info: &pb::JobInfo) -> String {
    let j = super::api::job_json(info);
    let p = &j["progress"];
    let number = |v: &serde_json::Value, digits: usize| v.as_f64().map_or("–".to_string(), |x| format!("{x:.digits$}"));
    format!(
        "<tr data-job=\"{id}\"><td><a href=\"/jobs/{id}\">{id}</a></td><td>{name}</td><td class=\"state {state}\">{state}</td><td>{algo}</td><td>{env}</td>\
         <td class=\"num\">{it}</td><td class=\"num\">{steps}</td><td class=\"num\">{ret}</td><td class=\"num\">{norm}</td><td class=\"num\">{workers}</td></tr>",
        id = escape(&info.job_id),
        name = escape(&info.name),
        state = state_name(info),
        algo = escape(&info.algo),
        env = escape(&info.env_id),
        it = p["iteration"],
        steps = p["env_steps"],
        ret = number(&p["eval_return_mean"], 1),
        norm = number(&p["normalized_return"], 3),
        workers = info.workers,
    )
}

pub(super) async fn jobs(State(console): State<Console>) -> Response {
    let jobs = match list_jobs(&console).await {
        Ok(jobs) => jobs,
        Err(status) => return unavailable(status),
    };
    let rows: String = jobs.iter().rev().map(job_row).collect();
    let body = format!(
        "<h1>Jobs</h1><table id=\"jobs\"><thead><tr><th>job</th><th>name</th><th>state</th><th>algo</th><th>env</th>\
         <th>iteration</th><th>env steps</th><th>return</th><th>normalized</th><th>workers</th></tr></thead><tbody>{rows}</tbody></table>\
         <p id=\"no-jobs\" class=\"hint\" {hidden}>No jobs yet: <a href=\"/submit\">submit one</a>, or <code>irl submit JOB.toml</code>.</p>",
        hidden = if jobs.is_empty() { "" } else { "hidden" }
    );
    layout("Jobs", "jobs", "", &body).into_response()
}

pub(super) async fn job(State(console): State<Console>, Path(id): Path<String>) -> Response {
    let info = match get_job(&console, &id).await {
        Ok(info) => info,
        Err(status) => return unavailable(status),
    };
    let learns_reward = !matches!(info.algo.as_str(), "rl" | "bc" | "dynamics" | "sqil");
    // A live view flies a running on-policy GAIL or AIRL job (Pilot's rule).
    let flyable = !is_final(&info) && console.api.jobs.get(&info.job_id).is_some_and(|job| job.interventions().is_some());
    let live_link =
        if flyable { format!(r#" <a id="live-link" href="/jobs/{}/live">Live view</a>"#, escape(&info.job_id)) } else { String::new() };
    let reward = if learns_reward {
        r#"<section><h2>Learned reward</h2>
<form id="reward-axes" class="axes">x <input name="x" value="s0" size="10"> y <input name="y" value="s1" size="10">
fixed <input name="fix" placeholder="s2=0, a0=0.5" size="24"> <button type="submit">Draw</button></form>
<p class="hint">The learned reward beside the true one (where the environment has one), over two inputs: s&lt;i&gt; observations, a&lt;i&gt; actions; every other input fixed (0 unless given). A running job's is the reward of its latest evaluation.</p>
<img id="reward" alt="learned reward heatmap"><p id="reward-error" class="error" hidden></p></section>"#
    } else {
        ""
    };
    let body = format!(
        r#"<h1><span id="job-name">{name}</span> <small>{id}</small></h1>
<p><span id="job-state" class="state {state}">{state}</span> <span id="job-algo">{algo}</span> on <span id="job-env">{env}</span>
<button id="cancel" class="danger">Cancel</button>{live_link}</p>
<p id="job-error" class="error" hidden></p><p id="job-waiting" class="hint" hidden></p><p id="job-message" class="hint" hidden></p>
<dl id="progress" class="progress"></dl>
<section id="finished" hidden><h2 id="summary-heading" hidden>Summary</h2><dl id="summary" class="progress"></dl><h2>Artifacts</h2><ul id="artifacts"></ul></section>
<div class="figures"><section><h2>Learning curves</h2><img id="curves" alt="learning curves" data-iteration="0"><p id="curves-note" class="hint">No evaluation yet.</p></section>
{reward}</div>
<section><h2>Evaluations</h2><table id="evals"><thead><tr><th>iteration</th><th>env steps</th><th>return</th><th>±</th><th>normalized</th><th>reward loss</th><th>reward accuracy</th></tr></thead><tbody></tbody></table></section>
<section><h2>Job file</h2><pre id="spec">{spec}</pre></section>"#,
        name = escape(&info.name),
        id = escape(&info.job_id),
        state = state_name(&info),
        algo = escape(&info.algo),
        env = escape(&info.env_id),
        spec = escape(&info.spec_toml),
    );
    let data = format!("data-job=\"{}\" data-learns-reward=\"{learns_reward}\"", escape(&info.job_id));
    layout(&format!("{} {}", info.name, info.job_id), "job", &data, &body).into_response()
}

pub(super) async fn live(State(console): State<Console>, Path(id): Path<String>) -> Response {
    let info = match get_job(&console, &id).await {
        Ok(info) => info,
        Err(status) => return unavailable(status),
    };
    let body = format!(
        r#"<h1>Live: <a href="/jobs/{id}">{name}</a> <small>{id}</small></h1>
<p>The job's newest policy flies {env} here, one episode after the other, on the simulator's clock. Take the controls at any moment:
what you fly is stored with the job and joins its demonstrations from its next iteration.</p>
<p class="controls"><label>clock <select id="clock"><option value="1">real time</option><option value="0.5">half speed</option><option value="0.25">quarter speed</option><option value="2">twice real time</option><option value="4">four times real time</option></select></label>
<button id="start">Start</button> <button id="take" disabled>Take the controls (T)</button>
<span id="who-flies" class="state">not flying</span></p>
<p class="hint" id="keys">Keys while you hold the controls: arrows or WASD (uav-landing: lean forward, back, left, right; LunarLander: main engine up, side engines left and right). Release a key to let go of it. T gives the controls back.</p>
<div class="live"><canvas id="top" width="420" height="420"></canvas><canvas id="side" width="420" height="420"></canvas>
<dl id="readout" class="progress"></dl></div>
<table id="episodes"><thead><tr><th>episode</th><th>steps</th><th>flown by you</th><th>return</th><th>metrics</th><th>policy version</th></tr></thead><tbody></tbody></table>
<p class="hint">The job now holds <span id="stored">0</span> intervention steps.</p><p id="live-error" class="error" hidden></p>"#,
        id = escape(&info.job_id),
        name = escape(&info.name),
        env = escape(&info.env_id),
    );
    layout(
        &format!("Live {}", info.job_id),
        "live",
        &format!("data-job=\"{}\" data-env=\"{}\"", escape(&info.job_id), escape(&info.env_id)),
        &body,
    )
    .into_response()
}

pub(super) async fn workers(State(console): State<Console>) -> Response {
    let workers = match list_workers(&console).await {
        Ok(w) => w,
        Err(status) => return unavailable(status),
    };
    let rows: String = workers
        .iter()
        .map(|w| {
            format!(
                "<tr><td>{}</td><td>{}</td><td>{}</td><td class=\"num\">{}/{}</td><td>{}</td><td class=\"num\">{}</td><td class=\"ms\" data-ms=\"{}\"></td><td class=\"ms\" data-ms=\"{}\"></td></tr>",
                escape(&w.worker_id),
                escape(&w.name),
                escape(&w.version),
                w.busy_slots,
                w.slots,
                escape(&w.env_ids.join(", ")),
                w.tasks_done,
                w.connected_unix_ms,
                w.last_seen_unix_ms
            )
        })
        .collect();
    let body = format!(
        "<h1>Workers</h1><table id=\"workers\"><thead><tr><th>worker</th><th>name</th><th>version</th><th>busy/slots</th><th>environments</th>\
         <th>tasks done</th><th>connected</th><th>last seen</th></tr></thead><tbody>{rows}</tbody></table>\
         <p class=\"hint\">Start one with <code>irl-worker --server http://HOST:PORT</code>.</p>"
    );
    layout("Workers", "workers", "", &body).into_response()
}

pub(super) async fn submit() -> Response {
    let body = r#"<h1>Submit a job</h1>
<form id="submit-form">
<p><label>Job file <input type="file" id="spec-file" accept=".toml"></label> or write it below.</p>
<textarea id="spec-toml" name="spec_toml" rows="18" cols="80" spellcheck="false" placeholder='name = "gail-cartpole"&#10;algo = "gail"&#10;&#10;[env]&#10;id = "CartPole-v1"'></textarea>
<p><label>Demonstrations (a demo file, .safetensors; none for plain RL) <input type="file" id="demos-file"></label></p>
<p><button type="submit">Submit</button></p>
</form>
<pre id="submit-error" class="error" hidden></pre>
<p class="hint">The same check as <code>irl submit</code>: a field the server refuses is named here. A job that learns from demonstrations keeps its <code>[demos]</code> table (its path is only a name here): choose the demo file itself above. Tables only <code>irl run</code> reads ([expert], [pilot]) are refused: record the demos first.</p>"#;
    layout("Submit a job", "submit", "", body).into_response()
}

#[derive(serde::Deserialize)]
pub(super) struct Next {
    #[serde(default)]
    next: String,
}

fn login_form(message: &str, next: &str) -> Html<String> {
    let error = if message.is_empty() { String::new() } else { format!("<p class=\"error\" id=\"login-error\">{}</p>", escape(message)) };
    let body = format!(
        r#"<h1>Sign in</h1>{error}<form method="post" action="/login"><input type="hidden" name="next" value="{next}">
<p><label>Client token <input type="password" name="token" autocomplete="current-password" size="40" autofocus></label> <button type="submit">Sign in</button></p></form>
<p class="hint">The server's client token (the file of irl-server --client-token-file; what irl --token takes). It is kept in an HttpOnly cookie of this site.</p>"#,
        next = escape(next),
    );
    layout("Sign in", "login", "", &body)
}

pub(super) async fn login(Query(q): Query<Next>) -> Response {
    login_form("", &super::api::same_site(&q.next)).into_response()
}

pub(super) fn login_failed(message: &str, next: &str) -> Response {
    (StatusCode::UNAUTHORIZED, login_form(message, next)).into_response()
}
