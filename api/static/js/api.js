// The service's API under /api/v1: fetch with the API key, errors as readable ApiErrors, and
// the header's API key field (the key lives in localStorage).

import { $ } from "./dom.js";

export const API = "/api/v1";
const KEY_STORAGE = "eif.apiKey";

// status 0 is the service unreachable; body is the parsed JSON (or text) of the response.
class ApiError extends Error {
  constructor(status, body) {
    super(describeError(status, body));
    this.status = status;
    this.body = body;
  }
}

function describeError(status, body) {
  const detail = body && typeof body === "object" ? body.detail : body;
  const text = typeof detail === "string" ? detail
    : Array.isArray(detail) ? detail.map((d) => d.msg || JSON.stringify(d)).join("; ")
      : detail ? JSON.stringify(detail) : "";
  if (status === 401) return `API key required (401): enter the service's key at the top right. ${text}`;
  if (status === 403) return `API key rejected (403): check the key at the top right. ${text}`;
  if (status === 409) {
    const st = body && body.state ? ` (job is ${body.state})` : "";
    return `Refused (409)${st}: ${text}`;
  }
  if (status === 413) return `Too large (413): ${text || "the plan exceeds the size limit"}`;
  return `Error ${status}: ${text || "request failed"}`;
}

function apiKey() {
  return localStorage.getItem(KEY_STORAGE) || "";
}

// A request to API + path: the parsed JSON (or text) on success, an ApiError otherwise. Every
// request carries X-API-Key when a key is saved (reads need one where the service has
// protect_reads on).
export async function api(path, { method = "GET", body, headers = {} } = {}) {
  const h = { Accept: "application/json", ...headers };
  if (apiKey()) h["X-API-Key"] = apiKey();
  let res;
  try {
    res = await fetch(API + path, { method, body, headers: h, cache: "no-store" });
  } catch (err) {
    throw new ApiError(0, `the service is unreachable (${err.message})`);
  }
  const type = res.headers.get("content-type") || "";
  let data = type.includes("json") ? await res.json().catch(() => null) : await res.text();
  if (typeof data === "string" && /^\s*</.test(data)) data = res.statusText; // an HTML error page
  if (!res.ok) throw new ApiError(res.status, data);
  return data;
}

export function postJson(path, obj) {
  return api(path, {
    method: "POST", body: JSON.stringify(obj ?? {}), headers: { "Content-Type": "application/json" },
  });
}

// The key also as the service's HttpOnly read cookie (PUT /session): what the page reads
// without a header of its own (the camera's <img>, EventSource) carries it; an empty key
// forgets the cookie. Best effort: a service without keys answers 204 all the same.
function syncSession() {
  const key = apiKey();
  const init = key ? { method: "PUT", headers: { "X-API-Key": key } } : { method: "DELETE" };
  return fetch(`${API}/session`, { ...init, cache: "no-store" }).catch(() => undefined);
}

// The header's key field: saved on change (an empty field forgets the key).
export function initKey() {
  const input = $("#api-key");
  input.value = apiKey();
  const show = () => { $("#key-state").textContent = apiKey() ? "saved" : ""; };
  show();
  if (apiKey()) syncSession();
  input.addEventListener("change", () => {
    const v = input.value.trim();
    if (v) localStorage.setItem(KEY_STORAGE, v);
    else localStorage.removeItem(KEY_STORAGE);
    show();
    syncSession();
  });
  $("#key-form").addEventListener("submit", (e) => { e.preventDefault(); input.blur(); });
}
