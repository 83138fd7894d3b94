// The spinscope API from the browser: the login token, JSON in and out, and
// errors as sentences a person can act on.

import { detailWords } from "./format.js";

export const state = { token: sessionStorage.getItem("token"), me: null, limits: null, view: null, flags: null };

export class ApiError extends Error {
  constructor(status, message, field) { super(message); this.status = status; this.field = field; }
}

let unauthorised = () => {};
export const onUnauthorised = (fn) => { unauthorised = fn; };

export async function api(path, { method = "GET", body, raw, headers = {} } = {}) {
  const h = { ...headers };
  if (state.token) h.Authorization = `Bearer ${state.token}`;
  let payload = body;
  if (body !== undefined && !(body instanceof Blob) && !(body instanceof ArrayBuffer)) {
    h["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  let r;
  try { r = await fetch(path, { method, headers: h, body: payload }); } catch {
    throw new ApiError(0, "The spinscope server does not answer: check that it is running and the network is up.");
  }
  if (r.status === 401 && path !== "/api/auth/login") { unauthorised(); throw new ApiError(401, "Please log in again."); }
  if (!r.ok) {
    let msg = `The server answered ${r.status} ${r.statusText}.`, field;
    try {
      const j = await r.json();
      if (Array.isArray(j.detail)) {
        field = j.detail[0]?.loc?.at(-1);
        msg = detailWords(j.detail);
      } else if (j.detail) msg = j.detail;
    } catch { /* not JSON */ }
    throw new ApiError(r.status, msg, field);
  }
  if (raw) return r;
  return r.status === 204 ? null : r.json();
}

// What each confidence flag means and what to do (GET /api/flags), once.
export async function flagTable() {
  if (!state.flags) state.flags = (await api("/api/flags")).flags;
  return state.flags;
}

export async function download(path, name) {
  const r = await api(path, { raw: true });
  const url = URL.createObjectURL(await r.blob());
  const a = document.createElement("a");
  a.href = url; a.download = name; document.body.append(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 5000);
}
