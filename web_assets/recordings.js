// The dashboard's recordings: the workspace's MCAP files, and the replay of one in the
// replay 3D view (its state polled four times a second while it is shown).
import { api, esc, viewUrl } from "./common.js";

document.getElementById("viser").href = viewUrl("/viser/live/");

let listed = "";
async function refreshRecordings() {
  const { recordings } = await api("/api/recordings");
  const html = recordings.map(r => `<tr data-path="${esc(r.path)}">
    <td class="path">${esc(r.path)}</td><td>${esc(r.kind)}</td><td>${esc(r.task)}</td>
    <td>${esc(r.method)}</td><td>${r.duration.toFixed(1)} s</td><td>${esc(r.outcome)}</td>
    <td class="state" title="${esc(r.error ?? `${r.messages} messages`)}">${r.state}</td>
    <td>${r.state === "unreadable" ? "" : "<button class=replay>Replay</button>"}</td></tr>`).join("")
    || "<tr><td colspan=8>no recordings in the workspace yet</td></tr>";
  if (html !== listed) document.getElementById("recordings").innerHTML = listed = html;
}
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
document.getElementById("recordings").onclick = e => {
  if (e.target.classList.contains("replay")) openReplay(e.target.closest("tr").dataset.path);
};
document.getElementById("refresh-recordings").onclick = refreshRecordings;
refreshRecordings(); setInterval(refreshRecordings, 5000);
fetch("/api/replay").then(r => r.ok ? r.json().then(embedReplay) : null);  // one already open
setInterval(async () => {
  if (document.getElementById("replay").hidden) return;
  try { showReplay(await api("/api/replay")); } catch (err) { /* replaced or stopped */ }
}, 250);
