// shoal live: the operator's console.  Plain SVG and DOM, no library, nothing fetched from elsewhere.
// Reads the JSON API of the server that served it (GET only) and listens to its push channel.
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const SIZE = 600, MARGIN = 40;
const view = { following: true, est: null, cand: null, health: null, history: [] };

function $(id) { return document.getElementById(id); }

async function getJSON(path) {
  const r = await fetch(path, { cache: "no-store" });
  if (!r.ok) throw new Error(path + ": HTTP " + r.status);
  return r.json();
}

function el(tag, attrs, text) {
  const e = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}

function fmt(x, d) { return x === null || x === undefined ? "" : Number(x).toFixed(d); }

// ---------------------------------------------------------------- the configuration
function bounds(est, cand) {
  const pts = [];
  for (const r of est.rows) if (r.north !== null && r.east !== null) pts.push([r.north, r.east]);
  if (cand && cand.candidates) for (const c of cand.candidates) for (const p of c) if (p) pts.push(p);
  if (!pts.length) pts.push([0, 0]);
  let n0 = Math.min(...pts.map(p => p[0])), n1 = Math.max(...pts.map(p => p[0]));
  let e0 = Math.min(...pts.map(p => p[1])), e1 = Math.max(...pts.map(p => p[1]));
  const span = Math.max(n1 - n0, e1 - e0, 10);
  const s = (SIZE - 2 * MARGIN) / span;
  const cn = (n0 + n1) / 2, ce = (e0 + e1) / 2;
  return { s, x: e => SIZE / 2 + (e - ce) * s, y: n => SIZE / 2 - (n - cn) * s };
}

function drawGrid(b) {
  const g = $("grid");
  g.replaceChildren();
  const step = niceStep(100 / b.s);
  $("scale").textContent = "grid " + step + " m; ellipses 2 sigma";
  for (let k = -20; k <= 20; k++) {
    const x = SIZE / 2 + k * step * b.s, y = SIZE / 2 + k * step * b.s;
    if (x >= 0 && x <= SIZE) g.appendChild(el("line", { x1: x, y1: 0, x2: x, y2: SIZE }));
    if (y >= 0 && y <= SIZE) g.appendChild(el("line", { x1: 0, y1: y, x2: SIZE, y2: y }));
  }
}

function niceStep(x) {
  const p = Math.pow(10, Math.floor(Math.log10(x)));
  for (const m of [1, 2, 5, 10]) if (m * p >= x) return m * p;
  return 10 * p;
}

function ellipse(cov, cx, cy, s) {
  // covariance of (north, east) -> screen axes x = east, y = -north
  const cxx = cov[2], cyy = cov[0], cxy = -cov[1];
  const m = (cxx + cyy) / 2, d = Math.sqrt(((cxx - cyy) / 2) ** 2 + cxy ** 2);
  const l1 = Math.max(m + d, 0), l2 = Math.max(m - d, 0);
  const ang = 0.5 * Math.atan2(2 * cxy, cxx - cyy) * 180 / Math.PI;
  return el("ellipse", { class: "ellipse", cx, cy, rx: 2 * Math.sqrt(l1) * s, ry: 2 * Math.sqrt(l2) * s,
                         transform: `rotate(${ang} ${cx} ${cy})` });
}

function silentIds() {
  const out = new Set();
  if (view.health) for (const r of view.health.robots) if (r.silent) out.add(r.id);
  return out;
}

function render() {
  const est = view.est, cand = view.cand;
  if (!est || !est.rows) return;
  const line = $("statusline");
  line.className = "status-" + (est.status || "waiting");
  $("status").textContent = est.status;
  $("state").textContent = est.state || "";
  $("cycle").textContent = est.cycle === undefined ? "" : `cycle ${est.cycle}, t = ${fmt(est.t, 1)} s, origin ${est.origin}`;
  $("reason").textContent = est.message || "";
  const b = bounds(est, cand);
  drawGrid(b);
  const ell = $("ellipses"), ghosts = $("ghosts"), robots = $("robots");
  ell.replaceChildren(); ghosts.replaceChildren(); robots.replaceChildren();
  const silent = silentIds();
  est.rows.forEach((r, i) => {
    if (r.north === null || r.east === null) return;
    const cx = b.x(r.east), cy = b.y(r.north);
    const cov = est.covariance && est.covariance[i];
    if (cov && r.id !== est.origin) ell.appendChild(ellipse(cov, cx, cy, b.s));
    const g = el("g", { class: `robot ${r.status}${r.id === est.origin ? " origin" : ""}${silent.has(r.id) ? " silent" : ""}`,
                        "data-id": r.id });
    const c = el("circle", { cx, cy, r: 6 });
    c.appendChild(el("title", {}, `robot ${r.id}: north ${fmt(r.north, 2)} m, east ${fmt(r.east, 2)} m, ` +
                                   `depth ${fmt(r.down, 1)} m, ${r.status}`));
    g.appendChild(c);
    g.appendChild(el("text", { x: cx + 8, y: cy - 8 }, `${r.id} (${fmt(r.down, 0)} m)`));
    robots.appendChild(g);
  });
  const note = $("ghost-note");
  const many = cand && cand.candidates && cand.candidates.length > 1;
  if (many) {
    cand.candidates.slice(1).forEach((c, k) => {
      c.forEach((p, i) => {
        if (!p) return;
        const gh = el("circle", { class: "ghost", cx: b.x(p[1]), cy: b.y(p[0]), r: 5,
                                  "data-candidate": k + 1, "data-id": cand.ids[i] });
        gh.appendChild(el("title", {}, `candidate ${k + 2}: robot ${cand.ids[i]}`));
        ghosts.appendChild(gh);
      });
    });
    note.hidden = false;
    note.textContent = `${cand.candidates.length} configurations fit the data (dashed: the other candidates). ` +
                       `Why: ${cand.message}`;
  } else {
    note.hidden = true;
    note.textContent = "";
  }
  renderTable();
}

function renderTable() {
  const est = view.est;
  if (!est || !est.rows) return;
  const heard = {};
  if (view.health) for (const r of view.health.robots) heard[r.id] = r;
  const geo = est.rows.some(r => r.lat !== undefined && r.lat !== null);
  for (const th of document.querySelectorAll("th.geo")) th.hidden = !geo;
  const body = document.querySelector("#robot-table tbody");
  body.replaceChildren();
  for (const r of est.rows) {
    const h = heard[r.id];
    const tr = document.createElement("tr");
    tr.dataset.id = r.id;
    if (h && h.silent) tr.className = "silent";
    const sig = r.sigma_north === null || r.sigma_north === undefined ? "" :
      fmt(Math.hypot(r.sigma_north, r.sigma_east), 2);
    const age = !h || h.age_s === null ? "never" : `${fmt(h.age_s, 1)} s ago${h.silent ? " (silent)" : ""}`;
    const cells = [r.id, fmt(r.north, 2), fmt(r.east, 2), fmt(r.down, 1), sig, r.status, age];
    if (geo) cells.push(fmt(r.lat, 6), fmt(r.lon, 6));
    for (const v of cells) {
      const td = document.createElement("td");
      td.textContent = v;
      tr.appendChild(td);
    }
    body.appendChild(tr);
  }
}

// ---------------------------------------------------------------- link health
function renderHealth() {
  const h = view.health;
  if (!h) return;
  const f = h.frames, lat = h.latency_ms;
  const items = [["received", f.received], ["accepted", f.accepted], ["rejected", f.rejected],
                 ["update latency", lat.last === null ? "" : `${fmt(lat.last, 1)} ms (mean ${fmt(lat.mean, 1)}, max ${fmt(lat.max, 1)})`],
                 ["silent robots", h.robots.filter(r => r.silent).map(r => r.id).join(", ") || "none"],
                 ["authenticated", h.authenticated ? "yes" : "no"],
                 ["queue", `${h.queue.waiting} / ${h.queue.max}`]];
  const dl = $("link");
  dl.replaceChildren();
  for (const [k, v] of items) {
    const dt = document.createElement("dt"); dt.textContent = k;
    const dd = document.createElement("dd"); dd.textContent = v; dd.dataset.key = k;
    dl.append(dt, dd);
  }
  const body = document.querySelector("#rejects tbody");
  body.replaceChildren();
  for (const [k, v] of Object.entries(h.rejected_by_reason)) {
    if (!v) continue;
    const tr = document.createElement("tr");
    tr.dataset.reason = k;
    for (const x of [k, v]) { const td = document.createElement("td"); td.textContent = x; tr.appendChild(td); }
    body.appendChild(tr);
  }
  const ol = $("recent-rejects");
  ol.replaceChildren();
  for (const r of h.recent_rejects.slice(-10).reverse()) {
    const li = document.createElement("li");
    li.textContent = `${r.source} ${r.reason}: ${r.message}`;
    ol.appendChild(li);
  }
  renderTable();
  if (view.est) {   // silent flags on the plot follow the health
    const silent = silentIds();
    for (const g of document.querySelectorAll("#robots .robot"))
      g.classList.toggle("silent", silent.has(Number(g.dataset.id)));
  }
}

async function pollHealth() {
  try { view.health = await getJSON("/api/health"); renderHealth(); } catch (e) { /* server gone: keep the last */ }
}

// ---------------------------------------------------------------- the journal's time scrubber
function updateScrubber() {
  const s = $("time");
  s.max = Math.max(0, view.history.length - 1);
  if (view.following) s.value = s.max;
  const c = view.history[Number(s.value)];
  $("time-label").textContent = c ? `cycle ${c.cycle}, t = ${fmt(c.t, 1)} s (${c.status})` : "";
}

async function loadHistory() {
  try { view.history = (await getJSON("/api/history")).cycles; updateScrubber(); } catch (e) { /* later */ }
}

async function showCycle(k) {
  const [est, cand] = await Promise.all([getJSON(`/api/estimate?cycle=${k}`), getJSON(`/api/candidates?cycle=${k}`)]);
  view.est = est; view.cand = cand;
  render();
}

$("time").addEventListener("input", async () => {
  const c = view.history[Number($("time").value)];
  if (!c) return;
  view.following = false;
  $("follow").hidden = false;
  $("mode-text").textContent = "viewing the journal";
  updateScrubber();
  await showCycle(c.cycle);
});

$("follow").addEventListener("click", async () => {
  view.following = true;
  $("follow").hidden = true;
  $("mode-text").textContent = "following live updates";
  await refreshLatest();
  updateScrubber();
});

// ---------------------------------------------------------------- live updates
async function refreshLatest() {
  const [est, cand] = await Promise.all([getJSON("/api/estimate"), getJSON("/api/candidates")]);
  if (!view.following) return;
  view.est = est; view.cand = cand;
  render();
}

function listen() {
  const src = new EventSource("/api/events");
  src.addEventListener("estimate", async ev => {
    const est = JSON.parse(ev.data);
    const last = view.history[view.history.length - 1];
    if (last && est.cycle === last.cycle + 1) {
      view.history.push({ cycle: est.cycle, t: est.t, status: est.status });
      updateScrubber();
    } else if (!last || est.cycle > last.cycle) {
      await loadHistory();   // cycles solved before this page listened, or updates a slow page missed
    }
    if (!view.following) return;
    view.est = est;
    try { view.cand = await getJSON("/api/candidates"); } catch (e) { view.cand = null; }
    render();
  });
}

(async function main() {
  await pollHealth();
  await loadHistory();
  try { await refreshLatest(); } catch (e) { /* nothing solved yet */ }
  listen();
  setInterval(pollHealth, 1000);
})();
