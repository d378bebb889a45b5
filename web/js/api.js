// Small fetch helpers for the HTTP API: JSON in and out, and errors that carry the
// server's reason (FastAPI's `detail`) so the console can show it.

export class ApiError extends Error {
  constructor(status, reason) {
    super(reason);
    this.status = status;
  }
}

async function reasonOf(res) {
  try {
    const j = await res.json();
    if (typeof j.detail === "string") return j.detail;
    if (Array.isArray(j.detail)) return j.detail.map((d) => `${(d.loc ?? []).join(".")}: ${d.msg}`).join("; ");
  } catch { /* not JSON */ }
  return `${res.status} ${res.statusText}`;
}

export async function api(method, path, body = undefined) {
  const init = { method, credentials: "same-origin", headers: {} };
  if (body instanceof FormData) {
    init.body = body;
  } else if (body !== undefined) {
    init.headers["content-type"] = "application/json";
    init.body = JSON.stringify(body);
  }
  const res = await fetch(path, init);
  if (res.status === 401) {
    location.href = "/login";
    throw new ApiError(401, "not logged in");
  }
  if (!res.ok) throw new ApiError(res.status, await reasonOf(res));
  const type = res.headers.get("content-type") ?? "";
  return type.includes("json") ? res.json() : res.text();
}
