// The daemon's live page: polls GET /live/state and draws it. Plain DOM (no framework, no build step); every value from
// the daemon goes in as text (textContent), never as markup.
"use strict";

const POLL_MS = 1000;
const shown = new Map(); // view id -> its card, so a card's pictures load once

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v; else if (k === "text") e.textContent = v; else e.setAttribute(k, v);
  }
  for (const c of children) if (c !== null && c !== undefined) e.append(c);
  return e;
}

function fmt(x, digits = 2) {
  return x === null || x === undefined ? "n/a" : Number(x).toFixed(digits);
}

function ms(seconds) {
  return seconds === null || seconds === undefined ? "n/a" : `${(1000 * seconds).toFixed(0)} ms`;
}

function drawStatus(s) {
  const state = document.getElementById("state");
  state.textContent = s.state;
  state.className = `badge ${s.state}`;
  document.getElementById("summary").textContent =
    `${s.mode} · model ${s.model} · ${s.strategy} · ${s.jobs} jobs · up ${fmt(s.uptime_s, 0)} s` +
    (s.reason ? ` · ${s.reason}` : "") + (s.holding ? " · holding an object" : "");
}

function drawHealth(h) {
  const body = document.querySelector("#health tbody");
  body.replaceChildren();
  for (const [name, d] of Object.entries(h.devices)) {
    body.append(el("tr", {"data-device": name},
      el("td", {text: name}), el("td", {class: d.level, text: d.level}),
      el("td", {text: d.staleness_s === null || d.staleness_s === undefined ? "" : fmt(d.staleness_s, 1)}),
      el("td", {text: d.reason || ""})));
  }
  body.append(el("tr", {}, el("td", {text: "tactile link"}), el("td", {text: ""}), el("td", {text: ""}),
    el("td", {text: `${fmt(100 * h.tactile_dropped_fraction, 1)} % frames dropped`})));
}

function drawJob(job) {
  const box = document.getElementById("job");
  if (!job) { box.textContent = "none"; box.className = "muted"; return; }
  box.className = "";
  const tried = (job.attempts || []).filter(a => a.skipped === null).length;
  box.replaceChildren(el("span", {class: `badge ${job.state === "done" ? job.outcome : "busy"}`, text: job.state}),
    ` ${job.kind} ${job.id}` + (job.task ? ` · task ${job.task}` : "") + (job.seed !== null && job.seed !== undefined ? ` · seed ${job.seed}` : "") +
    ` · ${tried} closed grasps` + (job.state !== "done" && job.started_wall_s ? ` so far · running ${fmt(Date.now() / 1000 - job.started_wall_s, 1)} s` : "") +
    (job.state === "done" && job.started_wall_s && job.finished_wall_s ? ` · took ${fmt(job.finished_wall_s - job.started_wall_s, 1)} s` : "") +
    (job.state === "done" && job.reason ? ` · ${job.reason}` : ""));
}

function probabilityBar(p, threshold) {
  const bar = el("div", {class: "bar", title: `P(success) ${fmt(p)} · threshold ${fmt(threshold)}`},
    el("div", {class: "fill", style: `width: ${p === null ? 0 : Math.round(100 * p)}%`}),
    el("div", {class: "thr", style: `left: ${Math.round(100 * threshold)}%`}));
  return el("div", {class: "prob"}, el("span", {class: "p-success", text: `P(success) ${fmt(p)}`}), bar,
    el("span", {class: "threshold", text: `threshold ${fmt(threshold)}`}));
}

function card(v) {
  const verdict = v.attempt_index === null ? "no candidate tried" :
    (v.committed ? "committed" : (v.skipped ? `skipped (${v.skipped})` : "rejected"));
  const title = el("h3", {},
    el("span", {class: `badge outcome ${v.request_outcome}`, text: v.request_outcome}),
    `job ${v.job_id} · task ${v.task}` + (v.seed !== null ? ` · seed ${v.seed}` : "") +
    (v.attempt_index === null ? "" : ` · attempt ${v.attempt_index + 1} of ${v.n_attempts}`),
    el("span", {class: "verdict", text: verdict + (v.chosen ? " (chosen)" : "")}));
  const pics = el("div", {class: "pictures"});
  const captions = {scene: "depth, candidates (green best .. red worst), gripper at this grasp",
                    tactile: "tactile channels over the image", task: "task map over the image"};
  for (const [kind, url] of Object.entries(v.picture_urls)) {
    pics.append(el("figure", {}, el("img", {class: kind, src: url, alt: `${kind} of attempt view ${v.id}`}),
      el("figcaption", {text: captions[kind] || kind})));
  }
  const rt = v.request_timings_s || {};
  const lat = el("div", {class: "latency"},
    `decision ${v.decision_ms === null ? "n/a" : `${fmt(v.decision_ms, 1)} ms`} · plan ${ms(rt.plan_s)} · request ${ms(rt.total_s)}` +
    ` · ${v.n_contacts === null ? "" : `${v.n_contacts} taxels in contact · `}` +
    `outcome: held ${v.held === null ? "n/a" : v.held}` + (v.oracle_success === null ? "" : ` · sim oracle: success ${v.oracle_success}`) +
    (v.task_success === null ? "" : ` · task success ${v.task_success}`) + (v.request_reason ? ` · ${v.request_reason}` : ""));
  const c = el("article", {class: "attempt" + (v.chosen ? " chosen" : ""), "data-view": String(v.id)}, title,
    probabilityBar(v.success_probability, v.threshold), pics, lat);
  if (v.task_probability !== null && v.task_probability !== undefined) {
    c.insertBefore(el("div", {class: "prob task-prob", text: `P(task success) ${fmt(v.task_probability)}`}), pics);
  }
  return c;
}

function drawViews(views) {
  const box = document.getElementById("attempts");
  document.getElementById("no-attempts").hidden = views.length > 0;
  const keep = new Set(views.map(v => v.id));
  for (const [id, c] of shown) if (!keep.has(id)) { c.remove(); shown.delete(id); }
  let prev = null;
  for (const v of views) { // newest first
    let c = shown.get(v.id);
    if (!c) { c = card(v); shown.set(v.id, c); }
    if (prev === null) box.prepend(c); else prev.after(c);
    prev = c;
  }
}

async function poll() {
  const err = document.getElementById("error");
  try {
    const r = await fetch("/live/state", {cache: "no-store", credentials: "same-origin"});
    if (!r.ok) throw new Error(`GET /live/state answered ${r.status}`);
    const s = await r.json();
    drawStatus(s.status);
    drawHealth(s.health);
    drawJob(s.job);
    drawViews(s.views);
    document.getElementById("updated").textContent = `updated ${new Date().toLocaleTimeString()}`;
    err.hidden = true;
  } catch (e) {
    err.textContent = `cannot reach the daemon: ${e.message}`;
    err.hidden = false;
  } finally {
    setTimeout(poll, POLL_MS);
  }
}

poll();
