// The rafting web view: the swarm on a canvas, a lane per node, the event log,
// the fault buttons, and a replay of a finished run.  No build step, nothing
// fetched but this view's own /api (cluster/web/server.py documents it).
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";
const ROLE_COLOURS = {
  follower: "#90a4ae", "pre-candidate": "#ffe082", candidate: "#ffb300", leader: "#2e7d32",
  learner: "#ce93d8", down: "#c62828", paused: "#5c6bc0", left: "#424242", silent: "#e0e0e0",
};
const NODE_VERBS = ["kill", "pause", "resume", "restart", "transfer", "isolate", "leave"];
const LIVE_WINDOW_S = 60;   // the lanes of a live view show the last minute
const TRAIL = 30;

const view = { live: true, lanes: {}, trails: {}, state: null, duration: 0, t: 0, playing: false,
               lastFrame: null, updates: 0 };

function api(path, options = {}) {
  options.headers = Object.assign({ Authorization: "Bearer " + TOKEN }, options.headers || {});
  return fetch(path, options).then(async (r) => {
    const body = await r.json().catch(() => ({ error: r.statusText }));
    body.status = r.status;
    return body;
  });
}

// --- the swarm ---------------------------------------------------------------------------

function drawSwarm(state) {
  const canvas = document.getElementById("swarm");
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height;
  ctx.clearRect(0, 0, w, h);
  const positions = state.positions || [];
  const pts = [];
  for (const p of positions) {
    if (p.x !== null) pts.push([p.x, p.y]);
    if (p.goal_x !== null) pts.push([p.goal_x, p.goal_y]);
  }
  for (const trail of Object.values(view.trails)) for (const q of trail) if (q[0] !== null) pts.push(q);
  if (!pts.length) pts.push([-1, -1], [1, 1]);
  let [x0, y0, x1, y1] = [Infinity, Infinity, -Infinity, -Infinity];
  for (const [x, y] of pts) { x0 = Math.min(x0, x); x1 = Math.max(x1, x); y0 = Math.min(y0, y); y1 = Math.max(y1, y); }
  const span = Math.max(x1 - x0, y1 - y0, 0.5) * 1.15;   // one scale for both axes: equal aspect
  const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2, s = Math.min(w, h) / span;
  const X = (x) => w / 2 + (x - cx) * s, Y = (y) => h / 2 - (y - cy) * s;
  const rows = {};
  for (const r of state.nodes || []) rows[r.id] = r;
  ctx.lineWidth = 1;
  for (const [agent, trail] of Object.entries(view.trails)) {
    ctx.strokeStyle = colour(+agent, 0.35);
    ctx.beginPath();
    trail.forEach(([x, y], i) => (i ? ctx.lineTo(X(x), Y(y)) : ctx.moveTo(X(x), Y(y))));
    ctx.stroke();
  }
  for (const p of positions) {
    if (p.goal_x === null) continue;
    ctx.strokeStyle = "#9e9e9e";
    const gx = X(p.goal_x), gy = Y(p.goal_y);
    ctx.beginPath(); ctx.moveTo(gx - 5, gy - 5); ctx.lineTo(gx + 5, gy + 5);
    ctx.moveTo(gx - 5, gy + 5); ctx.lineTo(gx + 5, gy - 5); ctx.stroke();
  }
  let drawn = 0;
  for (const p of positions) {
    if (p.x === null) continue;
    const row = rows[p.agent] || {};
    const hollow = row.state === "exited" || row.state === "stopped" || row.state === "left";
    const x = X(p.x), y = Y(p.y);
    ctx.beginPath(); ctx.arc(x, y, 8, 0, 2 * Math.PI);
    ctx.lineWidth = 2.5; ctx.strokeStyle = colour(p.agent, 1);
    if (hollow) { ctx.fillStyle = "#fff"; ctx.fill(); ctx.stroke(); }
    else { ctx.fillStyle = colour(p.agent, 1); ctx.fill(); }
    const heading = p.theta != null ? [Math.cos(p.theta), Math.sin(p.theta)]   // a unicycle's heading
      : (p.vx != null && Math.hypot(p.vx, p.vy) > 1e-9 ? [p.vx / Math.hypot(p.vx, p.vy), p.vy / Math.hypot(p.vx, p.vy)]
        : null);                                                                  // or the way it moves
    if (heading) {
      ctx.beginPath(); ctx.moveTo(x, y); ctx.lineTo(x + 16 * heading[0], y - 16 * heading[1]);
      ctx.lineWidth = 2; ctx.strokeStyle = "#222"; ctx.stroke();
    }
    if (p.agent === state.leader) {
      ctx.beginPath(); ctx.arc(x, y, 13, 0, 2 * Math.PI); ctx.lineWidth = 2; ctx.strokeStyle = "#2e7d32"; ctx.stroke();
    }
    ctx.fillStyle = "#222"; ctx.font = "11px sans-serif"; ctx.fillText(String(p.agent), x + 10, y - 10);
    drawn += 1;
  }
  canvas.dataset.agents = String(drawn);
  canvas.dataset.frame = String(state.position_frame ?? "");
  ctx.fillStyle = "#222"; ctx.font = "13px monospace";
  const err = state.max_error === null || state.max_error === undefined ? "-" : state.max_error.toFixed(4);
  ctx.fillText(`frame ${state.position_frame ?? "-"}   largest error ${err}`, 10, 18);
}

function colour(agent, alpha) {
  const hue = (agent * 137.508) % 360;
  return `hsla(${hue}, 65%, 45%, ${alpha})`;
}

// --- the lanes -----------------------------------------------------------------------------

function laneElement(id) {
  let el = document.querySelector(`.lane[data-node="${id}"]`);
  if (el) return el;
  el = document.createElement("div");
  el.className = "lane";
  el.dataset.node = String(id);
  el.innerHTML = `<div class="info"></div><canvas width="600" height="22"></canvas><div class="buttons"></div>`;
  const buttons = el.querySelector(".buttons");
  for (const verb of NODE_VERBS) {
    const b = document.createElement("button");
    b.textContent = verb; b.dataset.verb = verb; b.dataset.node = String(id);
    buttons.appendChild(b);
  }
  buttons.insertAdjacentHTML("beforeend", `<span class="result"></span>`);
  const lanes = document.getElementById("lanes");
  const after = [...lanes.children].find((c) => +c.dataset.node > id);
  lanes.insertBefore(el, after || null);
  return el;
}

function drawLanes(state) {
  for (const row of state.nodes || []) {
    const el = laneElement(row.id);
    const role = roleOf(row);
    el.dataset.role = role;
    el.dataset.state = row.state || "";
    const info = `<b>node ${row.id}</b> ${role} · term ${dash(row.term)}<br>commit ${dash(row.commit)} · applied ` +
      `${dash(row.applied)} · pid ${dash(row.pid)}` + (row.why ? `<div class="why">${escape(row.why)}</div>` : "");
    if (el.dataset.info !== info) {   // a hundred lanes: touch only what changed
      el.dataset.info = info;
      el.querySelector(".info").innerHTML = info;
    }
    if (el.dataset.live !== String(view.live)) {
      el.dataset.live = String(view.live);
      for (const b of el.querySelectorAll("button")) b.disabled = !view.live;
    }
  }
  const now = view.live ? state.t : view.duration;
  const first = Math.min(now, ...Object.values(view.lanes).filter((l) => l.length).map((l) => l[0][0]));
  const t0 = view.live ? Math.max(first, now - LIVE_WINDOW_S) : 0;   // live: from the first look
  const t1 = view.live ? Math.max(now, t0 + 1) : Math.max(view.duration, 1);
  for (const el of document.querySelectorAll(".lane")) {
    const canvas = el.querySelector("canvas");
    const ctx = canvas.getContext("2d");
    const w = canvas.width, h = canvas.height;
    ctx.clearRect(0, 0, w, h);
    const X = (t) => ((t - t0) / (t1 - t0)) * w;
    let lastTerm = null;
    for (const [a, b, role, term] of view.lanes[el.dataset.node] || []) {
      if (b < t0) continue;
      const xa = Math.max(0, X(a)), xb = Math.max(xa + 1, X(b));
      ctx.fillStyle = ROLE_COLOURS[role] || "#eee";
      ctx.fillRect(xa, 2, xb - xa, h - 4);
      if (term !== null && term !== lastTerm && xb - xa > 12) {
        ctx.fillStyle = "#000"; ctx.font = "10px monospace"; ctx.fillText(String(term), xa + 2, h - 7);
      }
      lastTerm = term;
    }
    if (!view.live) {   // the replay's moment
      ctx.fillStyle = "#d50000"; ctx.fillRect(X(state.t) - 1, 0, 2, h);
    }
  }
}

function roleOf(row) {
  if (row.state === "left") return "left";
  if (row.state === "exited") return "down";
  if (row.state === "stopped") return "paused";
  if (!row.role) return "silent";
  if (row.role === "follower" && row.membership === "learner") return "learner";
  return row.role;
}

function noteLaneTails(tails) {
  for (const [node, seg] of Object.entries(tails || {})) {
    const lane = view.lanes[node] || (view.lanes[node] = []);
    const last = lane[lane.length - 1];
    if (last && last[0] === seg[0]) lane[lane.length - 1] = seg;
    else { if (last) last[1] = seg[0]; lane.push(seg); }
  }
}

// --- events --------------------------------------------------------------------------------

function drawEvents(state) {
  const body = document.querySelector("#events tbody");
  const rows = (state.events || []).slice().reverse();
  const newest = rows.length ? `${rows.length} ${rows[0].wall_time} ${rows[rows.length - 1].wall_time}` : "";
  if (body.dataset.newest === newest) return;
  body.dataset.newest = newest;
  body.innerHTML = rows.map((e) => `<tr data-type="${escape(e.type)}"><td>${e.t.toFixed(3)}</td><td>${dash(e.frame)}</td>` +
    `<td>${escape(e.type)}</td><td>${dash(e.node)}</td><td>${dash(e.term)}</td><td>${escape(e.detail)}</td></tr>`).join("");
}

// --- one state -----------------------------------------------------------------------------

function absorb(state) {
  // What every state of a live view adds, drawn or not: the lanes' newest segments, the trails.
  noteLaneTails(state.lane_tails);
  if (state.position_frame !== view.lastFrame) {   // grow the trails, one point per new frame
    view.lastFrame = state.position_frame;
    for (const p of state.positions || []) {
      const trail = view.trails[p.agent] || (view.trails[p.agent] = []);
      trail.push([p.x, p.y]);
      if (trail.length > TRAIL) trail.shift();
    }
  }
}

function render(state) {
  if (state.error) { setMode(`the supervisor does not answer: ${state.error}`); return; }
  view.state = state;
  view.updates += 1;
  if (!view.live) view.trails = state.trails || {};
  document.getElementById("frame").textContent = dash(state.frame);
  document.getElementById("term").textContent = dash(state.term);
  document.getElementById("leader").textContent = dash(state.leader);
  document.getElementById("error").textContent =
    state.max_error === null || state.max_error === undefined ? "-" : state.max_error.toFixed(4);
  drawSwarm(state);
  drawLanes(state);
  drawEvents(state);
  document.body.dataset.updates = String(view.updates);
  document.getElementById("swarm").dataset.t = String(state.t);   // the moment drawn (tests read it)
}

// --- actions -------------------------------------------------------------------------------

async function act(verb, node) {
  const out = document.getElementById("outcome");
  const result = node === undefined ? null : document.querySelector(`.lane[data-node="${node}"] .result`);
  const what = node === undefined ? verb : `${verb} ${node}`;
  out.className = ""; out.textContent = `${what}: …`;
  if (result) result.textContent = "…";
  const body = { verb };
  if (node !== undefined) body.node = node;
  const answer = await api("/api/action", { method: "POST", headers: { "Content-Type": "application/json" },
                                            body: JSON.stringify(body) });
  const text = answer.status === 200 ? `done: ${answer.done}` : `${answer.status}: ${answer.error}`;
  out.className = answer.status === 200 ? "ok" : "refused";
  out.textContent = `${what}: ${text}`;
  if (result) { result.textContent = text; result.dataset.status = String(answer.status); }
}

document.addEventListener("click", (ev) => {
  const b = ev.target.closest("button[data-verb]");
  if (!b || !view.live) return;
  act(b.dataset.verb, b.dataset.node === undefined ? undefined : +b.dataset.node);
});

// --- live and replay -----------------------------------------------------------------------

function setMode(text) { document.getElementById("mode").textContent = text; }

function live() {
  setMode("live");
  const stream = new EventSource(`/api/stream?token=${encodeURIComponent(TOKEN)}`);
  // Draw the newest state once per display frame: states that arrive faster than the page can
  // draw them (a hundred agents on a busy machine) are skipped, not queued behind each other.
  let newest = null;
  const draw = () => { const state = newest; newest = null; if (state !== null) render(state); };
  stream.addEventListener("state", (ev) => {
    const state = JSON.parse(ev.data);
    if (!state.error) absorb(state);
    if (newest === null) requestAnimationFrame(draw);
    newest = state;
  });
  stream.onerror = () => setMode("live: reconnecting…");
  stream.onopen = () => setMode("live");
}

function replay(timeline) {
  setMode("replay of a finished run");
  view.duration = timeline.duration;
  const slider = document.getElementById("slider"), play = document.getElementById("play");
  document.getElementById("replay").hidden = false;
  for (const b of document.querySelectorAll("header button")) b.disabled = true;
  slider.max = String(timeline.duration);
  let pending = null, busy = false;
  const show = async (t) => {
    pending = t;
    if (busy) return;
    busy = true;
    while (pending !== null) {
      const at = pending; pending = null;
      document.getElementById("clock").textContent = `${at.toFixed(1)} s`;
      render(await api(`/api/state?t=${at}`));
    }
    busy = false;
  };
  slider.addEventListener("input", () => show(+slider.value));
  play.addEventListener("click", () => {
    view.playing = !view.playing;
    play.textContent = view.playing ? "pause" : "play";
    if (view.playing && +slider.value >= timeline.duration) slider.value = "0";
  });
  let before = performance.now();
  const tick = (now) => {
    if (view.playing) {
      const t = Math.min(timeline.duration, +slider.value + (now - before) / 1000);
      slider.value = String(t);
      show(t);
      if (t >= timeline.duration) { view.playing = false; play.textContent = "play"; }
    }
    before = now;
    requestAnimationFrame(tick);
  };
  requestAnimationFrame(tick);
  show(0);
}

function dash(v) { return v === null || v === undefined ? "-" : String(v); }
function escape(text) {
  return String(text ?? "").replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" })[c]);
}

async function start() {
  document.querySelector(".key").innerHTML = Object.entries(ROLE_COLOURS)
    .map(([role, c]) => `<span class="swatch" style="background:${c}"></span>${role}`).join("");
  const timeline = await api("/api/timeline");
  if (timeline.status === 401) { setMode("this view needs its token: open the URL `up --web` printed"); return; }
  view.live = timeline.live;
  view.lanes = timeline.lanes || {};
  if (view.live) {
    const first = await api("/api/state");
    if (first.status === 200) {
      view.trails = first.trails || {}; view.lastFrame = first.position_frame;
      noteLaneTails(first.lane_tails); render(first);
    }
    live();
  } else {
    replay(timeline);
  }
}

start();
