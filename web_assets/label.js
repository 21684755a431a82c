// The labelling page: the images the calibration asks a person for, one at a time on a canvas
// (click the named points of an eye-to-hand image, drag the ROI box of an eye-in-hand one);
// every change is saved at once through the API, which checks it and writes the label file.
// Then calibrate, see the fit's STD, and review the auto-labels: reject or correct them.
import { api, esc } from "./common.js";

const POINTS = [
  { name: "board_origin", title: "board origin", colour: "#ffd21f", hint: "the centre of the handle's top face" },
  { name: "feature_1", title: "feature 1", colour: "#ff4fd8", hint: "the centre of the red disc" },
  { name: "feature_2", title: "feature 2", colour: "#37e0ff", hint: "the centre of the blue square" },
];
const ROI_COLOUR = "#3dff7d";
const HIT = 10; // screen px within which a mark is grabbed
const MIN_BOX = 2; // image px: a smaller drag draws no box
const SHOWN = 40; // review thumbnails per camera until "show all"

const $ = id => document.getElementById(id);
const canvas = $("canvas"), ctx = canvas.getContext("2d");
const params = new URLSearchParams(location.search);
const state = {
  dataset: params.get("dataset"),
  k: +(params.get("k") ?? 8),
  toLabel: [], // [{id, camera, size, target, key}] the calibration asked for
  images: [], // what the editor steps through: toLabel, or the one auto-label being corrected
  index: 0,
  marks: {}, // key → marks as the API takes them: {points: {name: {uv}|{occluded}}} or {roi: …}
  history: {}, // key → {undo: [json], redo: [json]}
  saves: {}, // key → {busy, again, error}
  active: "board_origin",
  view: { scale: 1, tx: 0, ty: 0 },
  picture: null, // the current image, decoded
  drag: null,
  space: false,
  auto: null, // the auto-labels under review
  shown: SHOWN,
};

// ---------------------------------------------------------------------- marks
const current = () => state.images[state.index];
const isEyeToHand = img => img.camera === "eye_to_hand";
const emptyMarks = img => (isEyeToHand(img) ? { points: {} } : {});
const marksOf = img => state.marks[img.key] ?? emptyMarks(img);
const historyOf = img => (state.history[img.key] ??= { undo: [], redo: [] });
const finished = img => (isEyeToHand(img) ? POINTS.every(p => marksOf(img).points[p.name]) : !!marksOf(img).roi);
const begun = img => (isEyeToHand(img) ? Object.keys(marksOf(img).points).length > 0 : !!marksOf(img).roi);
const missingPoint = (img, after = -1) =>
  [...POINTS.slice(after + 1), ...POINTS.slice(0, after + 1)].find(p => !marksOf(img).points[p.name])?.name;
const fromLabel = label => (label.camera === "eye_to_hand" ? { points: label.points } : { roi: label.roi });
const imageUrl = id => `/api/datasets/${encodeURIComponent(state.dataset)}/images/${id.split("/").map(encodeURIComponent).join("/")}`;
const entry = (target, i) => ({ ...i, target, key: `${target}:${i.id}` });

/** Commit one change of an image's marks: undoable, drawn, saved. */
function commit(img, before, marks) {
  state.marks[img.key] = marks;
  if (JSON.stringify(marks) !== before) {
    const h = historyOf(img);
    h.undo.push(before);
    h.redo = [];
    save(img);
  }
  redraw();
}

function change(mutate) {
  const img = current();
  const before = JSON.stringify(marksOf(img));
  const marks = structuredClone(marksOf(img));
  mutate(marks);
  commit(img, before, marks);
}

function travel(from, to) {
  const img = current(), h = historyOf(img);
  if (!h[from].length) return;
  h[to].push(JSON.stringify(marksOf(img)));
  state.marks[img.key] = JSON.parse(h[from].pop());
  save(img);
  redraw();
}

function toggleOccluded() {
  const img = current();
  if (!isEyeToHand(img)) return change(m => (m.roi?.occluded ? delete m.roi : (m.roi = { occluded: true })));
  const name = state.active;
  const was = marksOf(img).points[name]?.occluded;
  change(m => (was ? delete m.points[name] : (m.points[name] = { occluded: true })));
  if (!was) state.active = missingPoint(img, POINTS.findIndex(p => p.name === name)) ?? name;
  redraw();
}

function deleteSelected() {
  change(m => (isEyeToHand(current()) ? delete m.points[state.active] : delete m.roi));
}

// ---------------------------------------------------------------------- autosave
async function save(img) {
  const s = (state.saves[img.key] ??= { busy: false, again: false, error: null });
  if (s.busy) return void (s.again = true);
  s.busy = true;
  showSaveState();
  do {
    s.again = false;
    const url = `/api/datasets/${encodeURIComponent(state.dataset)}/${img.target}/${img.id}`;
    try {
      if (img.target === "corrections" && !finished(img)) throw new Error("a correction is saved once every point is marked");
      await api(url, begun(img) ? { method: "PUT", body: marksOf(img) } : { method: "DELETE" });
      s.error = null;
    } catch (err) {
      s.error = err.message;
    }
  } while (s.again);
  s.busy = false;
  showSaveState();
  renderPanel();
}

function showSaveState() {
  const saves = Object.values(state.saves);
  const error = saves.find(s => s.error)?.error;
  const [text, kind] = saves.some(s => s.busy) ? ["saving …", "saving"]
    : error ? [`not saved: ${error}`, "error"] : ["all changes saved", "saved"];
  Object.assign($("save-state"), { textContent: text });
  $("save-state").dataset.state = kind;
}

const saved = () => new Promise(resolve => {
  const check = () => (Object.values(state.saves).some(s => s.busy) ? requestAnimationFrame(check) : resolve());
  check();
});

// ---------------------------------------------------------------------- view
function stageSize() {
  const r = $("stage").getBoundingClientRect();
  return [r.width, r.height];
}

function fit() {
  const [W, H] = stageSize(), [w, h] = current().size;
  const scale = 0.96 * Math.min(W / w, H / h);
  state.view = { scale, tx: (W - w * scale) / 2, ty: (H - h * scale) / 2 };
  redraw();
}

function zoom(factor, x, y) {
  const v = state.view;
  const scale = Math.min(Math.max(v.scale * factor, 0.2), 40);
  state.view = { scale, tx: x - (x - v.tx) * (scale / v.scale), ty: y - (y - v.ty) * (scale / v.scale) };
  redraw();
}

const toScreen = ([u, v]) => [u * state.view.scale + state.view.tx, v * state.view.scale + state.view.ty];
function toImage(e) {
  const r = canvas.getBoundingClientRect();
  return [(e.clientX - r.left - state.view.tx) / state.view.scale, (e.clientY - r.top - state.view.ty) / state.view.scale];
}
const clampUv = ([u, v], [w, h]) => [Math.min(Math.max(u, 0), w), Math.min(Math.max(v, 0), h)];
const inside = ([u, v], [w, h]) => u >= 0 && v >= 0 && u <= w && v <= h;
const near = (e, uv) => {
  const r = canvas.getBoundingClientRect(), [x, y] = toScreen(uv);
  return Math.hypot(e.clientX - r.left - x, e.clientY - r.top - y) <= HIT;
};

/** For tests and scripts: where the image pixel (u, v) is on the page (client px). */
window.labeller = {
  toClient(u, v) {
    const r = canvas.getBoundingClientRect(), [x, y] = toScreen([u, v]);
    return { x: r.left + x, y: r.top + y };
  },
};

// ---------------------------------------------------------------------- drawing
function redraw() {
  render();
  renderPanel();
}

function render() {
  const dpr = devicePixelRatio || 1, [W, H] = stageSize();
  if (canvas.width !== Math.round(W * dpr) || canvas.height !== Math.round(H * dpr)) {
    canvas.width = Math.round(W * dpr);
    canvas.height = Math.round(H * dpr);
  }
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  const img = current();
  if (!state.picture || !img) return;
  const { scale, tx, ty } = state.view;
  ctx.setTransform(dpr * scale, 0, 0, dpr * scale, dpr * tx, dpr * ty);
  ctx.imageSmoothingEnabled = scale < 3;
  ctx.drawImage(state.picture, 0, 0);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  const marks = marksOf(img);
  if (isEyeToHand(img)) {
    const placed = POINTS.filter(p => marks.points[p.name]?.uv);
    const taken = placed.map(p => { // the markers, then each label drawn: a label keeps off them
      const [x, y] = toScreen(marks.points[p.name].uv);
      return { owner: p.name, x: x - 16, y: y - 16, w: 32, h: 32 };
    });
    for (const p of placed) drawPoint(p, marks.points[p.name].uv, p.name === state.active, taken);
  } else if (marks.roi?.top_left) drawRoi(marks.roi);
}

function drawPoint(p, uv, active, taken) {
  const [x, y] = toScreen(uv), r = active ? 8 : 6;
  ctx.lineWidth = 4;
  ctx.strokeStyle = "rgba(0,0,0,.75)";
  strokeMarker(x, y, r);
  ctx.lineWidth = 2;
  ctx.strokeStyle = p.colour;
  strokeMarker(x, y, r);
  ctx.font = `${active ? "bold " : ""}12px system-ui, sans-serif`;
  const box = { x: x + r + 3, y: y - r - 14, w: ctx.measureText(p.title).width + 8, h: 16 };
  const hits = t => t.owner !== p.name && box.x < t.x + t.w && t.x < box.x + box.w && box.y < t.y + t.h && t.y < box.y + box.h;
  while (taken.some(hits)) box.y += 17;
  taken.push(box);
  ctx.fillStyle = "rgba(0,0,0,.65)";
  ctx.fillRect(box.x, box.y, box.w, box.h);
  ctx.fillStyle = p.colour;
  ctx.fillText(p.title, box.x + 4, box.y + 12);
}

function strokeMarker(x, y, r) {
  ctx.beginPath();
  ctx.arc(x, y, r, 0, 2 * Math.PI);
  for (const [dx, dy] of [[1, 0], [-1, 0], [0, 1], [0, -1]]) {
    ctx.moveTo(x + dx * (r + 2), y + dy * (r + 2));
    ctx.lineTo(x + dx * (r + 8), y + dy * (r + 8));
  }
  ctx.stroke();
}

const corners = roi => [roi.top_left, [roi.bottom_right[0], roi.top_left[1]], roi.bottom_right, [roi.top_left[0], roi.bottom_right[1]]];

function drawRoi(roi) {
  const [x0, y0] = toScreen(roi.top_left), [x1, y1] = toScreen(roi.bottom_right);
  ctx.fillStyle = "rgba(61,255,125,.12)";
  ctx.fillRect(x0, y0, x1 - x0, y1 - y0);
  ctx.lineWidth = 2;
  ctx.strokeStyle = ROI_COLOUR;
  ctx.strokeRect(x0, y0, x1 - x0, y1 - y0);
  for (const c of corners(roi)) {
    const [x, y] = toScreen(c);
    ctx.fillStyle = "#fff";
    ctx.fillRect(x - 4, y - 4, 8, 8);
    ctx.strokeRect(x - 4, y - 4, 8, 8);
  }
}

const fmt = uv => `(${uv[0].toFixed(1)}, ${uv[1].toFixed(1)})`;

function renderPanel() {
  const img = current();
  if (!img) return;
  const correcting = img.target === "corrections";
  $("mode-banner").hidden = !correcting;
  $("strip").hidden = correcting;
  $("image-title").textContent = img.id;
  $("progress").textContent = correcting ? "correcting" : `${state.index + 1} of ${state.images.length}`;
  const done = state.toLabel.filter(finished).length;
  $("done").textContent = `${done} of ${state.toLabel.length} labelled`;
  $("strip").innerHTML = state.toLabel.map((t, i) => `<button data-index="${i}" title="${esc(t.id)}" class="${
    finished(t) ? "finished" : begun(t) ? "begun" : ""}${i === state.index && !correcting ? " current" : ""}">${i + 1}</button>`).join("");
  const marks = marksOf(img);
  if (isEyeToHand(img)) {
    $("hint").textContent = "Click each named point where you see it; mark a hidden one occluded.";
    $("marks").innerHTML = POINTS.map((p, i) => {
      const m = marks.points[p.name];
      const where = m?.uv ? fmt(m.uv) : m?.occluded ? "occluded" : "not placed";
      return `<li data-name="${p.name}" class="${p.name === state.active ? "active" : ""} ${m ? "" : "missing"}">
        <span class="swatch" style="background:${p.colour}"></span>
        <span><kbd>${i + 1}</kbd> ${p.title} <span class="where">${where}</span></span>
        <small title="${p.hint}">?</small></li>`;
    }).join("");
  } else {
    const roi = marks.roi;
    const where = roi?.top_left ? `${fmt(roi.top_left)} – ${fmt(roi.bottom_right)}` : roi?.occluded ? "occluded (not in view)" : "not drawn";
    $("hint").textContent = "Drag a box around the insertion structure: the 50 mm square centred on the hole. "
      + "Mark it occluded when the hole is not in view.";
    $("marks").innerHTML = `<li data-name="roi" class="active ${roi ? "" : "missing"}">
      <span class="swatch" style="background:${ROI_COLOUR};border-radius:2px"></span>
      <span><kbd>1</kbd> ROI box <span class="where">${where}</span></span><small></small></li>`;
  }
  const h = historyOf(img);
  $("undo").disabled = !h.undo.length;
  $("redo").disabled = !h.redo.length;
  $("prev").disabled = state.index === 0;
  $("next").disabled = state.index === state.images.length - 1;
  $("calibrate").hidden = correcting;
  canvas.dataset.scale = state.view.scale;
}

// ---------------------------------------------------------------------- stepping
async function show(index) {
  state.index = Math.min(Math.max(index, 0), state.images.length - 1);
  const img = current();
  delete canvas.dataset.ready;
  if (img.target === "labels") history.replaceState(null, "", `${location.search}#${state.index + 1}`);
  if (isEyeToHand(img)) state.active = missingPoint(img) ?? "board_origin";
  renderPanel();
  const picture = new Image();
  picture.src = imageUrl(img.id);
  try {
    await picture.decode();
  } catch {
    return void ($("message").textContent = `cannot load ${img.id}`);
  }
  if (current() !== img) return; // stepped on meanwhile
  state.picture = picture;
  fit();
  canvas.dataset.image = img.id;
  canvas.dataset.ready = "1";
}

function step(delta) {
  if (state.index + delta >= state.images.length && current().target === "labels") {
    const left = state.toLabel.filter(t => !finished(t)).length;
    $("message").textContent = left ? `${left} image(s) still to label` : "All images are labelled: calibrate.";
    return;
  }
  show(state.index + delta);
}

// ---------------------------------------------------------------------- mouse
canvas.addEventListener("contextmenu", e => e.preventDefault());
canvas.addEventListener("wheel", e => {
  e.preventDefault();
  const r = canvas.getBoundingClientRect();
  zoom(Math.exp(-e.deltaY * 0.0015), e.clientX - r.left, e.clientY - r.top);
}, { passive: false });

canvas.addEventListener("pointerdown", e => {
  const img = current();
  if (!img || !canvas.dataset.ready) return;
  canvas.setPointerCapture(e.pointerId);
  if (e.button === 1 || e.button === 2 || state.space) {
    state.drag = { kind: "pan", x: e.clientX, y: e.clientY, ...state.view };
    canvas.classList.add("panning");
    return;
  }
  if (e.button !== 0) return;
  const uv = toImage(e), before = JSON.stringify(marksOf(img)), marks = structuredClone(marksOf(img));
  const grab = isEyeToHand(img) ? grabPoint(e, img, uv, marks) : grabRoi(e, img, uv, marks);
  if (!grab) return;
  state.marks[img.key] = marks;
  state.drag = { ...grab, img, before, marks, start: uv };
  redraw();
});

function grabPoint(e, img, uv, marks) {
  const hit = POINTS.find(p => marks.points[p.name]?.uv && near(e, marks.points[p.name].uv))?.name;
  if (!hit && !inside(uv, img.size)) return null;
  const name = hit ?? state.active;
  if (!hit) marks.points[name] = { uv: clampUv(uv, img.size) };
  state.active = name;
  return { kind: "point", name, placed: !hit };
}

function grabRoi(e, img, uv, marks) {
  const roi = marks.roi;
  if (roi?.top_left) {
    const i = corners(roi).findIndex(c => near(e, c));
    if (i >= 0) return { kind: "corner", fixed: corners(roi)[(i + 2) % 4] };
    const [u0, v0] = roi.top_left, [u1, v1] = roi.bottom_right;
    if (uv[0] > u0 && uv[0] < u1 && uv[1] > v0 && uv[1] < v1) return { kind: "move", roi0: structuredClone(roi) };
  }
  return inside(uv, img.size) ? { kind: "corner", fixed: clampUv(uv, img.size) } : null;
}

const boxOf = ([a, b], [c, d]) => ({ top_left: [Math.min(a, c), Math.min(b, d)], bottom_right: [Math.max(a, c), Math.max(b, d)] });

canvas.addEventListener("pointermove", e => {
  const img = current(), d = state.drag;
  if (!img) return;
  const uv = toImage(e);
  $("cursor").textContent = inside(uv, img.size) ? `u ${uv[0].toFixed(1)}  v ${uv[1].toFixed(1)}  ×${state.view.scale.toFixed(2)}` : "";
  if (!d) return void canvas.classList.toggle("over-mark", overMark(e, img));
  if (d.kind === "pan") {
    state.view = { scale: d.scale, tx: d.tx + e.clientX - d.x, ty: d.ty + e.clientY - d.y };
  } else if (d.kind === "point") {
    d.marks.points[d.name] = { uv: clampUv(uv, img.size) };
  } else if (d.kind === "corner") {
    d.marks.roi = boxOf(d.fixed, clampUv(uv, img.size));
  } else {
    const [w, h] = img.size, { top_left: tl, bottom_right: br } = d.roi0;
    const du = Math.min(Math.max(uv[0] - d.start[0], -tl[0]), w - br[0]);
    const dv = Math.min(Math.max(uv[1] - d.start[1], -tl[1]), h - br[1]);
    d.marks.roi = { top_left: [tl[0] + du, tl[1] + dv], bottom_right: [br[0] + du, br[1] + dv] };
  }
  render();
});

function overMark(e, img) {
  const m = marksOf(img);
  if (isEyeToHand(img)) return POINTS.some(p => m.points[p.name]?.uv && near(e, m.points[p.name].uv));
  return !!m.roi?.top_left && corners(m.roi).some(c => near(e, c));
}

function endDrag() {
  const d = state.drag;
  state.drag = null;
  canvas.classList.remove("panning");
  if (!d || d.kind === "pan") return;
  const roi = d.marks.roi;
  if (roi?.top_left && Math.min(roi.bottom_right[0] - roi.top_left[0], roi.bottom_right[1] - roi.top_left[1]) < MIN_BOX) {
    d.marks.roi = JSON.parse(d.before).roi; // a click, not a box
    if (!d.marks.roi) delete d.marks.roi;
  }
  if (d.kind === "point" && d.placed) state.active = missingPoint(d.img, POINTS.findIndex(p => p.name === d.name)) ?? d.name;
  commit(d.img, d.before, d.marks);
}
canvas.addEventListener("pointerup", endDrag);
canvas.addEventListener("pointercancel", endDrag);

// ---------------------------------------------------------------------- keys and buttons
document.addEventListener("keydown", e => {
  if (e.target.closest("input, select, textarea") || !current()) return;
  const key = e.key.toLowerCase(), ctrl = e.ctrlKey || e.metaKey;
  const actions = {
    " ": () => (state.space = true),
    o: toggleOccluded,
    delete: deleteSelected,
    backspace: deleteSelected,
    n: () => step(1),
    arrowright: () => step(1),
    p: () => step(-1),
    arrowleft: () => step(-1),
    "+": () => zoom(1.25, ...stageSize().map(s => s / 2)),
    "=": () => zoom(1.25, ...stageSize().map(s => s / 2)),
    "-": () => zoom(0.8, ...stageSize().map(s => s / 2)),
    f: fit,
    0: fit,
  };
  let action = ctrl ? { z: () => travel(e.shiftKey ? "redo" : "undo", e.shiftKey ? "undo" : "redo"), y: () => travel("redo", "undo") }[key] : actions[key];
  if (!ctrl && "123".includes(key) && key && isEyeToHand(current())) action = () => { state.active = POINTS[+key - 1].name; redraw(); };
  if (!action) return;
  e.preventDefault();
  action();
});
document.addEventListener("keyup", e => e.key === " " && (state.space = false));

$("marks").onclick = e => {
  const li = e.target.closest("li");
  if (li && li.dataset.name !== "roi") (state.active = li.dataset.name), redraw();
};
$("strip").onclick = e => e.target.dataset.index && show(+e.target.dataset.index);
$("occlude").onclick = toggleOccluded;
$("delete").onclick = deleteSelected;
$("prev").onclick = () => step(-1);
$("next").onclick = () => step(1);
$("undo").onclick = () => travel("undo", "redo");
$("redo").onclick = () => travel("redo", "undo");
$("fit").onclick = fit;
$("calibrate").onclick = calibrate;
$("back-to-review").onclick = backToReview;
$("filter").onchange = renderGrid;
$("export").onclick = exportDatasets;
$("dataset").onchange = e => (location.search = `?dataset=${encodeURIComponent(e.target.value)}&k=${state.k}`);
new ResizeObserver(() => current() && fit()).observe($("stage"));
window.addEventListener("beforeunload", e => Object.values(state.saves).some(s => s.busy) && e.preventDefault());

// ---------------------------------------------------------------------- calibration and review
const STD_ROWS = [
  ["cTr_px", "cTr: board origin (px)"],
  ["features_px", "features (px)"],
  ["J_px", "J: ROI corners (px)"],
  ["rTc_mm", "rTc: board position (mm)"],
];

const figure = x => (x >= 0.01 || x === 0 ? x.toFixed(2) : x.toExponential(1));

async function calibrate() {
  $("message").textContent = "";
  await saved();
  try {
    const result = await api(`/api/datasets/${encodeURIComponent(state.dataset)}/calibrate`, { method: "POST" });
    showStd(result);
    await loadReview();
    $("calibration").scrollIntoView();
  } catch (err) {
    $("message").textContent = `calibration failed: ${err.message}`;
  }
}

function showStd({ std, annotator }) {
  const cols = [["manual", `manual labels (${annotator})`], ["all", "all data (simulator's truth)"]].filter(([c]) => std[c]);
  $("std").innerHTML = `<tr><th>STD</th>${cols.map(([, t]) => `<th>${t}</th>`).join("")}</tr>`
    + STD_ROWS.map(([k, t]) => `<tr data-row="${k}"><td>${t}</td>${cols.map(([c]) => `<td>${figure(std[c][k])}</td>`).join("")}</tr>`).join("");
  $("fit-note").textContent = "Table I: the fit's standard deviation on the labels it was fitted on, "
    + "and against the simulator's truth on every image of the dataset.";
}

async function loadReview() {
  state.auto = await api(`/api/datasets/${encodeURIComponent(state.dataset)}/autolabels`);
  $("calibration").hidden = false;
  renderGrid();
}

const boxColour = (camera, cls) => (camera === "eye_to_hand" ? POINTS[cls].colour : ROI_COLOUR);
const CAMERAS = [["eye_to_hand", "Eye-to-hand (global detector): around the board"],
                 ["eye_in_hand", "Eye-in-hand (attention detector)"]];

/** The part of an image a thumbnail shows: an eye-to-hand image around its boxes (4:3). */
function thumbView(a) {
  const [w, h] = a.size;
  if (a.camera === "eye_in_hand" || !a.boxes.length) return [0, 0, w, h];
  const u = a.boxes.flatMap(b => [b[1], b[3]]), v = a.boxes.flatMap(b => [b[2], b[4]]);
  const [cu, cv] = [(Math.min(...u) + Math.max(...u)) / 2, (Math.min(...v) + Math.max(...v)) / 2];
  const vw = Math.min(w, Math.max(Math.max(...u) - Math.min(...u) + 80, (4 / 3) * (Math.max(...v) - Math.min(...v) + 80), 160));
  const vh = (3 / 4) * vw;
  return [Math.min(Math.max(cu - vw / 2, 0), w - vw), Math.min(Math.max(cv - vh / 2, 0), h - vh), vw, vh];
}

function thumbnail(a) {
  const [w, h] = a.size;
  const rects = a.boxes.map(([c, u0, v0, u1, v1]) => `<rect x="${u0}" y="${v0}" width="${u1 - u0}" height="${v1 - v0}"
    fill="none" stroke="${boxColour(a.camera, c)}" stroke-width="2" vector-effect="non-scaling-stroke"/>`).join("");
  return `<figure class="auto${a.rejected ? " rejected" : ""}" data-id="${esc(a.id)}">
    <svg class="thumb" viewBox="${thumbView(a).join(" ")}"><image href="${imageUrl(a.id)}" width="${w}" height="${h}"/>${rects}</svg>
    <figcaption><span class="id">${esc(a.id)}</span>
      ${a.rejected ? '<span class="badge rejected">rejected</span>' : ""}${a.corrected ? '<span class="badge corrected">corrected</span>' : ""}
      <button data-action="${a.rejected ? "restore" : "reject"}">${a.rejected ? "Restore" : "Reject"}</button>
      <button data-action="correct">Correct</button>
      ${a.corrected ? '<button data-action="uncorrect">Use auto-label</button>' : ""}</figcaption></figure>`;
}

function renderGrid() {
  const f = $("filter").value;
  const keep = a => !f || a.camera === f || (f === "rejected" && a.rejected) || (f === "corrected" && a.corrected);
  let more = false;
  $("grid").innerHTML = CAMERAS.map(([camera, title]) => {
    const all = state.auto.images.filter(a => a.camera === camera && keep(a));
    more ||= all.length > state.shown;
    return all.length ? `<h3>${title} · ${all.length}</h3><div class="grid">${all.slice(0, state.shown).map(thumbnail).join("")}</div>` : "";
  }).join("") || "<p>nothing to show</p>";
  $("show-all").hidden = !more;
}
$("show-all").onclick = () => ((state.shown = Infinity), renderGrid());

$("grid").onclick = async e => {
  const action = e.target.dataset.action, id = e.target.closest("figure")?.dataset.id;
  if (!action) return;
  const a = state.auto.images.find(x => x.id === id), base = `/api/datasets/${encodeURIComponent(state.dataset)}`;
  if (action === "correct") return startCorrection(a);
  const [method, what] = { reject: ["PUT", "rejected"], restore: ["DELETE", "rejected"], uncorrect: ["DELETE", "corrections"] }[action];
  try {
    await api(`${base}/${what}/${id}`, { method });
    await loadReview();
  } catch (err) {
    $("export-state").textContent = err.message;
  }
};

/** The auto-label's boxes as marks: the box centres are the points; the ROI is the box. */
function marksFromBoxes(a) {
  if (a.camera === "eye_in_hand") {
    const b = a.boxes[0];
    return { roi: b ? { top_left: [b[1], b[2]], bottom_right: [b[3], b[4]] } : { occluded: true } };
  }
  const points = Object.fromEntries(POINTS.map(p => [p.name, { occluded: true }]));
  for (const [c, u0, v0, u1, v1] of a.boxes) points[POINTS[c].name] = { uv: [(u0 + u1) / 2, (v0 + v1) / 2] };
  return { points };
}

function startCorrection(a) {
  const img = entry("corrections", a);
  state.marks[img.key] = a.corrected ? fromLabel(a.corrected) : marksFromBoxes(a);
  state.images = [img];
  state.labelIndex = state.index;
  window.scrollTo(0, 0);
  show(0);
}

async function backToReview() {
  await saved();
  state.images = state.toLabel;
  show(state.labelIndex ?? 0);
  await loadReview();
  $("calibration").scrollIntoView();
}

async function exportDatasets() {
  const out = $("export-state");
  try {
    let job = await api("/api/jobs", { method: "POST", body: { kind: "autolabel", dataset: state.dataset } });
    out.textContent = "exporting …";
    while (job.state === "running") {
      await new Promise(r => setTimeout(r, 500));
      job = await api(`/api/jobs/${job.id}`);
    }
    const r = job.result;
    out.textContent = job.state === "succeeded"
      ? `exported: ${r.images.train} train, ${r.images.val} val samples (${r.review.rejected} rejected, ${r.review.corrected} corrected)`
      : `export ${job.state}: ${job.error ?? ""}`;
    out.dataset.state = job.state;
  } catch (err) {
    out.textContent = err.message;
  }
}

// ---------------------------------------------------------------------- start
async function start() {
  const { datasets } = await api("/api/datasets");
  state.dataset ??= datasets[0]?.name;
  $("dataset").innerHTML = datasets.map(d => `<option ${d.name === state.dataset ? "selected" : ""}>${esc(d.name)}</option>`).join("");
  const dataset = datasets.find(d => d.name === state.dataset);
  if (!dataset) return void ($("message").textContent = state.dataset ? `no dataset ${state.dataset}` : "no datasets in the workspace yet: collect one first");
  const base = `/api/datasets/${encodeURIComponent(state.dataset)}`;
  const [{ images }, labels] = await Promise.all([api(`${base}/to-label?k=${state.k}`), api(`${base}/labels`)]);
  for (const [id, label] of Object.entries({ ...labels.drafts, ...labels.images })) state.marks[`labels:${id}`] = fromLabel(label);
  state.toLabel = state.images = images.map(i => entry("labels", i));
  const asked = parseInt(location.hash.slice(1), 10) - 1;
  const first = state.images.findIndex(i => !finished(i));
  await show(asked >= 0 ? asked : Math.max(first, 0));
  if (dataset.calibrated) {
    showStd(await api(`${base}/calibration`));
    await loadReview();
  }
}

start().catch(err => ($("message").textContent = err.message));
