// What the dashboard's pages share (an ES module each page imports): the REST helper and HTML
// escaping. A page opened once with
// ?token=… has had the server set its session cookie (HttpOnly: no script reads it), which every
// later request of the tab carries; the token then leaves the address bar and the history.
if (new URLSearchParams(location.search).has("token")) {
  const url = new URL(location.href);
  url.searchParams.delete("token");
  history.replaceState(history.state, "", url);
}

/** A FastAPI error's detail as one line: a string, or pydantic's list of field errors. */
export function describeError(detail) {
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) return detail.map(d => `${(d.loc ?? []).slice(1).join(".")}: ${d.msg}`).join("; ");
  return JSON.stringify(detail);
}

/** Call the API; JSON in and out, an Error with the server's message on a 4xx/5xx. */
export async function api(path, { method = "GET", body } = {}) {
  // A request that changes state is JSON, with a body or without (the server refuses others).
  const headers = method === "GET" ? {} : { "Content-Type": "application/json" };
  const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  if (r.status === 204) return null;
  const data = await r.json().catch(() => ({ detail: `${r.status} ${r.statusText}` }));
  if (!r.ok) throw new Error(describeError(data.detail));
  return data;
}

/** A 3D view relayed by the dashboard (``/viser/…``): the session cookie lets it and its
 *  websocket in, so the URL carries no token. */
export function viewUrl(path, params = {}) {
  const q = new URLSearchParams(params).toString();
  return q ? `${path}?${q}` : path;
}

export const esc = s => String(s ?? "—").replace(/[&<>"']/g, c => `&#${c.charCodeAt(0)};`);
