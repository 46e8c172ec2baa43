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

function renderCounters(node, store, extra = {}) {
  if (!store) return;
  const ex = store.examples || {};
  const parts = [
    ["clicks", store.clicks],
    ["annotation s", store.annotation_seconds],
    ["examples", Object.entries(ex).map(([k, v]) => k + " " + v).join(", ")],
  ];
  for (const [k, v] of Object.entries(extra)) parts.push([k, typeof v === "object" ? JSON.stringify(v) : v]);
  node.replaceChildren(...parts.map(([k, v]) => {
    const s = el("span", { "data-counter": k });
    s.append(el("b", {}, k + ": "), document.createTextNode(String(v)));
    return s;
  }));
}
