// The dashboard's datasets and runs: start any job with its options (the form is built from
// the API's own schema of each job kind, so it offers what the server accepts), follow its
// progress, and open a run: its request, result, curve, plots, files, recordings and log.
import { api, esc } from "./common.js";
import { openReplay } from "./recordings.js";

const $ = id => document.getElementById(id);
const runs = { kinds: {}, open: null, jobs: [], tasks: [] };
const METRICS = ["reward", "loss", "success_rate", "mAP50_95"]; // the first a job's progress lines carry

// ---------------------------------------------------------------------- datasets
async function refreshDatasets() {
  const { datasets, errors } = await api("/api/datasets");
  const rows = datasets.map(d => `<tr><td class="path">${esc(d.name)}</td><td>${esc(d.task)}</td><td>${d.samples}</td>
    <td>${d.labelled}${d.annotator ? ` (${esc(d.annotator)})` : ""}</td><td>${d.calibrated ? "yes" : "no"}</td>
    <td>${d.rejected}</td><td><a href="label.html?dataset=${encodeURIComponent(d.name)}">Label</a></td></tr>`);
  const broken = Object.entries(errors).map(([n, e]) => `<tr><td class="path">${esc(n)}</td><td colspan=6>${esc(e)}</td></tr>`);
  $("datasets").innerHTML = [...rows, ...broken].join("") || "<tr><td colspan=7>no datasets in the workspace yet</td></tr>";
  $("dataset-names")?.remove();
  document.body.insertAdjacentHTML("beforeend", `<datalist id="dataset-names">${datasets.map(d => `<option>${esc(d.name)}</option>`).join("")}</datalist>`);
}

/** The tasks a run can name (built-in and taught under HOME/tasks), offered by every job
 *  form that takes a task by name; a select keeps its choice when the list is refreshed. */
async function refreshTasks() {
  runs.tasks = (await api("/api/tasks")).tasks.filter(t => !t.error);
  for (const select of document.querySelectorAll("select[data-tasks]")) {
    const html = taskOptions(select.value);
    if (select.dataset.html !== html) select.innerHTML = select.dataset.html = html;  // only when new
  }
}
const taskOptions = chosen => runs.tasks.map(t => `<option value="${esc(t.name)}" ${t.name === chosen ? "selected" : ""}>
  ${esc(t.builtin ? t.name : `${t.name} (part ${t.part})`)}</option>`).join("");

// ---------------------------------------------------------------------- the job form
async function loadKinds() {
  const spec = await api("/openapi.json");
  const { mapping } = spec.paths["/api/jobs"].post.requestBody.content["application/json"].schema.discriminator;
  for (const [kind, ref] of Object.entries(mapping)) runs.kinds[kind] = spec.components.schemas[ref.split("/").pop()];
  $("kind").innerHTML = Object.keys(runs.kinds).map(k => `<option>${k}</option>`).join("");
  $("kind").onchange = renderFields;
  renderFields();
}

/** A property's own schema, and whether it may be left empty (``X | None``). */
function unwrap(p) {
  const alternatives = p.anyOf ?? [p];
  const inner = alternatives.find(a => a.type !== "null");
  return [{ ...inner, default: p.default, description: p.description, title: p.title }, alternatives.length > 1];
}

function field(name, p, required) {
  const [s, optional] = unwrap(p);
  const label = esc(name.replaceAll("_", " "));
  const tip = esc(s.description ?? "");
  if (name === "task" && !s.enum) {  // a task by name: the built-in and the taught ones
    return `<label title="${tip}">${label}<select name="${name}" data-tasks>${taskOptions(s.default ?? "peg")}</select></label>`;
  }
  if (s.type === "boolean") return `<label class="flag" title="${tip}"><input type="checkbox" name="${name}" ${s.default ? "checked" : ""}> ${label}</label>`;
  if (s.enum) {
    const opts = (optional ? [""] : []).concat(s.enum).map(v => `<option ${v === s.default ? "selected" : ""} value="${esc(v)}">${v === "" ? "—" : esc(v)}</option>`);
    return `<label title="${tip}">${label}<select name="${name}">${opts.join("")}</select></label>`;
  }
  if (s.type === "integer" || s.type === "number") {
    const min = s.minimum ?? s.exclusiveMinimum, step = s.type === "integer" ? 1 : "any";
    return `<label title="${tip}">${label}<input type="number" name="${name}" step="${step}" value="${s.default ?? ""}"
      ${min !== undefined ? `min="${min}"` : ""} ${s.maximum !== undefined ? `max="${s.maximum}"` : ""} ${required ? "required" : ""}></label>`;
  }
  if (s.type === "array") {  // comma-separated items, each checked by the server
    const items = s.items?.type === "integer" ? "integer" : "string";
    return `<label title="${tip}">${label}<input name="${name}" data-items="${items}" value="${esc((s.default ?? []).join(","))}"
      placeholder="${optional ? "default" : "a,b"}" ${required ? "required" : ""}></label>`;
  }
  const list = name === "dataset" ? 'list="dataset-names"' : "";
  return `<label title="${tip}">${label}<input name="${name}" ${list} value="${esc(s.default ?? "")}"
    ${s.pattern ? `pattern="${esc(s.pattern)}"` : ""} placeholder="${optional ? "default" : ""}" ${required ? "required" : ""}></label>`;
}

function renderFields() {
  const schema = runs.kinds[$("kind").value];
  const names = Object.keys(schema.properties).filter(n => unwrap(schema.properties[n])[0].const === undefined);
  const required = new Set(schema.required);
  names.sort((a, b) => required.has(b) - required.has(a));
  $("fields").innerHTML = names.map(n => field(n, schema.properties[n], required.has(n))).join("");
  $("job-doc").textContent = (schema.description ?? "").replaceAll("``", "");
}

function formRequest(form) {
  const kind = form.kind.value, body = { kind };
  for (const el of $("fields").querySelectorAll("[name]")) {
    if (el.type === "checkbox") body[el.name] = el.checked;
    else if (el.value === "") continue; // left to the server's default
    else if (el.dataset.items) body[el.name] = el.value.split(",").map(v => (el.dataset.items === "integer" ? +v : v.trim()));
    else body[el.name] = el.type === "number" ? +el.value : el.value;
  }
  return body;
}

$("start").onsubmit = async e => {
  e.preventDefault();
  try {
    const job = await api("/api/jobs", { method: "POST", body: formRequest(e.target) });
    $("message").textContent = `started ${job.id}`;
  } catch (err) {
    $("message").textContent = err.message;
  }
  refreshJobs();
};

// ---------------------------------------------------------------------- the jobs table
/** The request's fields that differ from the kind's defaults. */
function what(job) {
  const props = runs.kinds[job.kind]?.properties ?? {};
  const same = (v, d) => JSON.stringify(v) === JSON.stringify(d);
  return Object.entries(job.request).filter(([k, v]) => k !== "kind" && !same(v, props[k]?.default) && v !== null)
    .map(([k, v]) => `${k}=${v}`).join(" ");
}

/** The last non-empty line of a message (a traceback's own error line). */
const lastLine = text => text.trim().split("\n").filter(Boolean).pop() ?? "";

const num = v => (Number.isInteger(v) ? String(v) : Math.abs(v) >= 0.01 || v === 0 ? v.toFixed(3) : v.toExponential(2));

function brief(job) {
  const r = job.result;
  if (!r) return job.error ? `<span class="error">${esc(lastLine(job.error))}</span>` : "";
  if (job.kind === "evaluate") return `success ${r.success_rate.toFixed(3)}, ${r.trials} trials`;
  if (job.kind === "calibrate") return `STD cTr ${num(r.std.manual.cTr_px)} px, J ${num(r.std.manual.J_px)} px`;
  const scalars = Object.entries(r).filter(([, v]) => typeof v === "number");
  return esc(scalars.slice(0, 3).map(([k, v]) => `${k} ${num(v)}`).join(" · "));
}

let listedJobs = "";
async function refreshJobs() {
  runs.jobs = (await api("/api/jobs")).jobs;
  const html = runs.jobs.map(j => `<tr data-id="${j.id}" class="${j.id === runs.open ? "open" : ""}">
    <td class="path">${j.id}</td><td>${j.kind}</td><td class="what">${esc(what(j))}</td>
    <td class="state state-${j.state}">${j.state}</td>
    <td><progress max="1" value="${j.progress}"></progress> ${Math.round(100 * j.progress)} %</td>
    <td>${brief(j)}</td>
    <td>${j.state === "running" ? "<button data-action=cancel>Cancel</button>" : ""}
      <button data-action=open>Open</button></td></tr>`).join("") || "<tr><td colspan=7>no jobs yet</td></tr>";
  if (html !== listedJobs) $("jobs").innerHTML = listedJobs = html;
  const open = runs.jobs.find(j => j.id === runs.open);
  if (open && (open.state === "running" || $("run").dataset.state !== open.state)) renderRun(open);
}

$("jobs").onclick = async e => {
  const id = e.target.closest("tr")?.dataset.id, action = e.target.dataset.action;
  if (action === "cancel") await api(`/api/jobs/${id}/cancel`, { method: "POST" });
  if (action === "open") {
    runs.open = id;
    await renderRun(runs.jobs.find(j => j.id === id));
    $("run").scrollIntoView();
  }
  refreshJobs();
};

// ---------------------------------------------------------------------- one run
function flatten(obj, prefix = "") {
  return Object.entries(obj ?? {}).flatMap(([k, v]) => (v && typeof v === "object" && !Array.isArray(v)
    ? flatten(v, `${prefix}${k}.`) : [[`${prefix}${k}`, v]]));
}

const cell = v => (typeof v === "number" ? num(v) : Array.isArray(v) ? esc(v.map(x => (typeof x === "number" ? num(x) : x)).join(" – ")) : esc(v));
const rows = pairs => pairs.map(([k, v]) => `<tr><td class="path">${esc(k)}</td><td>${cell(v)}</td></tr>`).join("");

/** The job's progress lines (JSON with a progress key) from its log. */
function progressLines(log) {
  return log.split("\n").flatMap(line => {
    try {
      const row = JSON.parse(line);
      return row && typeof row === "object" && "progress" in row ? [row] : [];
    } catch {
      return [];
    }
  });
}

function drawCurve(lines) {
  const metric = METRICS.find(m => lines.some(l => typeof l[m] === "number"));
  $("run-curve").hidden = !metric;
  if (!metric) return;
  const ys = lines.map(l => l[metric]).filter(y => typeof y === "number");
  const lo = Math.min(...ys), hi = Math.max(...ys), span = hi - lo || 1;
  const pts = ys.map((y, i) => `${(100 * i) / Math.max(ys.length - 1, 1)},${100 - (100 * (y - lo)) / span}`).join(" ");
  $("curve").setAttribute("viewBox", "-2 -5 104 110");
  $("curve").innerHTML = `<polyline points="${pts}" fill="none" stroke="#2a6df4" stroke-width="2" vector-effect="non-scaling-stroke"/>`;
  $("curve-title").textContent = `${metric} over ${ys.length} ${lines[0].episode !== undefined ? "episodes" : "steps"} (${num(lo)} … ${num(hi)})`;
}

/** An evaluation's trials as they finish (each progress line carries one): the running
 *  success rate and one row per trial, with its recording when the job records; a cancelled
 *  or failed run keeps the trials it finished. */
function renderTrials(job, lines) {
  const trials = lines.map(l => l.trial).filter(Boolean);
  $("run-trials-box").hidden = !trials.length;
  if (!trials.length) return;
  const ok = trials.filter(t => t.success).length;
  const of = job.state === "running" ? `so far (of ${job.request.trials})` : job.state === "succeeded" ? "" : `before it was ${job.state}`;
  $("run-trials-title").textContent = `Trials: ${ok} of ${trials.length} succeeded (${(ok / trials.length).toFixed(3)}) ${of}`;
  $("run-trials").innerHTML = trials.map(t => `<tr class="${t.success ? "ok" : "failed"}"><td>${t.index}</td>
    <td>${esc(t.outcome)}</td><td>${t.steps}</td><td>${t.peak_force.toFixed(1)} N</td><td>${esc(t.reason || "")}</td>
    <td>${t.recording ? `<button class=replay data-path="${esc(t.recording)}">Replay</button>` : ""}</td></tr>`).join("");
}

$("run-trials").onclick = e => {
  if (e.target.classList.contains("replay")) openReplay(e.target.dataset.path);
};

const fileUrl = (id, path) => `/api/jobs/${id}/files/${path.split("/").map(encodeURIComponent).join("/")}`;

async function renderRun(job) {
  $("run").hidden = false;
  $("run").dataset.state = job.state;
  $("run").dataset.id = job.id;
  $("run-title").textContent = `${job.kind} · ${job.id}`;
  $("run-progress").value = job.progress;
  $("run-state").textContent = `${job.state} · ${Math.round(100 * job.progress)} %`
    + (job.finished ? ` · ${(job.finished - job.started).toFixed(1)} s` : "");
  $("run-request").innerHTML = rows(Object.entries(job.request));
  const result = job.result && Object.fromEntries(Object.entries(job.result).filter(([k]) => k !== "config")); // the request, again
  $("run-result").innerHTML = result ? rows(flatten(result)) : `<tr><td>${job.error ? "failed: see below" : "not yet"}</td></tr>`;
  $("run-error").hidden = !job.error;
  $("run-error").textContent = job.error ? `${job.state}: ${job.error.slice(-600)}` : "";
  const [log, { files }] = await Promise.all([fetch(`/api/jobs/${job.id}/log`).then(r => r.text()), api(`/api/jobs/${job.id}/files`)]);
  const lines = progressLines(log);
  drawCurve(lines);
  renderTrials(job, lines);
  $("run-plots").innerHTML = files.filter(f => f.endsWith(".png")).map(f => `<figure><img class="plot" src="${fileUrl(job.id, f)}" alt="${esc(f)}"><figcaption class="path">${esc(f)}</figcaption></figure>`).join("");
  $("run-files").innerHTML = files.map(f => `<tr data-path="${esc(f)}"><td class="path"><a href="${fileUrl(job.id, f)}">${esc(f)}</a></td>
    <td>${f.endsWith(".mcap") ? "<button class=replay>Replay</button>" : ""}</td></tr>`).join("") || "<tr><td>none yet</td></tr>";
  $("run-log").textContent = log.split("\n").slice(-150).join("\n");
}

$("run-files").onclick = e => {
  if (e.target.classList.contains("replay")) openReplay(e.target.closest("tr").dataset.path);
};

refreshTasks().then(loadKinds).then(refreshJobs);
refreshDatasets();
setInterval(refreshJobs, 1000);
setInterval(() => { refreshDatasets(); refreshTasks(); }, 5000);
