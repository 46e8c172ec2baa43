// Live monitor: polls /api/monitor and shows the tree, the latest frame with detections, counters, the
// TFOD queue and fit progress, and strip charts of the leaves' signals (servo error, depth estimate).
"use strict";

const $ = (id) => document.getElementById(id);
let lastSeq = -1;

function treeNode(n) {
  const li = el("li", { class: "node status-" + n.status, "data-name": n.name, "data-status": n.status });
  li.append(el("span", { class: "badge" }, n.status), el("span", { class: "name" }, " " + n.name),
            el("span", { class: "type" }, " " + n.type));
  if (n.message) li.append(el("span", { class: "msg" }, " - " + n.message));
  if (n.children && n.children.length) {
    const ul = el("ul");
    ul.append(...n.children.map(treeNode));
    li.append(ul);
  }
  return li;
}

const COLOURS = ["#1565c0", "#c62828", "#2e7d32", "#ef6c00", "#6a1b9a"];
const WINDOW_S = 60;

function stripChart(canvas, series) {
  // each series [[t, value], ...] over the last WINDOW_S seconds of robot time, with its name
  const ctx = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height, pad = 30;
  ctx.clearRect(0, 0, w, h);
  const names = Object.keys(series).filter((n) => series[n].length);
  const tEnd = Math.max(...names.map((n) => series[n][series[n].length - 1][0]), 0);
  const shown = {};
  let vMax = 0, count = 0;
  for (const n of names) {
    shown[n] = series[n].filter((p) => p[0] >= tEnd - WINDOW_S);
    for (const p of shown[n]) vMax = Math.max(vMax, p[1]);
    count += shown[n].length;
  }
  canvas.dataset.points = String(count);
  vMax = vMax > 0 ? vMax * 1.1 : 1;
  ctx.strokeStyle = "#999";
  ctx.strokeRect(pad, 5, w - pad - 5, h - pad);
  ctx.fillStyle = "#333";
  ctx.font = "11px sans-serif";
  ctx.fillText(vMax.toPrecision(3), 2, 14);
  ctx.fillText("0", 2, h - pad + 5);
  ctx.fillText("t = " + tEnd.toFixed(1) + " s", w - 80, h - 8);
  const tStart = Math.min(...names.map((n) => (shown[n].length ? shown[n][0][0] : tEnd)), tEnd);
  const span = Math.max(tEnd - tStart, 5);          // up to WINDOW_S: a new series fills the chart
  const x = (t) => pad + (w - pad - 5) * (1 - (tEnd - t) / span);
  const y = (v) => 5 + (h - pad) * (1 - v / vMax);
  names.forEach((n, k) => {
    ctx.strokeStyle = COLOURS[k % COLOURS.length];
    ctx.beginPath();
    shown[n].forEach((p, i) => (i ? ctx.lineTo(x(p[0]), y(p[1])) : ctx.moveTo(x(p[0]), y(p[1]))));
    ctx.stroke();
    ctx.fillStyle = ctx.strokeStyle;
    ctx.fillText(n, pad + 6 + 110 * k, h - 8);
  });
}

function renderCharts(series) {
  const errors = {}, depth = {};
  for (const [name, points] of Object.entries(series || {})) {
    if (name.endsWith("_error_px")) errors[name.replace("_error_px", "")] = points;
    else if (name === "depth_estimate_m") depth["depth"] = points;
  }
  stripChart($("chart-error"), errors);
  stripChart($("chart-depth"), depth);
}

async function poll() {
  try {
    const m = await api("api/monitor");
    renderCounters($("counters"), m.store, m.counters);
    renderTrainer(m.trainer);
    if (m.seq === lastSeq) return;
    lastSeq = m.seq;
    if (m.tree) $("tree").replaceChildren(treeNode(m.tree));
    renderCharts(m.series);
    $("updated").textContent = m.updated ? "updated " + new Date(m.updated * 1000).toLocaleTimeString() : "";
    if (m.has_frame) {
      $("frame").src = withToken("api/monitor/frame.jpg?seq=" + m.seq);
      $("frame-info").textContent = m.frame_stamp != null ? "robot t = " + m.frame_stamp.toFixed(2) + " s" : "";
    }
    $("detections-head").textContent = m.detections.length ? m.detections.length + " detection(s) on this frame"
                                                             : "no detection on this frame";
    $("detections").replaceChildren(...m.detections.map((d) =>
      el("li", {}, d.label + (d.score != null ? " " + d.score.toFixed(2) : "") + " [" +
         d.box.map((v) => Math.round(v)).join(", ") + "]")));
  } catch (e) {
    $("updated").textContent = "cannot reach the server: " + e.message;
  }
}

$("annotate-link").href = withToken("./");
poll();
setInterval(poll, 500);
