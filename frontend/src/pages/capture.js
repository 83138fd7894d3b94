// Capture: settings checked against the machine as you type, a progress bar
// that survives a reload, and the result beside the form.

import { api, flagTable, state } from "../api.js";
import { resultCards } from "../cards.js";
import { esc, fmt, getUnit, spinText } from "../format.js";
import { followJob, progressShower, unfinishedCapture } from "../jobs.js";
import { $, main, messages } from "../page.js";

function limitMessage(top, bottom, angle) {
  const L = state.limits;
  const bad = [];
  for (const [name, v] of [["top", top], ["bottom", bottom]]) {
    if (!(v >= L.level_min && v <= L.level_max)) bad.push([name, `${name} must be ${L.level_min}–${L.level_max}`]);
  }
  if (!(Math.abs(angle) <= L.angle_max_deg)) bad.push(["angle", `angle must be within ±${L.angle_max_deg}°`]);
  if (!bad.length) {
    const ok = Object.values(L.limits).some((l) => top <= l.top_max && bottom <= l.bottom_max);
    if (!ok) {
      const txt = Object.entries(L.limits).map(([k, l]) => `${k}: top ≤ ${l.top_max}, bottom ≤ ${l.bottom_max}`).join("; ");
      bad.push(["bottom", `the machine does not allow top ${top} with bottom ${bottom} (${txt})`]);
    }
  }
  return bad;
}

export const sessionName = (s) => s.name || `${s.date} · ${s.coach}`;
const sessionOption = (s) => `<option value="${s.id}">${esc(sessionName(s))} (#${s.id}, ${s.serves} serve${s.serves === 1 ? "" : "s"})</option>`;

export async function pageCapture() {
  if (!state.limits) state.limits = await api("/api/machine/limits");
  const [players, sessions, machines, rigs, table] = await Promise.all([api("/api/players"), api("/api/sessions"), api("/api/machines"), api("/api/rigs"), flagTable()]);
  main.innerHTML = `<h1>Capture a serve</h1>
  <div class="capture-layout">
  <div class="capture-form">
  <div class="panel"><div class="row">
    <label>Session <select id="session">${sessions.map(sessionOption).join("")}</select></label>
    <button class="secondary" id="new-session" aria-expanded="false">New session…</button>
    <label>Player <select id="player"><option value="">—</option>${players.map((p) => `<option value="${p.id}">${esc(p.name)}</option>`).join("")}</select></label>
    <label>New player <input id="new-player-name" placeholder="name" maxlength="100"></label><button class="secondary" id="add-player">Add</button>
  </div>
  <form id="session-form" class="row" hidden>
    <label>Name <input id="session-name" placeholder="e.g. Tuesday squad" maxlength="100"></label>
    <label>Machine <select id="session-machine">${machines.map((m) => `<option value="${m.id}">${esc(m.name)}</option>`).join("")}</select></label>
    <label>Rig <select id="session-rig"><option value="">the capture's own rig.json</option>${rigs.map((r) => `<option value="${r.id}">${esc(r.name)} v${r.version}</option>`).join("")}</select></label>
    <button type="submit">Create session</button></form>
  <div class="msg" id="setup-msg" role="status"></div></div>
  <div class="panel"><h2>Machine settings</h2><div class="row">
    <label>Top wheel <input id="top" type="number" step="0.1" min="0" max="9.9" value="8"></label>
    <label>Bottom wheel <input id="bottom" type="number" step="0.1" min="0" max="9.9" value="2"></label>
    <label>Head angle (°) <input id="angle" type="number" step="1" min="-45" max="45" value="0"></label>
    <label>Label <input id="label" placeholder="e.g. drill 3" maxlength="200"></label>
  </div><div class="err" id="limit-err" role="alert"></div>
  <details><summary>Start from a target spin</summary><div class="row">
    <label>Spin type <select id="want-type"><option>topspin</option><option>backspin</option><option>no-spin</option></select></label>
    <label>Spin (rps) <input id="want-rps" type="number" min="0" max="300" value="60"></label>
    <button class="secondary" id="suggest">Suggest settings</button></div>
    <div class="suggest" id="suggestions"></div></details></div>
  </div>
  <div class="capture-run">
  <div class="panel"><button class="big" id="capture">Capture</button>
    <div class="stage" id="stage" aria-live="polite">&nbsp;</div>
    <div class="progress" role="progressbar" aria-label="progress of the serve"><div id="bar" style="width:0%"></div></div>
    <div class="err" id="capture-err" role="alert"></div></div>
  <div id="result"></div></div></div>`;
  const setup = messages($("setup-msg"));
  let busy = false;
  const check = () => {
    const top = parseFloat($("top").value), bottom = parseFloat($("bottom").value), angle = parseFloat($("angle").value || "0");
    const bad = limitMessage(top, bottom, angle);
    for (const id of ["top", "bottom", "angle"]) $(id).classList.toggle("invalid", bad.some(([f]) => f === id));
    $("limit-err").textContent = bad.map(([, m]) => m).join("; ");
    $("capture").disabled = busy || bad.length > 0 || !$("session").value;
    return bad.length === 0;
  };
  for (const id of ["top", "bottom", "angle"]) $(id).addEventListener("input", check);
  $("session").addEventListener("change", check);
  check();
  $("new-session").onclick = () => {
    const f = $("session-form"); f.hidden = !f.hidden;
    $("new-session").setAttribute("aria-expanded", String(!f.hidden));
    if (!f.hidden) $("session-name").focus();
  };
  $("session-form").onsubmit = async (e) => {
    e.preventDefault();
    try {
      const s = await api("/api/sessions", { method: "POST", body: { name: $("session-name").value, machine_id: Number($("session-machine").value) || null, rig_id: $("session-rig").value ? Number($("session-rig").value) : null } });
      sessions.unshift(s);  // the planner reads the session's machine from this list
      $("session").insertAdjacentHTML("afterbegin", sessionOption(s));
      $("session").value = s.id; $("session-form").hidden = true; $("session-name").value = "";
      setup.ok(`Session “${sessionName(s)}” created.`); check();
    } catch (err) { setup.fail(err); }
  };
  const addPlayer = async (allowDuplicate) => {
    try {
      const p = await api("/api/players", { method: "POST", body: { name: $("new-player-name").value, allow_duplicate: allowDuplicate } });
      $("player").insertAdjacentHTML("beforeend", `<option value="${p.id}">${esc(p.name)}</option>`);
      $("player").value = p.id; $("new-player-name").value = "";
      setup.ok(`${p.name} added.`);
    } catch (err) {
      if (err.status === 409) {
        setup.fail(err);
        $("setup-msg").insertAdjacentHTML("beforeend", ' <button class="secondary" id="add-anyway">Add a second player of this name</button>');
        $("add-anyway").onclick = () => addPlayer(true);
      } else setup.fail(err);
    }
  };
  $("add-player").onclick = () => addPlayer(false);
  $("suggest").onclick = async () => {
    $("suggestions").innerHTML = "";
    const session = sessions.find((s) => String(s.id) === $("session").value);
    try {
      const r = await api("/api/curves/plan", { method: "POST", body: { machine_id: session?.machine_id ?? machines[0]?.id ?? 1, spin_type: $("want-type").value, rps: parseFloat($("want-rps").value), angle_deg: parseFloat($("angle").value || "0") || null, k: 15 } });
      // Settings that differ: no two within half a level of each other.
      const picked = [];
      for (const p of r.plans) if (picked.length < 3 && picked.every((q) => Math.abs(q.top - p.top) + Math.abs(q.bottom - p.bottom) >= 1)) picked.push(p);
      $("suggestions").innerHTML = picked.length ? picked.map((p, k) => `<button class="secondary" data-k="${k}">top ${p.top} / bottom ${p.bottom} → ${spinText(p.rps, getUnit())} ± ${fmt(p.rps_std)}${p.extrapolated ? " (beyond the measured settings)" : ""}</button>`).join("") : '<span class="muted">the machine cannot do that</span>';
      for (const b of $("suggestions").querySelectorAll("button")) {
        b.onclick = () => { const p = picked[b.dataset.k]; $("top").value = p.top; $("bottom").value = p.bottom; check(); };
      }
    } catch (err) { $("suggestions").innerHTML = `<span class="err">${esc(err.message)}</span>`; }
  };
  const show = progressShower($("stage"), $("bar"));
  const follow = async (jobId, serveId) => {
    busy = true; check();
    try {
      const job = await followJob(jobId, show);
      const serve = await api(`/api/serves/${serveId}`);
      if (job.status === "failed") $("capture-err").textContent = `The serve could not be measured: ${job.error}`;
      $("result").innerHTML = `<h2>Serve #${serve.id} <a href="#/serve/${serve.id}">details and 3D view →</a></h2>${resultCards(serve, table)}`;
    } finally { busy = false; check(); }
  };
  $("capture").onclick = async () => {
    if (!check()) return;
    busy = true; check();
    $("capture-err").textContent = ""; $("result").innerHTML = ""; $("bar").style.width = "0%";
    try {
      const r = await api("/api/serves/capture", { method: "POST", body: {
        session_id: Number($("session").value), player_id: $("player").value ? Number($("player").value) : null,
        top: parseFloat($("top").value), bottom: parseFloat($("bottom").value), angle_deg: parseFloat($("angle").value || "0"), label: $("label").value } });
      setup.clear();
      if (r.warnings?.length) $("capture-err").textContent = r.warnings.join(" ");
      await follow(r.job.id, r.serve.id);
    } catch (err) {
      busy = false; check();
      $("capture-err").textContent = err.message;
      if (err.field && $(err.field)) $(err.field).classList.add("invalid");
    }
  };
  // A capture still running (a reload, another page, another tab): show its
  // settings and follow it to its result.
  const job = await unfinishedCapture();
  if (job) {
    const s = await api(`/api/serves/${job.serve_id}`);
    $("top").value = s.top; $("bottom").value = s.bottom; $("angle").value = s.angle_deg ?? 0; $("label").value = s.label ?? "";
    if (s.player_id) $("player").value = s.player_id;
    $("session").value = s.session_id;
    $("capture-err").textContent = "";
    show(job);
    follow(job.id, job.serve_id);  // not awaited: the page is drawn, the job goes on
  }
}
