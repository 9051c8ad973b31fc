// The irl console's pages, kept live: the jobs and workers from /api/events,
// a job from /api/jobs/ID/events (WatchJob), its figures from RenderPlot.
"use strict";

const page = document.body.dataset.page;
const live = document.getElementById("live");

function fmt(v, digits) {
  return v === null || v === undefined ? "–" : Number(v).toFixed(digits);
}

function esc(text) {
  const d = document.createElement("div");
  d.textContent = String(text);
  return d.innerHTML;
}

function ago(ms) {
  if (!ms) return "–";
  const s = Math.max(0, Math.round((Date.now() - ms) / 1000));
  return s < 90 ? `${s} s ago` : s < 5400 ? `${Math.round(s / 60)} min ago` : new Date(ms).toLocaleString();
}

// A call that changes something: the header tells the server it is ours.
function post(url, body) {
  return fetch(url, {
    method: "POST",
    headers: { "x-irl-console": "1", "content-type": "application/json" },
    body: JSON.stringify(body === undefined ? {} : body),
  });
}

async function errorText(response) {
  try {
    return (await response.json()).error || response.statusText;
  } catch (_) {
    return `${response.status} ${response.statusText}`;
  }
}

function stream(url, event, handle) {
  const source = new EventSource(url);
  source.addEventListener(event, (e) => handle(JSON.parse(e.data)));
  source.onopen = () => live.classList.add("on");
  source.onerror = () => live.classList.remove("on");
  return source;
}

const FINAL = ["succeeded", "failed", "cancelled"];

function jobRow(j) {
  const p = j.progress;
  return `<tr data-job="${esc(j.job_id)}"><td><a href="/jobs/${esc(j.job_id)}">${esc(j.job_id)}</a></td><td>${esc(j.name)}</td>` +
    `<td class="state ${esc(j.state)}">${esc(j.state)}</td><td>${esc(j.algo)}</td><td>${esc(j.env_id)}</td>` +
    `<td class="num">${p.iteration}</td><td class="num">${p.env_steps}</td><td class="num">${fmt(p.eval_return_mean, 1)}</td>` +
    `<td class="num">${fmt(p.normalized_return, 3)}</td><td class="num">${j.workers}</td></tr>`;
}

function workerRow(w) {
  return `<tr><td>${esc(w.worker_id)}</td><td>${esc(w.name)}</td><td>${esc(w.version)}</td>` +
    `<td class="num">${w.busy_slots}/${w.slots}</td><td>${esc(w.env_ids.join(", "))}</td><td class="num">${w.tasks_done}</td>` +
    `<td>${ago(w.connected_unix_ms)}</td><td>${ago(w.last_seen_unix_ms)}</td></tr>`;
}

function jobsPage() {
  stream("/api/events", "jobs", (d) => {
    document.querySelector("#jobs tbody").innerHTML = d.jobs.slice().reverse().map(jobRow).join("");
    document.getElementById("no-jobs").hidden = d.jobs.length > 0;
  });
}

function workersPage() {
  for (const cell of document.querySelectorAll("td.ms")) cell.textContent = ago(Number(cell.dataset.ms));
  stream("/api/events", "jobs", (d) => {
    document.querySelector("#workers tbody").innerHTML = d.workers.map(workerRow).join("");
  });
}

// An image from a figure URL; the server's refusal shown in `note` instead.
function showFigure(img, note, url, onShown) {
  const probe = new Image();
  probe.onload = () => {
    img.src = probe.src;
    img.hidden = false;
    note.hidden = true;
    if (onShown) onShown();
  };
  probe.onerror = async () => {
    const response = await fetch(url);
    note.textContent = await errorText(response);
    note.hidden = false;
  };
  probe.src = url;
}

// summary.json's fields as people read them (the job's id, algorithm and
// environment are in the page's heading).
const SUMMARY_LABELS = {
  final_return_mean: "final return (unseen seeds)",
  final_return_std: "final return ±",
  final_normalized_return: "final normalized return",
  kept_best_iteration: "policy kept from iteration",
  iterations: "iterations",
  env_steps: "env steps",
  wall_seconds: "wall seconds",
  train_seconds: "train seconds",
  expert_return: "expert's return",
  random_return: "random policy's return",
  target_reached_env_steps: "target reached at env step",
  target_reached_train_seconds: "target reached at train second",
  learned_reward_correlation: "learned reward's correlation with the true one",
  epic_distance: "EPIC distance to the true reward",
  epic_not_measured: "EPIC distance not measured",
  trajectories_accepted: "trajectories accepted",
  tasks_reassigned: "tasks reassigned",
  replay_transitions: "replay transitions",
  replay_recovered_transitions: "replay transitions recovered",
};
const SUMMARY_SKIPPED = ["job_id", "algo", "env_id"];

// [label, value] rows of a summary: the known fields first, in the order
// above, then any others; episode metrics one per row.
function summaryRows(summary) {
  const known = Object.keys(SUMMARY_LABELS).filter((k) => k in summary);
  const others = Object.keys(summary).filter((k) => !(k in SUMMARY_LABELS) && !SUMMARY_SKIPPED.includes(k)).sort();
  const rows = [];
  for (const k of known.concat(others)) {
    const v = summary[k];
    if (v === null || v === undefined) continue;
    if (k === "final_episode_metrics" || k === "expert_episode_metrics") {
      const who = k === "final_episode_metrics" ? "final" : "expert's";
      for (const [name, x] of Object.entries(v)) rows.push([`${who} ${name.replace(/_/g, " ")}`, x]);
    } else if (Array.isArray(v)) {
      if (v.length) rows.push([SUMMARY_LABELS[k] || k.replace(/_/g, " "), v.join(", ")]);
    } else if (typeof v !== "object") {
      rows.push([SUMMARY_LABELS[k] || k.replace(/_/g, " "), v]);
    }
  }
  return rows;
}

function jobPage() {
  const id = document.body.dataset.job;
  const base = `/api/jobs/${encodeURIComponent(id)}`;
  const curves = document.getElementById("curves");
  const reward = document.getElementById("reward");
  let shownIteration = -1;
  let metricsOffset = 0;
  let header = [];
  let finished = false;

  async function readMetrics() {
    const m = await (await fetch(`${base}/metrics?offset=${metricsOffset}`)).json();
    let lines = m.csv.split("\n").filter((l) => l.length > 0);
    const body = document.querySelector("#evals tbody");
    if (m.from_start && lines.length > 0) {
      header = lines[0].split(",");
      lines = lines.slice(1);
      body.innerHTML = "";
    }
    metricsOffset = m.next_offset;
    const col = (name) => header.indexOf(name);
    const cell = (cells, name, digits) => {
      const v = cells[col(name)];
      return v === undefined || v === "" ? "–" : fmt(Number(v), digits);
    };
    for (const line of lines) {
      const c = line.split(",");
      if (c[col("eval_return_mean")] === "" || c[col("eval_return_mean")] === undefined) continue;
      body.insertAdjacentHTML("afterbegin",
        `<tr><td class="num">${c[0]}</td><td class="num">${c[col("env_steps")]}</td><td class="num">${cell(c, "eval_return_mean", 1)}</td>` +
        `<td class="num">${cell(c, "eval_return_std", 1)}</td><td class="num">${cell(c, "normalized_return", 3)}</td>` +
        `<td class="num">${cell(c, "reward_loss", 3)}</td><td class="num">${cell(c, "reward_accuracy", 3)}</td></tr>`);
    }
  }

  function drawReward(version) {
    if (!reward) return;
    const form = document.getElementById("reward-axes");
    const q = new URLSearchParams({ x: form.x.value, y: form.y.value, fix: form.fix.value, v: version });
    showFigure(reward, document.getElementById("reward-error"), `${base}/plot/reward.png?${q}`);
  }

  const learnsReward = document.body.dataset.learnsReward === "true";

  function progressList(j) {
    const p = j.progress;
    // Losses exist once an iteration has run; before, a dash, not 0.000.
    const trained = p.iteration > 0;
    const items = [
      ["iteration", `${p.iteration} / ${p.max_iterations}`],
      ["env steps", `${p.env_steps} / ${p.max_env_steps}`],
      ["return", p.eval_return_mean === null ? "–" : `${fmt(p.eval_return_mean, 1)} ± ${fmt(p.eval_return_std, 1)}`],
      ["normalized", fmt(p.normalized_return, 3)],
      ["expert / random", `${fmt(p.expert_return, 1)} / ${fmt(p.random_return, 1)}`],
    ];
    if (learnsReward) {
      items.push(["reward loss / accuracy", trained ? `${fmt(p.reward_loss, 3)} / ${fmt(p.reward_accuracy, 3)}` : "–"]);
    }
    items.push(["train seconds", fmt(p.train_seconds, 0)], ["workers running its tasks", j.workers]);
    return items.map(([k, v]) => `<dt>${esc(k)}</dt><dd>${esc(v)}</dd>`).join("");
  }

  async function showFinished() {
    document.getElementById("finished").hidden = false;
    const response = await fetch(`${base}/artifacts`);
    if (!response.ok) return;
    const files = await response.json();
    document.getElementById("artifacts").innerHTML = files
      .map((f) => `<li><a href="${base}/artifacts/${encodeURIComponent(f.name)}">${esc(f.name)}</a> (${f.bytes} bytes)</li>`).join("");
    if (files.some((f) => f.name === "summary.json")) {
      const rows = summaryRows(await (await fetch(`${base}/artifacts/summary.json`)).json());
      document.getElementById("summary").innerHTML = rows
        .map(([k, v]) => `<dt>${esc(k)}</dt><dd>${esc(typeof v === "number" && !Number.isInteger(v) ? v.toFixed(3) : v)}</dd>`).join("");
      // A job that ended without a summary (cancelled) shows no heading.
      document.getElementById("summary-heading").hidden = rows.length === 0;
    }
  }

  function update(j) {
    const state = document.getElementById("job-state");
    state.textContent = j.state;
    state.className = `state ${j.state}`;
    const error = document.getElementById("job-error");
    error.textContent = j.error;
    error.hidden = !j.error;
    const waiting = document.getElementById("job-waiting");
    waiting.textContent = j.waiting_for;
    waiting.hidden = !j.waiting_for;
    document.getElementById("progress").innerHTML = progressList(j);
    const isFinal = FINAL.includes(j.state);
    document.getElementById("cancel").disabled = isFinal;
    const liveLink = document.getElementById("live-link");
    if (liveLink) liveLink.hidden = isFinal;
    const it = j.progress.iteration;
    // Drawn again after each evaluation, and once more at the end (the
    // figure's title says the state).
    const drawn = `${it}-${isFinal}`;
    if (j.progress.eval_return_mean !== null && drawn !== shownIteration) {
      shownIteration = drawn;
      readMetrics();
      showFigure(curves, document.getElementById("curves-note"), `${base}/plot/curves.png?v=${drawn}`, () => {
        curves.dataset.iteration = it;
      });
      drawReward(drawn);
    }
    if (isFinal && !finished) {
      finished = true;
      showFinished();
    }
  }

  document.getElementById("cancel").addEventListener("click", async () => {
    const response = await post(`${base}/cancel`);
    const message = document.getElementById("job-message");
    if (!response.ok) {
      message.textContent = await errorText(response);
      message.hidden = false;
      return;
    }
    const j = await response.json();
    message.textContent = j.message || "";
    message.hidden = !j.message;
    update(j);
  });
  const axes = document.getElementById("reward-axes");
  if (axes) {
    axes.addEventListener("submit", (e) => {
      e.preventDefault();
      drawReward(`${shownIteration}-${Date.now()}`);
    });
  }
  stream(`${base}/events`, "job", update);
}

function readFile(input) {
  return new Promise((resolve, reject) => {
    const file = input.files[0];
    if (!file) return resolve("");
    const reader = new FileReader();
    reader.onload = () => resolve(reader.result);
    reader.onerror = () => reject(reader.error);
    reader.readAsText(file);
  });
}

function submitPage() {
  const text = document.getElementById("spec-toml");
  const shown = document.getElementById("submit-error");
  document.getElementById("spec-file").addEventListener("change", async (e) => {
    text.value = await readFile(e.target);
  });
  document.getElementById("submit-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    // The job file, then the demo file, as one body: the browser streams the
    // file from disk, and the server writes it to disk as it comes.
    const file = document.getElementById("demos-file").files[0];
    const spec = new TextEncoder().encode(text.value);
    const response = await fetch(`/api/jobs?spec_bytes=${spec.length}`, {
      method: "POST",
      headers: { "x-irl-console": "1", "content-type": "application/octet-stream" },
      body: new Blob(file ? [spec, file] : [spec]),
    });
    if (response.ok) {
      window.location = `/jobs/${encodeURIComponent((await response.json()).job_id)}`;
    } else {
      shown.textContent = await errorText(response);
      shown.hidden = false;
    }
  });
}

// What the keys held command, per environment: uav-landing's roll and pitch
// rate commands, LunarLander's engines. Returns null for an environment
// without a keyboard mapping.
function keyAction(env, actionLength, held) {
  const on = (...keys) => keys.some((k) => held.has(k));
  const axis = (plus, minus, size) => (on(...plus) ? size : 0) - (on(...minus) ? size : 0);
  const up = ["ArrowUp", "w"], down = ["ArrowDown", "s"], left = ["ArrowLeft", "a"], right = ["ArrowRight", "d"];
  if (env === "uav-landing") return [axis(right, left, 0.6), axis(up, down, 0.6)];
  if (env.startsWith("LunarLander") && actionLength === 2) return [on(...up) ? 1 : -1, axis(right, left, 1)];
  if (env.startsWith("LunarLander")) return [on(...up) ? 2 : on(...left) ? 3 : on(...right) ? 1 : 0];
  return null;
}

// Top-down and side views of the frame's craft: uav-landing's position and
// pad (from the observation), LunarLander's lander over its pad at 0.
function drawViews(env, obs, action, human) {
  const top = document.getElementById("top").getContext("2d");
  const side = document.getElementById("side").getContext("2d");
  for (const c of [top, side]) {
    c.clearRect(0, 0, 420, 420);
    c.font = "13px sans-serif";
    c.fillStyle = "#6b7785";
  }
  const craft = human ? "#c0262d" : "#1769c2";
  if (env === "uav-landing") {
    const [x, y, z, , , , roll, pitch] = obs;
    const [padX, padY, radius] = [x + obs[12], y + obs[13], obs[14]];
    const m = 420 / 16; // 16 m across, x forward up the page, y left
    const px = (wx, wy) => [210 - (wy - padY) * m, 210 - (wx - padX) * m];
    top.fillText("from above (x forward, y left), 16 m across", 8, 16);
    top.beginPath(); top.arc(210, 210, radius * m, 0, 2 * Math.PI); top.fillStyle = "#dfe7d6"; top.fill();
    const [cx, cy] = px(x, y);
    top.fillStyle = craft; top.beginPath(); top.arc(cx, cy, 6, 0, 2 * Math.PI); top.fill();
    side.fillText("from the side (x, height), 16 m across", 8, 16);
    side.fillStyle = "#8a6d00"; side.fillRect(0, 380, 420, 2);
    side.fillStyle = "#3a7d2c"; side.fillRect(210 - radius * m, 376, 2 * radius * m, 4);
    const sx = 210 + (x - padX) * m, sy = 380 - z * m;
    side.save(); side.translate(sx, sy); side.rotate(pitch); side.fillStyle = craft; side.fillRect(-14, -3, 28, 6); side.restore();
    top.fillStyle = "#1d2228";
    top.fillText(`roll ${roll.toFixed(2)} pitch ${pitch.toFixed(2)}`, 8, 410);
  } else if (env.startsWith("LunarLander")) {
    const [x, y, , , angle] = obs;
    side.fillText("the lander over its pad", 8, 16);
    side.fillStyle = "#8a6d00"; side.fillRect(0, 380, 420, 2);
    side.fillStyle = "#3a7d2c"; side.fillRect(170, 376, 80, 4);
    side.save(); side.translate(210 + x * 200, 380 - y * 250); side.rotate(-angle); side.fillStyle = craft; side.fillRect(-12, -10, 24, 20); side.restore();
    top.fillText("(no top-down view of a 2-D lander)", 8, 16);
  }
  return action;
}

function livePage() {
  const id = document.body.dataset.job;
  const env = document.body.dataset.env;
  const take = document.getElementById("take");
  const who = document.getElementById("who-flies");
  const shown = document.getElementById("live-error");
  const held = new Set();
  let key = null;
  let source = null;
  let holding = false;
  let actionLength = 0;
  let labels = [[], []];
  let lastAsserted = 0;
  let episode = 0;

  async function sendControl() {
    if (!key) return;
    const action = holding ? keyAction(env, actionLength, held) : [];
    await post(`/api/live/${key}/control`, { take: holding, action: action || [], episode });
  }

  function setHolding(on) {
    if (on && keyAction(env, actionLength || 2, held) === null) {
      shown.textContent = `No keyboard mapping for ${env}: use the gRPC Pilot API.`;
      shown.hidden = false;
      return;
    }
    holding = on;
    take.textContent = on ? "Give the controls back (T)" : "Take the controls (T)";
    sendControl();
  }

  function onFrame(f) {
    if (f.episode_end) {
      const metrics = Object.entries(f.episode_metrics).map(([k, v]) => `${k} ${Number(v).toFixed(3)}`).join(", ");
      document.querySelector("#episodes tbody").insertAdjacentHTML("afterbegin",
        `<tr><td class="num">${f.episode}</td><td class="num">${f.step}</td><td class="num">${f.human_steps}</td>` +
        `<td class="num">${fmt(f.episode_return, 2)}</td><td>${esc(metrics)}</td><td class="num">${f.policy_version}</td></tr>`);
      document.getElementById("stored").textContent = f.intervention_steps;
      return;
    }
    if (f.observation_labels.length) labels = [f.observation_labels, f.action_labels];
    episode = f.episode;
    actionLength = f.action.length;
    // Each episode starts with the policy flying: a person still holding
    // the controls takes them again.
    if (holding && !f.human && f.step > 0 && Date.now() - lastAsserted > 200) {
      lastAsserted = Date.now();
      sendControl();
    }
    who.textContent = f.human ? "you fly" : "the policy flies";
    who.className = `state ${f.human ? "human" : "policy"}`;
    drawViews(env, f.observation, f.action, f.human);
    const rows = f.observation.map((v, i) => [labels[0][i] || `s${i}`, v]).concat(f.action.map((v, i) => [`command: ${labels[1][i] || `a${i}`}`, v]));
    document.getElementById("readout").innerHTML =
      `<dt>episode, step</dt><dd>${f.episode}, ${f.step}</dd>` + rows.map(([k, v]) => `<dt>${esc(k)}</dt><dd>${Number(v).toFixed(3)}</dd>`).join("");
  }

  document.getElementById("start").addEventListener("click", () => {
    if (source) source.close();
    const clock = document.getElementById("clock").value;
    source = new EventSource(`/api/jobs/${encodeURIComponent(id)}/live?clock_speed=${clock}`);
    source.addEventListener("session", (e) => {
      key = JSON.parse(e.data).key;
      take.disabled = false;
      live.classList.add("on");
    });
    source.addEventListener("frame", (e) => onFrame(JSON.parse(e.data)));
    source.addEventListener("failed", (e) => {
      shown.textContent = JSON.parse(e.data).error;
      shown.hidden = false;
      // An ended session stays ended (EventSource would open another).
      source.close();
      key = null;
      take.disabled = true;
    });
    source.onerror = () => live.classList.remove("on");
  });
  // A session that hears no control for a minute ends (it would hold a
  // worker slot): while this page is shown, a person watching says so.
  setInterval(() => {
    if (key && !holding && document.visibilityState === "visible") sendControl();
  }, 20000);
  take.addEventListener("click", () => setHolding(!holding));
  // Real key-down and key-up events: a released key stops commanding.
  document.addEventListener("keydown", (e) => {
    if (e.repeat) return;
    if (e.key === "t" || e.key === "T") return setHolding(!holding);
    held.add(e.key.length === 1 ? e.key.toLowerCase() : e.key);
    if (holding) { e.preventDefault(); sendControl(); }
  });
  document.addEventListener("keyup", (e) => {
    held.delete(e.key.length === 1 ? e.key.toLowerCase() : e.key);
    if (holding) sendControl();
  });
  window.addEventListener("blur", () => { held.clear(); if (holding) sendControl(); });
}

({ jobs: jobsPage, job: jobPage, workers: workersPage, submit: submitPage, live: livePage })[page]?.();
