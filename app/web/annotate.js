// Annotation page: draw / move / resize / delete boxes on pending TFOD failure images.
// Boxes live in image pixels; the canvas shows the image scaled by `view.scale`.
"use strict";

const HANDLE = 8;         // canvas px around a corner that grabs it for resizing
const MIN_BOX = 2;        // image px: smaller drags are treated as clicks, not boxes
const COLOURS = ["#e6194b", "#3cb44b", "#4363d8", "#f58231", "#911eb4", "#42d4f4", "#f032e6", "#bfef45", "#9a6324"];

const $ = (id) => document.getElementById(id);
const canvas = $("canvas");
const ctx = canvas.getContext("2d");

const view = {
  queue: [], classes: [], allowNew: true,
  current: null, img: null, scale: 1,
  boxes: [], sel: -1, drag: null,
  shownAt: 0, lastDoneAt: 0, busy: false,
};
window.annotator = view;   // for debugging and tests

function now() { return performance.now(); }
function setError(msg) { $("error").textContent = msg || ""; }
function setMessage(msg) { $("message").textContent = msg || ""; }
function currentClass() { return $("class-input").value.trim(); }
function colourOf(label) {
  const names = knownClasses();
  const i = names.indexOf(label);
  return COLOURS[(i < 0 ? names.length : i) % COLOURS.length];
}

// ---- queue and state --------------------------------------------------------------------

function rebuildIfChanged(node, content, build) {
  // the page polls every second; rebuilding an unchanged list each time detaches the element under
  // a person's mouse between mousedown and mouseup, and the click is lost (or a later action lands
  // on another image): rebuild only when what the list shows has changed
  const sig = JSON.stringify(content);
  if (node.dataset.sig === sig) return;
  node.dataset.sig = sig;
  node.replaceChildren(...build());
}

function renderQueue() {
  const current = view.current ? view.current.id : null;
  rebuildIfChanged($("queue"), [current, view.queue], () => view.queue.map((item) => {
    const li = el("li", { "data-id": item.id });
    if (view.current && item.id === view.current.id) li.classList.add("current");
    li.append(el("b", {}, "#" + item.id + " " + item.task), document.createTextNode(failureOf(item)), el("br"),
              el("span", { class: "reason" }, item.reason));
    li.addEventListener("click", () => loadImage(item));
    return li;
  }));
  $("pending-count").textContent = String(view.queue.length);
  renderViews();
}

function failureOf(item) {
  // " (2/4)": the image's place among the images its task failure saved
  const f = item.failure;
  return f && f.count > 1 ? " (" + f.index + "/" + f.count + ")" : "";
}

function renderViews() {
  // every view the current image's failure saved, small: a Find failure's n views are judged
  // together (which one shows the object best?); judged ones are greyed, pending ones open on click
  const strip = $("failure-views");
  const item = view.current, f = item && item.failure;
  const pending = new Set(view.queue.map((q) => q.id));
  const sig = f && f.count > 1 ? item.id + ":" + [...Array(f.count).keys()].map((k) => pending.has(f.first + k) ? 1 : 0).join("") : "";
  if (sig === view.viewsSig) return;          // unchanged: keep the thumbnails (no refetch every second)
  view.viewsSig = sig;
  if (!sig) { strip.replaceChildren(); return; }
  const figures = [];
  for (let k = 0; k < f.count; k++) {
    const id = f.first + k, open = pending.has(id);
    const fig = el("figure", { class: "view" + (id === item.id ? " current" : "") + (open ? "" : " judged"), "data-id": id });
    fig.append(el("img", { src: withToken("api/images/" + id + "/png"), alt: "view " + (k + 1) + " of " + f.count }),
               el("figcaption", {}, "#" + id + " " + (k + 1) + "/" + f.count + (open ? "" : " judged")));
    if (open && id !== item.id) fig.addEventListener("click", () => loadImage(view.queue.find((q) => q.id === id)));
    figures.push(fig);
  }
  strip.replaceChildren(el("h3", {}, "This failure's views"), ...figures);
}

function knownClasses() {
  // the store's classes, then names typed on this image that the store does not have yet
  const typed = view.boxes.map((b) => b.label).filter((l) => l && !view.classes.includes(l));
  return [...view.classes, ...new Set(typed)];
}

function renderClasses() {
  const names = knownClasses();
  rebuildIfChanged($("class-list"), names, () => names.map((c) => el("option", { value: c })));
  rebuildIfChanged($("class-keys"), names.slice(0, 9), () => names.slice(0, 9).map((c, i) => {
    const s = el("span", { class: "class-key", "data-class": c }, (i + 1) + " " + c);
    s.style.borderColor = colourOf(c);
    s.addEventListener("click", () => pickClass(c));
    return s;
  }));
}

async function refresh() {
  try {
    const s = await api("api/state");
    view.queue = s.pending;
    view.classes = s.classes;
    view.allowNew = s.allow_new_classes;
    if (view.current && !view.busy && !view.queue.some((q) => q.id === view.current.id)) {
      // judged elsewhere (another page, an import) or a different store behind a restarted server:
      // its boxes would be refused or land on the wrong image
      setMessage("Image #" + view.current.id + " is no longer pending (handled elsewhere); showing the next one");
      view.current = null; view.img = null; view.boxes = []; view.sel = -1; view.drag = null;
    }
    renderQueue();
    renderClasses();
    renderTrainer(s.trainer);
    renderCounters($("counters"), s.counters, { pending: s.pending.length });
    if (!view.current && view.queue.length) await loadImage(view.queue[0]);
    if (!view.current) {
      const info = $("image-info");
      info.textContent = "No pending image: a running mission asks here when a task fails.";
      delete info.dataset.imageId;
      draw();
    }
  } catch (e) {
    setError("cannot reach the server: " + e.message);
  }
}

async function loadImage(item) {
  const img = new Image();
  img.src = withToken("api/images/" + item.id + "/png");
  try { await img.decode(); } catch (e) { setError("cannot load image " + item.id); return; }
  view.current = item; view.img = img; view.boxes = []; view.sel = -1; view.drag = null;
  view.scale = Math.min(1.25, 960 / img.width, 720 / img.height);
  canvas.width = Math.round(img.width * view.scale);
  canvas.height = Math.round(img.height * view.scale);
  view.shownAt = view.lastDoneAt = now();
  const info = $("image-info");
  const f = item.failure;
  const part = f && f.count > 1 ? ", image " + f.index + " of " + f.count + " of this failure" : "";
  info.replaceChildren(el("b", {}, "Image #" + item.id), document.createTextNode(
    " - task " + item.task + ": " + item.reason + " (detector v" + (item.detector_version ?? "none") + ", " +
    item.width + "x" + item.height + part + ")"));
  info.dataset.imageId = item.id;
  setError(""); renderQueue(); draw(); canvas.focus();
}

function nextImage() {
  view.current = null; view.img = null; view.boxes = []; view.sel = -1;
  return refresh();
}

// ---- drawing ----------------------------------------------------------------------------

function draw() {
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!view.img) {
    ctx.fillStyle = "#666"; ctx.font = "16px sans-serif";
    ctx.fillText("No pending failure image.", 20, 30);
    updateBoxCount();
    return;
  }
  ctx.drawImage(view.img, 0, 0, canvas.width, canvas.height);
  const s = view.scale;
  view.boxes.forEach((b, i) => {
    const c = colourOf(b.label);
    ctx.lineWidth = i === view.sel ? 3 : 2;
    ctx.strokeStyle = c;
    ctx.strokeRect(b.x1 * s, b.y1 * s, (b.x2 - b.x1) * s, (b.y2 - b.y1) * s);
    ctx.font = "13px sans-serif";
    const text = (i + 1) + ": " + (b.label || "(no class)");
    ctx.fillStyle = c;
    ctx.fillRect(b.x1 * s, Math.max(0, b.y1 * s - 16), ctx.measureText(text).width + 6, 16);
    ctx.fillStyle = "#fff";
    ctx.fillText(text, b.x1 * s + 3, Math.max(12, b.y1 * s - 4));
    if (i === view.sel) {
      for (const [x, y] of corners(b)) { ctx.fillStyle = c; ctx.fillRect(x * s - 4, y * s - 4, 8, 8); }
    }
  });
  updateBoxCount();
}

function updateBoxCount() {
  $("box-count").textContent = view.boxes.length + " box" + (view.boxes.length === 1 ? "" : "es");
  const names = knownClasses().join("\n");
  if (names !== view.shownClasses) { view.shownClasses = names; renderClasses(); }
}

function corners(b) { return [[b.x1, b.y1], [b.x2, b.y1], [b.x1, b.y2], [b.x2, b.y2]]; }

function toImage(ev) {
  // the image fills the canvas's content box: leave out its border (clientLeft/Top), or every box
  // drifts toward the top-left, by up to ~2 px at the far edge of a 1 px-bordered 800 px canvas
  const r = canvas.getBoundingClientRect();
  const x = (ev.clientX - r.left - canvas.clientLeft) * (canvas.width / canvas.clientWidth) / view.scale;
  const y = (ev.clientY - r.top - canvas.clientTop) * (canvas.height / canvas.clientHeight) / view.scale;
  return [Math.min(Math.max(x, 0), view.img.width), Math.min(Math.max(y, 0), view.img.height)];
}

function hit(x, y) {
  // a corner of the selected box first, then any corner, then the smallest box containing the point
  const tol = HANDLE / view.scale;
  const order = view.sel >= 0 ? [view.sel, ...view.boxes.keys()] : [...view.boxes.keys()];
  for (const i of order) {
    const cs = corners(view.boxes[i]);
    for (let k = 0; k < 4; k++) {
      if (Math.abs(cs[k][0] - x) <= tol && Math.abs(cs[k][1] - y) <= tol) return { mode: "resize", idx: i, corner: k };
    }
  }
  let best = -1, area = Infinity;
  view.boxes.forEach((b, i) => {
    if (x >= b.x1 && x <= b.x2 && y >= b.y1 && y <= b.y2) {
      const a = (b.x2 - b.x1) * (b.y2 - b.y1);
      if (a < area) { area = a; best = i; }
    }
  });
  return best >= 0 ? { mode: "move", idx: best } : null;
}

canvas.addEventListener("mousedown", (ev) => {
  if (!view.img || ev.button !== 0) return;
  ev.preventDefault();
  canvas.focus();
  const [x, y] = toImage(ev);
  const h = hit(x, y);
  const t0 = now();
  if (h) {
    view.sel = h.idx;
    view.drag = Object.assign(h, { x0: x, y0: y, orig: Object.assign({}, view.boxes[h.idx]), t0 });
    const c = view.boxes[h.idx].label;
    if (c) $("class-input").value = c;
  } else {
    view.boxes.push({ x1: x, y1: y, x2: x, y2: y, label: currentClass(), seconds: 0 });
    view.sel = view.boxes.length - 1;
    view.drag = { mode: "draw", idx: view.sel, x0: x, y0: y, t0 };
  }
  draw();
});

window.addEventListener("mousemove", (ev) => {
  const d = view.drag;
  if (!d || !view.img) return;
  const [x, y] = toImage(ev);
  const b = view.boxes[d.idx];
  if (d.mode === "draw") {
    b.x1 = Math.min(d.x0, x); b.x2 = Math.max(d.x0, x); b.y1 = Math.min(d.y0, y); b.y2 = Math.max(d.y0, y);
  } else if (d.mode === "move") {
    const o = d.orig, w = o.x2 - o.x1, hgt = o.y2 - o.y1;
    const nx = Math.min(Math.max(o.x1 + x - d.x0, 0), view.img.width - w);
    const ny = Math.min(Math.max(o.y1 + y - d.y0, 0), view.img.height - hgt);
    b.x1 = nx; b.y1 = ny; b.x2 = nx + w; b.y2 = ny + hgt;
  } else if (d.mode === "resize") {
    const o = d.orig;
    // the opposite corner stays put
    const fx = d.corner % 2 === 0 ? o.x2 : o.x1, fy = d.corner < 2 ? o.y2 : o.y1;
    b.x1 = Math.min(fx, x); b.x2 = Math.max(fx, x); b.y1 = Math.min(fy, y); b.y2 = Math.max(fy, y);
  }
  draw();
});

window.addEventListener("mouseup", () => {
  const d = view.drag;
  if (!d) return;
  view.drag = null;
  const b = view.boxes[d.idx];
  if (d.mode === "draw") {
    if (b.x2 - b.x1 < MIN_BOX || b.y2 - b.y1 < MIN_BOX) {
      view.boxes.splice(d.idx, 1);           // a click on empty image: deselect
      view.sel = -1;
    } else {
      const t = now();
      b.seconds = (t - view.lastDoneAt) / 1000;  // time spent on this box, from the previous one
      view.lastDoneAt = t;
      if (!b.label) setError("box " + (d.idx + 1) + " has no class: type one or press a digit");
    }
  } else {
    const t = now();
    b.seconds += (t - d.t0) / 1000;           // moving / resizing counts toward that box
    view.lastDoneAt = t;
  }
  draw();
});

// ---- editing ----------------------------------------------------------------------------

function pickClass(name) {
  $("class-input").value = name;
  applyClass();
}

function applyClass() {
  const c = currentClass();
  if (!c) return;
  if (!view.allowNew && !view.classes.includes(c)) {
    setError("unknown class '" + c + "': new classes are not allowed here");
    return;
  }
  if (view.sel >= 0) { view.boxes[view.sel].label = c; setError(""); }
  draw();
}

function deleteSelected() {
  if (view.sel < 0) return;
  view.boxes.splice(view.sel, 1);
  view.sel = -1;
  draw();
}

async function submit() {
  if (!view.current || view.busy) return;
  if (!view.boxes.length) { setError("no boxes drawn: draw one, or press n if the image has no task object"); return; }
  const unlabeled = view.boxes.findIndex((b) => !b.label);
  if (unlabeled >= 0) { setError("box " + (unlabeled + 1) + " has no class"); view.sel = unlabeled; draw(); return; }
  const round = (v) => Math.round(v * 100) / 100;
  const body = {
    boxes: view.boxes.map((b) => ({ x1: round(b.x1), y1: round(b.y1), x2: round(b.x2), y2: round(b.y2),
                                   label: b.label, seconds: round(b.seconds) })),
    seconds: round((now() - view.shownAt) / 1000),
  };
  view.busy = true;
  try {
    const r = await api("api/annotate/" + view.current.id, { method: "POST", json: body });
    setMessage("Saved " + body.boxes.length + " box(es) on image #" + r.image.id + "; " + retrainNote(r.trainer));
    renderTrainer(r.trainer);
    await nextImage();
  } catch (e) {
    setError("not saved: " + e.message);
  } finally { view.busy = false; }
}

function retrainNote(t) {
  // the POST answers with the trainer right after the request: a submit shows as queued, not idle
  if (!t) return "no retrain on this server";
  if (t.waiting_for && t.waiting_for.length) {
    return "retrain starts once the failure's other " + (t.waiting_for.length === 1 ? "image (#" : "images (#") +
           t.waiting_for.join(", #") + ") " + (t.waiting_for.length === 1 ? "is" : "are") + " done";
  }
  if (t.queued) return t.state === "running" ? "refit queued after the running one" : "retrain started";
  if (t.state === "running") return "retrain running";
  return "no retrain (no boxes in the examples yet)";
}

async function markNegative() {
  if (!view.current || view.busy) return;
  view.busy = true;
  try {
    const r = await api("api/negative/" + view.current.id, { method: "POST",
                        json: { seconds: Math.round((now() - view.shownAt) / 10) / 100 } });
    setMessage("Image #" + r.image.id + " marked as a true negative; " + retrainNote(r.trainer));
    renderTrainer(r.trainer);
    await nextImage();
  } catch (e) {
    setError("not saved: " + e.message);
  } finally { view.busy = false; }
}

function skip() {
  if (!view.current || view.queue.length < 2) return;
  const i = view.queue.findIndex((q) => q.id === view.current.id);
  loadImage(view.queue[(i + 1) % view.queue.length]);
}

$("submit").addEventListener("click", submit);
$("negative").addEventListener("click", markNegative);
$("skip").addEventListener("click", skip);
$("delete-box").addEventListener("click", deleteSelected);
$("class-input").addEventListener("change", applyClass);
$("class-input").addEventListener("keydown", (ev) => {
  if (ev.key === "Enter") { ev.preventDefault(); ev.stopPropagation(); applyClass(); canvas.focus(); }
  if (ev.key === "Escape") canvas.focus();
});

document.addEventListener("keydown", (ev) => {
  if (ev.target instanceof HTMLInputElement) return;     // typing a class name
  if (ev.target instanceof HTMLButtonElement && (ev.key === "Enter" || ev.key === " ")) return;  // the button's own click
  if (ev.key >= "1" && ev.key <= "9") {
    const c = knownClasses()[Number(ev.key) - 1];
    if (c) pickClass(c);
  } else if (ev.key === "Delete" || ev.key === "Backspace") {
    ev.preventDefault(); deleteSelected();
  } else if (ev.key === "n") {
    markNegative();
  } else if (ev.key === "Enter") {
    ev.preventDefault(); submit();
  } else if (ev.key === "s") {
    skip();
  } else if (ev.key === "Escape") {
    view.sel = -1; draw();
  } else return;
});

$("monitor-link").href = withToken("monitor");
refresh();
setInterval(refresh, 1000);
