// The dashboard's recordings: the workspace's MCAP files (sortable by any column, filtered by
// words, deletable after a confirmation), and the replay of one in the replay 3D view (its
// state polled four times a second while it is shown).
import { api, esc, viewUrl } from "./common.js";

const $ = id => document.getElementById(id);
$("viser").href = viewUrl("/viser/live/");
/** What the table shows: every recording listed, sorted by one column, filtered by words
 *  that each must appear in one of its fields. */
const table = { rows: [], sort: "modified", descending: true, words: [] };
const FIELDS = ["path", "kind", "task", "method", "outcome", "state"];
const size = b => (b >= 1e6 ? `${(b / 1e6).toFixed(1)} MB` : `${Math.max(1, Math.round(b / 1e3))} kB`);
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
    <td>${size(r.size_bytes)}</td>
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

/** The page's address names the replay and its moment (``?replay=PATH&t=T``): a link to it
 *  opens the same recording at the same time. */
function linkReplay(s) {
  const url = new URL(location.href);
  url.searchParams.set("replay", s.path);
  url.searchParams.set("t", s.t.toFixed(2));
  if (url.href !== location.href) history.replaceState(history.state, "", url);
}
function showReplay(s) {
  const el = $("replay-state");
  Object.assign(el.dataset, { t: s.t, duration: s.duration, playing: s.playing, speed: s.speed });
  el.textContent = `${s.path} · t ${s.t.toFixed(2)} / ${s.duration.toFixed(2)} s · ` +
    `${s.playing ? "playing" : "paused"} ×${s.speed} · node ${s.node}`;
  if (!s.playing && !$("replay").hidden) linkReplay(s);
}
function embedReplay(s) {
  $("replay-view").src = viewUrl("/viser/replay/", { file: s.path });
  $("replay").hidden = false;
  showReplay(s);
}
/** Replay ``path`` from ``t`` s (default: its start) in the replay view. */
export async function openReplay(path, t = null) {
  const message = $("recordings-message");
  message.textContent = `loading ${path} …`;
  try {
    embedReplay(await api("/api/replay", { method: "POST", body: t === null ? { path } : { path, t } }));
    message.textContent = "";
    $("replay").scrollIntoView();
  } catch (err) { message.textContent = err.message; }
}
$("close-replay").onclick = async () => {
  $("replay").hidden = true;
  $("replay-view").src = "about:blank";  // its WebGL scene stops drawing on this page's cores
  const url = new URL(location.href);
  url.searchParams.delete("replay"); url.searchParams.delete("t");
  history.replaceState(history.state, "", url);  // the address no longer names it
  try { await api("/api/replay", { method: "DELETE" }); } catch (err) { $("recordings-message").textContent = err.message; }
};
$("recordings").onclick = e => {
  const path = e.target.closest("tr")?.dataset.path;
  if (e.target.classList.contains("replay")) openReplay(path);
  if (e.target.classList.contains("delete")) deleteRecording(path);
};
$("refresh-recordings").onclick = refreshRecordings;
refreshRecordings(); setInterval(refreshRecordings, 5000);
const linked = new URLSearchParams(location.search);
if (linked.has("replay")) openReplay(linked.get("replay"), Number(linked.get("t") ?? 0) || 0);
else fetch("/api/replay").then(r => r.ok ? r.json().then(embedReplay) : null);  // one already open
setInterval(async () => {
  if ($("replay").hidden) return;
  try { showReplay(await api("/api/replay")); } catch (err) { /* replaced or stopped */ }
}, 250);
