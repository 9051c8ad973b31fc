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

  function progressList(j) {
    const p = j.progress;
    const items = [
      ["iteration", `${p.iteration} / ${p.max_iterations}`],
      ["env steps", `${p.env_steps} / ${p.max_env_steps}`],
      ["return", p.eval_return_mean === null ? "–" : `${fmt(p.eval_return_mean, 1)} ± ${fmt(p.eval_return_std, 1)}`],
      ["normalized", fmt(p.normalized_return, 3)],
      ["expert / random", `${fmt(p.expert_return, 1)} / ${fmt(p.random_return, 1)}`],
      ["reward loss / accuracy", `${fmt(p.reward_loss, 3)} / ${fmt(p.reward_accuracy, 3)}`],
      ["train seconds", fmt(p.train_seconds, 0)],
      ["workers running its tasks", j.workers],
    ];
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
      const summary = await (await fetch(`${base}/artifacts/summary.json`)).json();
      document.getElementById("summary").innerHTML = Object.entries(summary)
        .filter(([, v]) => v !== null && typeof v !== "object")
        .map(([k, v]) => `<dt>${esc(k)}</dt><dd>${esc(typeof v === "number" && !Number.isInteger(v) ? v.toFixed(3) : v)}</dd>`).join("");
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
    if (response.ok) update(await response.json());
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

function readFile(input, asDataUrl) {
  return new Promise((resolve, reject) => {
    const file = input.files[0];
    if (!file) return resolve("");
    const reader = new FileReader();
    reader.onload = () => resolve(reader.result);
    reader.onerror = () => reject(reader.error);
    if (asDataUrl) reader.readAsDataURL(file);
    else reader.readAsText(file);
  });
}

function submitPage() {
  const text = document.getElementById("spec-toml");
  const shown = document.getElementById("submit-error");
  document.getElementById("spec-file").addEventListener("change", async (e) => {
    text.value = await readFile(e.target, false);
  });
  document.getElementById("submit-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    const demos = await readFile(document.getElementById("demos-file"), true);
    const response = await post("/api/jobs", { spec_toml: text.value, demos_base64: demos.replace(/^data:[^,]*,/, "") });
    if (response.ok) {
      window.location = `/jobs/${encodeURIComponent((await response.json()).job_id)}`;
    } else {
      shown.textContent = await errorText(response);
      shown.hidden = false;
    }
  });
}

({ jobs: jobsPage, job: jobPage, workers: workersPage, submit: submitPage })[page]?.();
