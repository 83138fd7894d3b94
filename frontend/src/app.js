// spinscope dashboard: a single-page app over the spinscope API, as ES modules
// with no build step. Pages: #/capture, #/live, #/serve/ID, #/history, #/summary[/ID],
// #/calibration, #/rig, #/players, and the login form.

import { api, onUnauthorised, state } from "./api.js";
import { UNITS, esc, getUnit, setUnit } from "./format.js";
import { leavePage, main, setRedraw } from "./page.js";
import { pageCalibration } from "./pages/calibration.js";
import { pageCapture } from "./pages/capture.js";
import { pageHistory } from "./pages/history.js";
import { pageLive } from "./pages/live.js";
import { renderLogin } from "./pages/login.js";
import { pageNotFound } from "./pages/notfound.js";
import { pagePlayers } from "./pages/records.js";
import { pageRig } from "./pages/rig.js";
import { pageServe } from "./pages/serve.js";
import { pageSummary } from "./pages/summary.js";

// page -> [function, coach only, what its argument must look like]
const PAGES = {
  capture: [pageCapture, true, null], live: [pageLive, true, null], serve: [pageServe, false, /^\d+$/], history: [pageHistory, false, null],
  summary: [pageSummary, true, /^\d+$/], calibration: [pageCalibration, true, null], rig: [pageRig, true, null],
  players: [pagePlayers, true, null],
};

function logout() {
  if (state.token) fetch("/api/auth/logout", { method: "POST", headers: { Authorization: `Bearer ${state.token}` } });
  state.token = null; state.me = null; state.view = null;
  sessionStorage.removeItem("token");
  render();
}
onUnauthorised(logout);

function layout(active) {
  const nav = document.getElementById("nav");
  nav.hidden = false;
  for (const a of nav.querySelectorAll("a")) {
    a.hidden = a.dataset.role === "coach" && state.me.role !== "coach";
    const on = a.getAttribute("href") === `#/${active}`;
    a.classList.toggle("active", on);
    if (on) a.setAttribute("aria-current", "page"); else a.removeAttribute("aria-current");
  }
  const unit = getUnit();
  document.getElementById("who").innerHTML = `<label class="unit-toggle">Spin in <select id="unit" aria-label="spin unit">${UNITS.map((u) => `<option ${u === unit ? "selected" : ""}>${u}</option>`).join("")}</select></label>
    <span>${esc(state.me.username)} (${esc(state.me.role)})</span><button class="secondary" id="logout">Log out</button>`;
  document.getElementById("logout").onclick = logout;
  document.getElementById("unit").onchange = (e) => { setUnit(e.target.value); render(); };
}

// One drawing at a time: a page change while a page is still loading its data
// waits for it, then draws the page asked for last (a late answer never
// overwrites a newer page).
let drawing = null, again = false;
export function render() {
  if (drawing) { again = true; return drawing; }
  drawing = (async () => {
    try { do { again = false; await draw(); } while (again); } finally { drawing = null; }
  })();
  return drawing;
}

async function draw() {
  leavePage();
  if (!state.token) return renderLogin("", render);
  try {
    if (!state.me) state.me = await api("/api/me");
  } catch { return renderLogin("", render); }
  const home = state.me.role === "coach" ? "capture" : "history";
  const [page, arg] = (location.hash.replace(/^#\/?/, "") || home).split("/");
  const entry = PAGES[page];
  if (entry && entry[1] && state.me.role !== "coach") { location.hash = "#/history"; return; }
  layout(entry ? page : "");
  try {
    if (!entry || (arg !== undefined && (!entry[2] || !entry[2].test(arg)))) return pageNotFound(page, arg);
    await entry[0](arg);
  } catch (err) {
    if (err.status === 404) return pageNotFound(page, arg, err.message);
    main.innerHTML = `<div class="panel err" role="alert">${esc(err.message)}</div>`;
  }
  main.focus({ preventScroll: true });
}
setRedraw(render);
window.addEventListener("hashchange", render);
render();
