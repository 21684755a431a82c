// The dashboard's recordings: the workspace's MCAP files (sortable by any column, filtered by
// words, deletable after a confirmation), and the replay of one in the replay 3D view (its
// state polled four times a second while it is shown).
import { api, esc, viewUrl } from "./common.js";

document.getElementById("viser").href = viewUrl("/viser/live/");

const $ = id => document.getElementById(id);
/** What the table shows: every recording listed, sorted by one column, filtered by words
 *  that each must appear in one of its fields. */
const table = { rows: [], sort: "modified", descending: true, words: [] };
const FIELDS = ["path", "kind", "task", "method", "outcome", "state"];
const recordingUrl = path => `/api/recordings/${path.split("/").map(encodeURIComponent).join("/")}`;

async function refreshRecordings() {
  table.rows = (await api("/api/recordings")).recordings;
  renderRecordings();
}

function shownRows() {
  const matches = r => table.words.every(w => FIELDS.some(f => String(r[f] ?? "").toLowerCase().includes(w)));
  const key = table.sort, sign = table.descending ? -1 : 1;
  const value = r => r[key] ?? "";
  return table.rows.filter(matches).sort((a, b) => (value(a) < value(b) ? -sign : value(a) > value(b) ? sign : 0));
}

let listed = "";
function renderRecordings() {
  const rows = shownRows();
  const html = rows.map(r => `<tr data-path="${esc(r.path)}">
    <td class="path">${esc(r.path)}</td><td>${esc(r.kind)}</td><td>${esc(r.task)}</td>
    <td>${esc(r.method)}</td><td>${r.duration.toFixed(1)} s</td><td>${esc(r.outcome)}</td>
    <td>${(r.size_bytes / 1e6).toFixed(1)} MB</td>
    <td class="state" title="${esc(r.error ?? `${r.messages} messages`)}">${r.state}</td>
    <td>${r.state === "unreadable" ? "" : "<button class=replay>Replay</button>"}
      <button class=delete>Delete</button></td></tr>`).join("")
    || `<tr><td colspan=9>${table.rows.length ? "no recording matches the filter" : "no recordings in the workspace yet"}</td></tr>`;
  if (html !== listed) $("recordings").innerHTML = listed = html;
  $("recordings-count").textContent = `${rows.length} of ${table.rows.length}`;
  for (const th of document.querySelectorAll("#recordings-head th[data-sort]")) {
    th.dataset.order = th.dataset.sort === table.sort ? (table.descending ? "descending" : "ascending") : "";
  }
}

async function deleteRecording(path) {
  if (!confirm(`Delete ${path}? The file is removed from the workspace.`)) return;
  try {
    await api(recordingUrl(path), { method: "DELETE" });
    $("recordings-message").textContent = `deleted ${path}`;
  } catch (err) { $("recordings-message").textContent = err.message; }
  refreshRecordings();
}

$("recordings-head").onclick = e => {
  const key = e.target.closest("th")?.dataset.sort;
  if (!key) return;
  table.descending = key === table.sort ? !table.descending : key === "modified" || key === "size_bytes";
  table.sort = key;
  renderRecordings();
};
$("recordings-filter").oninput = e => {
  table.words = e.target.value.toLowerCase().split(/\s+/).filter(Boolean);
  renderRecordings();
};

function showReplay(s) {
  const el = document.getElementById("replay-state");
  Object.assign(el.dataset, { t: s.t, duration: s.duration, playing: s.playing, speed: s.speed });
  el.textContent = `${s.path} · t ${s.t.toFixed(2)} / ${s.duration.toFixed(2)} s · ` +
    `${s.playing ? "playing" : "paused"} ×${s.speed} · node ${s.node}`;
}
function embedReplay(s) {
  document.getElementById("replay-view").src = viewUrl("/viser/replay/", { file: s.path });
  document.getElementById("replay").hidden = false;
  showReplay(s);
}
export async function openReplay(path) {
  const message = document.getElementById("recordings-message");
  message.textContent = `loading ${path} …`;
  try {
    embedReplay(await api("/api/replay", { method: "POST", body: { path } }));
    message.textContent = "";
    document.getElementById("replay").scrollIntoView();
  } catch (err) { message.textContent = err.message; }
}
$("recordings").onclick = e => {
  const path = e.target.closest("tr")?.dataset.path;
  if (e.target.classList.contains("replay")) openReplay(path);
  if (e.target.classList.contains("delete")) deleteRecording(path);
};
document.getElementById("refresh-recordings").onclick = refreshRecordings;
refreshRecordings(); setInterval(refreshRecordings, 5000);
fetch("/api/replay").then(r => r.ok ? r.json().then(embedReplay) : null);  // one already open
setInterval(async () => {
  if (document.getElementById("replay").hidden) return;
  try { showReplay(await api("/api/replay")); } catch (err) { /* replaced or stopped */ }
}, 250);
