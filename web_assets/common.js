// What the dashboard's pages share: the REST helper (with the token, when the server wants
// one: open a page once with ?token=… and it is kept for the tab), and HTML escaping.
const TOKEN = new URLSearchParams(location.search).get("token") ?? sessionStorage.getItem("cm4rasse-token");
if (TOKEN) sessionStorage.setItem("cm4rasse-token", TOKEN);

/** A FastAPI error's detail as one line: a string, or pydantic's list of field errors. */
function describeError(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) return detail.map(d => `${(d.loc ?? []).slice(1).join(".")}: ${d.msg}`).join("; ");
  return JSON.stringify(detail);
}

/** Call the API; JSON in and out, an Error with the server's message on a 4xx/5xx. */
async function api(path, { method = "GET", body } = {}) {
  const headers = {};
  if (body !== undefined) headers["Content-Type"] = "application/json";
  if (TOKEN && method !== "GET") headers["X-Cm4rasse-Token"] = TOKEN;
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  if (r.status === 204) return null;
  const data = await r.json().catch(() => ({ detail: `${r.status} ${r.statusText}` }));
  if (!r.ok) throw new Error(describeError(data.detail));
  return data;
}

/** A 3D view relayed by the dashboard (``/viser/…``), with the tab's token when it has one:
 *  the relay then sets the cookie that the view's websocket carries. */
function viewUrl(path, params = {}) {
  const query = new URLSearchParams(params);
  if (TOKEN) query.set("token", TOKEN);
  const q = query.toString();
  return q ? `${path}?${q}` : path;
}

const esc = s => String(s ?? "—").replace(/[&<>"']/g, c => `&#${c.charCodeAt(0)};`);
