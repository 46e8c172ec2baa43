// Live monitor: polls /api/monitor and shows the tree, the latest frame with detections and counters.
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

async function poll() {
  try {
    const m = await api("api/monitor");
    renderCounters($("counters"), m.store, m.counters);
    renderTrainer(m.trainer);
    if (m.seq === lastSeq) return;
    lastSeq = m.seq;
    if (m.tree) $("tree").replaceChildren(treeNode(m.tree));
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
