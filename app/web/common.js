// Shared by the annotation page and the monitor: token-aware fetch and small DOM helpers.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token") || "";

function withToken(url) {
  if (!TOKEN) return url;
  return url + (url.includes("?") ? "&" : "?") + "token=" + encodeURIComponent(TOKEN);
}

async function api(path, options = {}) {
  const headers = Object.assign({}, options.headers || {});
  if (TOKEN) headers["Authorization"] = "Bearer " + TOKEN;
  if (options.json !== undefined) {
    headers["Content-Type"] = "application/json";
    options.body = JSON.stringify(options.json);
  }
  const res = await fetch(path, Object.assign({}, options, { headers }));
  let data = null;
  try { data = await res.json(); } catch (e) { data = null; }
  if (!res.ok) {
    const msg = (data && data.error) || res.status + " " + res.statusText;
    const err = new Error(msg);
    err.status = res.status;
    throw err;
  }
  return data;
}

function el(tag, attrs = {}, text = "") {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text) node.textContent = text;
  return node;
}

const STORE_COUNTERS = ["clicks", "annotation_seconds", "examples", "images", "classes", "version"];

function plain(v) {
  // {"find": 1, "servo": 0} -> "find 1, servo 0"; nested values as JSON
  if (v === null || typeof v !== "object") return String(v);
  return Object.entries(v).map(([k, x]) => k + " " + (typeof x === "object" ? JSON.stringify(x) : x)).join(", ");
}

function renderCounters(node, store, extra = {}) {
  // the store's counters, then the mission's own (picks, ...); a mission that passes the store's
  // counters along with its own must not show them twice
  if (!store) return;
  const parts = [
    ["clicks", store.clicks],
    ["annotation s", store.annotation_seconds],
    ["examples (boxed + negative)", plain(store.examples || {})],
    ["TFOD queue (images to annotate)", (store.images || {}).pending || 0],
  ];
  for (const [k, v] of Object.entries(extra || {})) {
    if (!STORE_COUNTERS.includes(k)) parts.push([k, plain(v)]);
  }
  node.replaceChildren(...parts.map(([k, v]) => {
    const s = el("span", { "data-counter": k });
    s.append(el("b", {}, k + ": "), document.createTextNode(String(v)));
    return s;
  }));
}

function renderTrainer(t) {
  // the retrain progress bar (#progress, #progress-state, #progress-detail) of both pages
  if (!t) return;
  document.getElementById("progress-state").textContent =
    t.state === "running" ? "running" + (t.queued ? " (+ refit queued)" : "") : (t.queued ? "starting" : t.state);
  document.getElementById("progress").value = t.fraction || 0;
  const bits = [];
  if (t.state === "running") bits.push(Math.round(100 * (t.fraction || 0)) + " %");
  if (t.examples) bits.push(t.examples + " images, " + t.boxes + " boxes");
  if (t.checkpoint_version !== null && t.checkpoint_version !== undefined) bits.push("checkpoint v" + t.checkpoint_version);
  if (t.seconds) bits.push(t.seconds.toFixed(1) + " s");
  if (t.error && t.state !== "done") bits.push(t.error);
  document.getElementById("progress-detail").textContent = bits.join(" | ");
}
