// REST client of the console (docs/API.md). Keeps the operator token in localStorage; every request
// that changes state carries it as a bearer token, except the emergency halt which never needs it.

const TOKEN_KEY = "stewart-console.token";

export class ApiError extends Error {
  /** status: HTTP status (0 when the server could not be reached); detail: the server's detail. */
  constructor(status, message, detail) {
    super(message);
    this.status = status;
    this.detail = detail;
  }
}

export function getToken() {
  try { return localStorage.getItem(TOKEN_KEY) || ""; } catch { return ""; }
}

export function setToken(token) {
  try {
    if (token) localStorage.setItem(TOKEN_KEY, token);
    else localStorage.removeItem(TOKEN_KEY);
  } catch { /* storage disabled: the token lives for this page only */ }
}

/** The server's error detail as the text to show the operator: its message verbatim. */
export function describeDetail(detail) {
  if (detail == null) return "";
  if (typeof detail === "string") return detail;
  if (Array.isArray(detail)) return detail.map(describeDetail).join("\n");
  if (typeof detail === "object") {
    // The console's typed errors: {message, index, field, ...}; FastAPI's validation items: {loc, msg}.
    if (typeof detail.message === "string") {
      const missing = [];
      if (detail.index != null && !detail.message.includes(String(detail.index))) missing.push(`index ${detail.index}`);
      if (detail.field != null && !detail.message.includes(String(detail.field))) missing.push(`field ${detail.field}`);
      return missing.length ? `${detail.message} (${missing.join(", ")})` : detail.message;
    }
    if (typeof detail.msg === "string") {
      const loc = Array.isArray(detail.loc) ? detail.loc.join(".") : "";
      return loc ? `${loc}: ${detail.msg}` : detail.msg;
    }
    if (detail.detail !== undefined) return describeDetail(detail.detail);
    return JSON.stringify(detail);
  }
  return String(detail);
}

/**
 * One request. body: an object (sent as JSON) or {text, type} (sent as is).
 * auth: add the token. Returns the parsed JSON (or text); throws ApiError on a non-2xx answer.
 */
export async function request(method, path, { body, auth = false, timeoutMs = 15000 } = {}) {
  const headers = {};
  let payload;
  if (body !== undefined) {
    if (body && typeof body.text === "string" && typeof body.type === "string") {
      headers["Content-Type"] = body.type;
      payload = body.text;
    } else {
      headers["Content-Type"] = "application/json";
      payload = JSON.stringify(body);
    }
  }
  if (auth) {
    const token = getToken();
    if (token) headers["Authorization"] = `Bearer ${token}`;
  }
  const ctl = new AbortController();
  const timer = setTimeout(() => ctl.abort(), timeoutMs);
  let resp;
  try {
    resp = await fetch(path, { method, headers, body: payload, signal: ctl.signal, cache: "no-store" });
  } catch (exc) {
    throw new ApiError(0, `server unreachable (${method} ${path}): ${exc.message || exc}`, null);
  } finally {
    clearTimeout(timer);
  }
  const text = await resp.text();
  let data = text;
  try { data = text ? JSON.parse(text) : null; } catch { /* not JSON: keep the text */ }
  if (!resp.ok) {
    const detail = data && typeof data === "object" && "detail" in data ? data.detail : data;
    const msg = describeDetail(detail) || `${resp.status} ${resp.statusText}`;
    throw new ApiError(resp.status, msg, detail);
  }
  return data;
}


/**
 * `fn` (async, no arguments: a refresh from the server) made so that it never runs twice at once.
 * A call while one is in flight returns at once and has it run once more when that one ends: the
 * answer in flight may predate what the call was made for (a run that ended meanwhile).
 */
export function coalesced(fn) {
  let inFlight = false;
  let again = false;
  const run = async () => {
    if (inFlight) { again = true; return; }
    inFlight = true;
    again = false;
    try {
      await fn();
    } finally {
      inFlight = false;
      if (again) run();
    }
  };
  Object.defineProperty(run, "name", { value: fn.name });   // stack traces and timers keep its name
  return run;
}
