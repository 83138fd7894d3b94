// spinscope dashboard: a small single-page app over the spinscope API (no build step).
// Pages: #/capture, #/serve/ID, #/history, #/calibration, #/rig, and the login form.

const main = document.getElementById("main");
const state = { token: sessionStorage.getItem("token"), me: null, limits: null, view: null };

// ---------------------------------------------------------------------------
// API

class ApiError extends Error {
  constructor(status, message, field) { super(message); this.status = status; this.field = field; }
}

async function api(path, { method = "GET", body, raw, headers = {} } = {}) {
  const h = { ...headers };
  if (state.token) h.Authorization = `Bearer ${state.token}`;
  let payload = body;
  if (body !== undefined && !(body instanceof Blob) && !(body instanceof ArrayBuffer)) {
    h["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  const r = await fetch(path, { method, headers: h, body: payload });
  if (r.status === 401 && path !== "/api/auth/login") { logout(); throw new ApiError(401, "Please log in again."); }
  if (!r.ok) {
    let msg = `${r.status} ${r.statusText}`, field;
    try {
      const j = await r.json();
      if (Array.isArray(j.detail)) {
        field = j.detail[0]?.loc?.at(-1);
        msg = j.detail.map((d) => `${d.loc?.at(-1) ?? ""}: ${d.msg}`).join("; ");
      } else if (j.detail) msg = j.detail;
    } catch { /* not JSON */ }
    throw new ApiError(r.status, msg, field);
  }
  if (raw) return r;
  return r.status === 204 ? null : r.json();
}

const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" }[c]));
const fmt = (v, d = 1) => (v === null || v === undefined || Number.isNaN(v) ? "–" : Number(v).toFixed(d));
// The right camera's trigger delay: as estimated (± how far it may be off),
// and whether the analysis compensated it.
function skewText(res) {
  const e = res.trigger_skew_estimate;
  if (!e) return `${fmt(res.trigger_skew_ms, 3)} ms`;
  const pm = e.uncertainty_ms === null ? "" : ` ± ${fmt(e.uncertainty_ms, 3)}`;
  return `${fmt(e.ms, 3)}${pm} ms, ${e.compensated ? "compensated" : "too small to compensate"}`;
}
const when = (t) => new Date(t * 1000).toLocaleString();

// ---------------------------------------------------------------------------
// Plain words for the pipeline's confidence flags

const FLAG_WORDS = {
  few_markers: "Few marker sightings: the spin could not be measured reliably.",
  ill_conditioned_plane: "The markers were seen on one side of the ball only: the axis is uncertain.",
  no_rotation: "No rotation was found between frames.",
  rate_not_found: "No constant spin rate fits the marker positions.",
  magnus_ambiguous: "The images pick this spin, but the flight would need a lift no ball has: the direction or rate may be wrong.",
  alias_ambiguous: "Two spins look alike at this frame rate (e.g. 151 and 38 rps) and nothing in the footage tells them apart; the other one is kept in the result. A shorter exposure or a ball whose two markers differ more would decide it.",
  high_marker_residual: "The markers scatter widely around the fitted rotation.",
  low_marker_support: "Few markers agree with the fitted rotation.",
  markers_near_axis: "The markers sit close to the spin axis: they only turn on the spot, so the images cannot show the rate.",
  rate_uncertain: "A slow spin seen for under a turn or two: the rate is shown with its ± and may be a few % off. A longer view of the flight or more spin would pin it.",
  marker_smear: "The markers smear during the exposure at this spin: record with a shorter exposure.",
  smear_ambiguous: "Another spin explains the smeared markers almost as well: record with a shorter exposure.",
  bounce_inconsistent: "The spin before and after the bounce do not fit the bounce between them: one of them is wrong.",
  from_bounce: "Not measured from this part of the flight: worked out from the other part and the bounce.",
  flight_disagrees: "The ball's flight does not curve the way this spin would make it: the axis is doubtful (or, where nothing is shown, the markers sat on the spin axis).",
  bounce_not_found: "No bounce was found, yet the flight does not look like one free flight: a bounce may hide in it.",
  high_reprojection_error: "The two cameras disagree about the ball frame by frame, beyond noise (check the detections and the camera sync).",
};
const flagWords = (f) => FLAG_WORDS[f] ?? f.replaceAll("_", " ");
const PHASES = [["pre_bounce", "Before the bounce", "pre"], ["post_bounce", "After the bounce", "post"]];

// ---------------------------------------------------------------------------
// Drawings: clock-face axis dial and the bounce on a table

function clockDial(seg) {
  if (!seg || seg.clock_deg === null || seg.clock_deg === undefined) return "";
  const a = (seg.clock_deg * Math.PI) / 180;
  const x = 50 + 36 * Math.sin(a), y = 50 - 36 * Math.cos(a);
  const ticks = [...Array(12).keys()].map((k) => {
    const t = (k * Math.PI) / 6;
    return `<line x1="${50 + 42 * Math.sin(t)}" y1="${50 - 42 * Math.cos(t)}" x2="${50 + 46 * Math.sin(t)}" y2="${50 - 46 * Math.cos(t)}" stroke="#8a96a5" stroke-width="${k % 3 ? 1 : 2.5}"/>`;
  }).join("");
  return `<svg viewBox="0 0 100 100" width="120" height="120" role="img" aria-label="spin axis at ${esc(seg.clock)} o'clock">
    <circle cx="50" cy="50" r="47" fill="#fff" stroke="#b8c2cc"/>${ticks}
    <line x1="${100 - x}" y1="${100 - y}" x2="${x}" y2="${y}" stroke="#13263f" stroke-width="3" stroke-linecap="round"/>
    <circle cx="${x}" cy="${y}" r="4.5" fill="#e07a00"/><circle cx="50" cy="50" r="3" fill="#13263f"/>
    <text x="50" y="70" text-anchor="middle" font-size="11" fill="#5b6878">${esc(seg.clock)}</text></svg>`;
}

function tableDiagram(bounce) {
  const L = 2.74, W = 1.525, s = 100;
  let dot = "";
  if (bounce) {
    const [bx, by] = bounce.xyz;
    dot = `<circle cx="${10 + bx * s}" cy="${10 + (W - by) * s}" r="5" fill="#e07a00" stroke="#fff" stroke-width="1.5"/>`;
  }
  return `<svg viewBox="0 0 ${L * s + 20} ${W * s + 20}" width="100%" style="max-width:320px" role="img" aria-label="bounce point on the table">
    <rect x="10" y="10" width="${L * s}" height="${W * s}" fill="#1e4d8c" stroke="#fff" stroke-width="2"/>
    <line x1="10" y1="${10 + (W * s) / 2}" x2="${10 + L * s}" y2="${10 + (W * s) / 2}" stroke="#fff" stroke-width="0.8"/>
    <line x1="${10 + (L * s) / 2}" y1="6" x2="${10 + (L * s) / 2}" y2="${14 + W * s}" stroke="#ddd" stroke-width="3"/>
    ${dot}</svg>${bounce ? `<div class="muted">bounce at x ${fmt(bounce.xyz[0], 2)} m, y ${fmt(bounce.xyz[1], 2)} m (frame ${bounce.frame})</div>` : '<div class="muted">no bounce on the table</div>'}`;
}

function phaseCard(name, title, cls, seg) {
  if (!seg) return `<div class="panel phase ${cls}"><h2>${title}</h2><p class="muted">no segment</p></div>`;
  const flags = seg.flags?.length ? `<ul class="flags">${seg.flags.map((f) => `<li>${esc(flagWords(f))}</li>`).join("")}</ul>` : "";
  if (seg.spin_rps === null || seg.spin_rps === undefined) {
    return `<div class="panel phase ${cls}" data-phase="${name}"><h2>${title}</h2><p>Spin not measured.</p>${flags}</div>`;
  }
  return `<div class="panel phase ${cls}" data-phase="${name}">
    <h2>${title}${seg.confident ? "" : seg.method === "bounce" ? ' <span class="err">(calculated from the bounce, not measured)</span>' : ' <span class="err">(reduced accuracy)</span>'}</h2>
    <div class="row" style="align-items:center">
      <div><div class="big-number" data-testid="${name}-rps">${fmt(seg.spin_rps, 1)} <span class="unit">rps</span></div>
        <div>${fmt(seg.rpm, 0)} <span class="unit">rpm</span> · <b>${esc(seg.spin_type ?? "–")}</b></div></div>
      ${clockDial(seg)}
    </div>
    <dl class="kv">
      <dt>topspin (+) / backspin (−)</dt><dd>${fmt(seg.topspin_rps, 1)} rps</dd>
      <dt>sidespin (+ curves left)</dt><dd>${fmt(seg.sidespin_rps, 1)} rps</dd>
      <dt>gyro (about the flight)</dt><dd>${fmt(seg.gyro_rps, 1)} rps</dd>
      <dt>ball speed</dt><dd>${fmt(seg.speed_mps, 2)} m/s</dd>
      <dt>spin ratio ω·r/v</dt><dd>${fmt(seg.spin_ratio, 2)}</dd>
      ${sourceRow(seg)}
    </dl>${flags}</div>`;
}

function sourceRow(seg) {
  if (seg.method === "bounce") return "<dt>measured from</dt><dd>the other part of the flight and the bounce</dd>";
  const what = seg.method === "smear" ? "frames agreeing (from the smeared images)" : "markers used";
  return `<dt>${what}</dt><dd>${seg.markers_used ?? "–"} (fit residual ${fmt(seg.residual_deg, 1)}°)</dd>`;
}

function resultCards(serve) {
  const res = serve.result;
  if (!res) return `<p class="muted">No result${serve.error ? `: <span class="err">${esc(serve.error)}</span>` : " yet."}</p>`;
  return `<div class="grid">${PHASES.map(([n, t, c]) => phaseCard(n, t, c, res.segments[n])).join("")}
    <div class="panel"><h2>Bounce</h2>${tableDiagram(res.bounce)}</div></div>`;
}

// ---------------------------------------------------------------------------
// Login and layout

function logout() {
  if (state.token) fetch("/api/auth/logout", { method: "POST", headers: { Authorization: `Bearer ${state.token}` } });
  state.token = null; state.me = null; state.view = null;
  sessionStorage.removeItem("token");
  render();
}

function renderLogin(message = "") {
  document.getElementById("nav").hidden = true;
  document.getElementById("who").innerHTML = "";
  main.innerHTML = `<div class="panel" style="max-width:380px;margin:3rem auto">
    <h1>Log in</h1>
    <form id="login" class="grid" style="grid-template-columns:1fr">
      <label>User name <input name="username" autocomplete="username" required></label>
      <label>Password <input name="password" type="password" autocomplete="current-password" required></label>
      <button type="submit">Log in</button><div class="err" id="login-err">${esc(message)}</div>
    </form></div>`;
  document.getElementById("login").addEventListener("submit", async (e) => {
    e.preventDefault();
    const f = new FormData(e.target);
    try {
      const r = await api("/api/auth/login", { method: "POST", body: { username: f.get("username"), password: f.get("password") } });
      state.token = r.token;
      sessionStorage.setItem("token", r.token);
      render();
    } catch (err) { document.getElementById("login-err").textContent = err.message; }
  });
}

function layout(active) {
  const nav = document.getElementById("nav");
  nav.hidden = false;
  for (const a of nav.querySelectorAll("a")) {
    a.hidden = a.dataset.role === "coach" && state.me.role !== "coach";
    a.classList.toggle("active", a.getAttribute("href") === `#/${active}`);
  }
  document.getElementById("who").innerHTML = `<span>${esc(state.me.username)} (${esc(state.me.role)})</span><button class="secondary" id="logout">Log out</button>`;
  document.getElementById("logout").onclick = logout;
}

async function render() {
  if (!state.token) return renderLogin();
  try {
    if (!state.me) state.me = await api("/api/me");
  } catch { return renderLogin(); }
  const [page, arg] = (location.hash.replace(/^#\//, "") || (state.me.role === "coach" ? "capture" : "history")).split("/");
  const pages = { capture: pageCapture, serve: pageServe, history: pageHistory, calibration: pageCalibration, rig: pageRig };
  const fn = pages[page] ?? pageHistory;
  if (state.me.role !== "coach" && !["history", "serve"].includes(page)) { location.hash = "#/history"; return; }
  layout(page);
  try { await fn(arg); } catch (err) { main.innerHTML = `<div class="panel err">${esc(err.message)}</div>`; }
}
window.addEventListener("hashchange", render);

// ---------------------------------------------------------------------------
// Capture page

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

async function pageCapture() {
  if (!state.limits) state.limits = await api("/api/machine/limits");
  const [players, sessions] = await Promise.all([api("/api/players"), api("/api/sessions")]);
  main.innerHTML = `<h1>Capture a serve</h1>
  <div class="panel"><div class="row">
    <label>Session <select id="session">${sessions.map((s) => `<option value="${s.id}">${esc(s.date)} · ${esc(s.coach)} ${esc(s.notes)} (#${s.id})</option>`).join("")}</select></label>
    <button class="secondary" id="new-session">New session</button>
    <label>Player <select id="player"><option value="">—</option>${players.map((p) => `<option value="${p.id}">${esc(p.name)}</option>`).join("")}</select></label>
    <label>New player <input id="new-player-name" placeholder="name"></label><button class="secondary" id="add-player">Add</button>
  </div><div class="err" id="setup-err"></div></div>
  <div class="panel"><h2>Machine settings</h2><div class="row">
    <label>Top wheel <input id="top" type="number" step="0.1" min="0" max="9.9" value="8"></label>
    <label>Bottom wheel <input id="bottom" type="number" step="0.1" min="0" max="9.9" value="2"></label>
    <label>Head angle (°) <input id="angle" type="number" step="1" min="-45" max="45" value="0"></label>
    <label>Label <input id="label" placeholder="e.g. drill 3"></label>
  </div><div class="err" id="limit-err" role="alert"></div>
  <h2>Or start from a target</h2><div class="row">
    <label>Spin type <select id="want-type"><option>topspin</option><option>backspin</option><option>no-spin</option></select></label>
    <label>Spin (rps) <input id="want-rps" type="number" min="0" max="300" value="60"></label>
    <button class="secondary" id="suggest">Suggest settings</button></div>
    <div class="suggest" id="suggestions"></div></div>
  <div class="panel"><button class="big" id="capture">Capture</button>
    <div class="stage" id="stage" aria-live="polite">&nbsp;</div>
    <div class="progress"><div id="bar" style="width:0%"></div></div>
    <div class="err" id="capture-err"></div></div>
  <div id="result"></div>`;
  const $ = (id) => document.getElementById(id);
  const check = () => {
    const top = parseFloat($("top").value), bottom = parseFloat($("bottom").value), angle = parseFloat($("angle").value || "0");
    const bad = limitMessage(top, bottom, angle);
    for (const id of ["top", "bottom", "angle"]) $(id).classList.toggle("invalid", bad.some(([f]) => f === id));
    $("limit-err").textContent = bad.map(([, m]) => m).join("; ");
    $("capture").disabled = bad.length > 0 || !$("session").value;
    return bad.length === 0;
  };
  for (const id of ["top", "bottom", "angle"]) $(id).addEventListener("input", check);
  check();
  $("new-session").onclick = async () => {
    try {
      const s = await api("/api/sessions", { method: "POST", body: { machine_id: 1 } });
      $("session").insertAdjacentHTML("afterbegin", `<option value="${s.id}">${esc(s.date)} · ${esc(s.coach)} (#${s.id})</option>`);
      $("session").value = s.id; check();
    } catch (err) { $("setup-err").textContent = err.message; }
  };
  $("add-player").onclick = async () => {
    try {
      const p = await api("/api/players", { method: "POST", body: { name: $("new-player-name").value } });
      $("player").insertAdjacentHTML("beforeend", `<option value="${p.id}">${esc(p.name)}</option>`);
      $("player").value = p.id; $("new-player-name").value = "";
    } catch (err) { $("setup-err").textContent = err.message; }
  };
  $("suggest").onclick = async () => {
    $("suggestions").innerHTML = "";
    try {
      const machine = sessions.find((s) => String(s.id) === $("session").value)?.machine_id ?? 1;
      const r = await api("/api/curves/plan", { method: "POST", body: { machine_id: machine, spin_type: $("want-type").value, rps: parseFloat($("want-rps").value), angle_deg: parseFloat($("angle").value || "0") || null } });
      $("suggestions").innerHTML = r.plans.length ? r.plans.map((p, k) => `<button class="secondary" data-k="${k}">top ${p.top} / bottom ${p.bottom} → ${fmt(p.rps)} ± ${fmt(p.rps_std)} rps${p.extrapolated ? " (extrapolated)" : ""}</button>`).join("") : '<span class="muted">the machine cannot do that</span>';
      for (const b of $("suggestions").querySelectorAll("button")) {
        b.onclick = () => { const p = r.plans[b.dataset.k]; $("top").value = p.top; $("bottom").value = p.bottom; check(); };
      }
    } catch (err) { $("suggestions").innerHTML = `<span class="err">${esc(err.message)}</span>`; }
  };
  $("capture").onclick = async () => {
    if (!check()) return;
    $("capture").disabled = true; $("capture-err").textContent = ""; $("result").innerHTML = "";
    try {
      const r = await api("/api/serves/capture", { method: "POST", body: {
        session_id: Number($("session").value), player_id: $("player").value ? Number($("player").value) : null,
        top: parseFloat($("top").value), bottom: parseFloat($("bottom").value), angle_deg: parseFloat($("angle").value || "0"), label: $("label").value } });
      if (r.warnings?.length) $("capture-err").textContent = r.warnings.join(" ");
      const job = await followJob(r.job.id, $("stage"), $("bar"));
      const serve = await api(`/api/serves/${r.serve.id}`);
      if (job.status === "failed") $("capture-err").textContent = `The serve could not be measured: ${job.error}`;
      $("result").innerHTML = `<h2>Serve #${serve.id} <a href="#/serve/${serve.id}">details and 3D view →</a></h2>${resultCards(serve)}`;
    } catch (err) {
      $("capture-err").textContent = err.message;
      if (err.field && $(err.field)) $(err.field).classList.add("invalid");
    } finally { check(); }
  };
}

// A job's stages as the coach reads them, what each counts, and its share of
// the progress bar (an import starts at "detect"; the spin stage, which counts
// the two segments, takes most of a long exposure's time).
const STAGES = {
  starting: { words: "Starting", bar: [0, 0] },
  capture: { words: "Recording", unit: "frames", bar: [0, 0.35] },
  detect: { words: "Finding the ball and markers", unit: "frames", bar: [0.35, 0.7] },
  reconstruct: { words: "Rebuilding the 3D flight", bar: [0.7, 0.75] },
  spin: { words: "Measuring the spin", unit: "segments", bar: [0.75, 1] },
  done: { words: "Done", bar: [1, 1] },
};

function jobStage(j) {
  const st = STAGES[j.stage] ?? { words: j.stage ? j.stage.replaceAll("_", " ") : "Queued", bar: [0, 0] };
  const running = j.status === "running";
  const part = st.unit && j.total && running ? ` — ${j.done} / ${j.total} ${st.unit}` : "";
  const text = { queued: "Waiting for a worker…", done: "Done", failed: "Failed" }[j.status] ?? `${st.words}${part}`;
  const [lo, hi] = st.bar;
  const frac = j.status === "done" ? 1 : lo + (hi - lo) * (j.total ? j.done / j.total : 0);
  return { text: `${text}${j.attempts > 1 ? ` (attempt ${j.attempts})` : ""}`, frac };
}

function followJob(jobId, stageEl, barEl) {
  return new Promise((resolve) => {
    const es = new EventSource(`/api/jobs/${jobId}/events?token=${encodeURIComponent(state.token)}`);
    const show = (j) => {
      const { text, frac } = jobStage(j);
      stageEl.textContent = text;
      barEl.style.width = `${Math.round(100 * frac)}%`;
    };
    es.addEventListener("progress", (e) => show(JSON.parse(e.data)));
    es.addEventListener("end", (e) => { const j = JSON.parse(e.data); show(j); es.close(); resolve(j); });
    es.onerror = () => { /* the browser reconnects by itself */ };
  });
}

// ---------------------------------------------------------------------------
// Serve detail with the 3D view

async function ensureView() {
  if (!state.view) state.view = await api("/api/views", { method: "POST" });
  return state.view;
}

async function showInView(serveIds) {
  const v = await ensureView();
  await api(`/api/views/${v.token}`, { method: "PUT", body: { serve_ids: serveIds } });
  return v;
}

function viewerFrame(v) {
  return `<iframe class="viewer" id="viewer" title="3D view of the serve" src="${v.url}"></iframe>`;
}

async function pageServe(id) {
  const s = await api(`/api/serves/${id}`);
  const res = s.result;
  const det = res?.detection ?? {};
  main.innerHTML = `<h1>Serve #${s.id} <span class="muted">${when(s.created_at)}</span></h1>
    <div class="panel"><dl class="kv"><dt>settings</dt><dd>top ${fmt(s.top)} · bottom ${fmt(s.bottom)} · angle ${fmt(s.angle_deg, 0)}°</dd>
    <dt>status</dt><dd>${esc(s.status)}${s.error ? ` — <span class="err">${esc(s.error)}</span>` : ""}</dd>
    <dt>label</dt><dd>${esc(s.label) || "–"}</dd><dt>recording kept</dt><dd>${esc(s.frames_kept)} (${fmt(s.disk_bytes / 1e6, 1)} MB)</dd></dl></div>
    ${resultCards(s)}
    ${res ? `<div class="panel"><h2>3D view</h2><div id="viewer-box"><p class="muted">Loading the 3D view…</p></div>
      <p class="muted">Orange: before the bounce, blue: after; grey dots: triangulated ball centres (red: rejected); small dots: markers; arrows: spin axes.</p></div>
    <div class="grid"><div class="panel"><h2>Detection</h2><dl class="kv">
      <dt>ball found, left / right</dt><dd>${fmt(100 * det.ball_left, 0)} % / ${fmt(100 * det.ball_right, 0)} %</dd>
      <dt>markers found, left / right</dt><dd>${fmt(100 * det.marker_left, 0)} % / ${fmt(100 * det.marker_right, 0)} %</dd>
      <dt>frames with the ball</dt><dd>${det.first_frame ?? "–"} – ${det.last_frame ?? "–"}</dd>
      <dt>trigger skew</dt><dd data-testid="skew">${skewText(res)}</dd></dl></div>
    <div class="panel"><h2>Warnings</h2>${res.warnings.length ? `<ul>${res.warnings.map((w) => `<li>${esc(w)}</li>`).join("")}</ul>` : '<p class="muted">none</p>'}
      <p><a href="#" id="raw-json">result.json (raw numbers)</a></p></div></div>` : ""}`;
  if (res) {
    document.getElementById("raw-json").onclick = (e) => { e.preventDefault(); download(`/api/serves/${s.id}/result.json`, `serve-${s.id}-result.json`); };
    try {
      const v = await showInView([s.id]);
      document.getElementById("viewer-box").innerHTML = viewerFrame(v);
    } catch (err) { document.getElementById("viewer-box").innerHTML = `<p class="err">3D view unavailable: ${esc(err.message)}</p>`; }
  }
}

async function download(path, name) {
  const r = await api(path, { raw: true });
  const url = URL.createObjectURL(await r.blob());
  const a = document.createElement("a");
  a.href = url; a.download = name; document.body.append(a); a.click(); a.remove();
  setTimeout(() => URL.revokeObjectURL(url), 5000);
}

// ---------------------------------------------------------------------------
// History

const HISTORY_COLS = [
  ["created_at", "Date", (s) => when(s.created_at)], ["player", "Player", (s) => s._player],
  ["session_id", "Session", (s) => s.session_id], ["top", "Top", (s) => fmt(s.top)],
  ["bottom", "Bottom", (s) => fmt(s.bottom)], ["angle_deg", "Angle °", (s) => fmt(s.angle_deg, 0)],
  ["spin_type", "Spin type", (s) => s._pre?.spin_type ?? "–"],
  ["pre", "Pre rps", (s) => fmt(s._pre?.spin_rps)], ["post", "Post rps", (s) => fmt(s._post?.spin_rps)],
  ["status", "Status", (s) => s.status],
];
const sortKey = { pre: (s) => s._pre?.spin_rps ?? -1, post: (s) => s._post?.spin_rps ?? -1, spin_type: (s) => s._pre?.spin_type ?? "", player: (s) => s._player };

async function pageHistory() {
  const coach = state.me.role === "coach";
  const [players, sessions] = await Promise.all([api("/api/players"), coach ? api("/api/sessions") : Promise.resolve([])]);
  const names = Object.fromEntries(players.map((p) => [p.id, p.name]));
  main.innerHTML = `<h1>Serve history</h1>
  <form class="panel row" id="filters">
    ${coach ? `<label>Player <select name="player_id"><option value="">all</option>${players.map((p) => `<option value="${p.id}">${esc(p.name)}</option>`).join("")}</select></label>
    <label>Session <select name="session_id"><option value="">all</option>${sessions.map((s) => `<option value="${s.id}">#${s.id} ${esc(s.date)}</option>`).join("")}</select></label>` : ""}
    <label>Spin type <select name="spin_type"><option value="">all</option><option>topspin</option><option>backspin</option><option>sidespin</option><option>mixed</option><option>none</option></select></label>
    <label>From <input type="date" name="date_from"></label><label>To <input type="date" name="date_to"></label>
    <label>Top <input type="number" step="0.1" name="top"></label><label>Bottom <input type="number" step="0.1" name="bottom"></label>
    <button type="submit">Filter</button><button type="button" class="secondary" id="export">Export CSV</button>
  </form>
  <div class="panel"><div class="row"><span id="count" class="muted"></span><button class="secondary" id="compare" disabled>Compare selected</button></div>
  <table id="serves"><thead><tr><th></th>${HISTORY_COLS.map(([k, t]) => `<th data-k="${k}" class="${["pre", "post", "top", "bottom", "angle_deg"].includes(k) ? "num" : ""}">${t}</th>`).join("")}</tr></thead><tbody></tbody></table></div>
  <div id="comparison"></div>`;
  let rows = [], sort = { k: "created_at", asc: false };
  const query = () => {
    const f = new FormData(document.getElementById("filters"));
    const q = new URLSearchParams();
    for (const [k, v] of f.entries()) if (v !== "") q.set(k, v);
    return q;
  };
  const draw = () => {
    const key = sortKey[sort.k] ?? ((s) => s[sort.k] ?? "");
    rows.sort((a, b) => { const x = key(a), y = key(b); return (x > y ? 1 : x < y ? -1 : 0) * (sort.asc ? 1 : -1); });
    document.querySelector("#serves tbody").innerHTML = rows.map((s) => `<tr data-id="${s.id}"><td><input type="checkbox" aria-label="select serve ${s.id}" value="${s.id}"></td>${HISTORY_COLS.map(([k, , f]) => `<td class="${["pre", "post", "top", "bottom", "angle_deg"].includes(k) ? "num" : ""}">${k === "created_at" ? `<a href="#/serve/${s.id}">${esc(f(s))}</a>` : esc(f(s))}</td>`).join("")}</tr>`).join("");
    for (const th of document.querySelectorAll("#serves th[data-k]")) {
      th.classList.toggle("sorted", th.dataset.k === sort.k);
      th.classList.toggle("asc", th.dataset.k === sort.k && sort.asc);
    }
    const boxes = document.querySelectorAll("#serves tbody input");
    for (const b of boxes) b.onchange = () => { document.getElementById("compare").disabled = [...boxes].filter((x) => x.checked).length < 2; };
  };
  const load = async () => {
    const q = query(); q.set("limit", "500");
    const r = await api(`/api/serves?${q}`);
    rows = r.items.map((s) => ({ ...s, _player: names[s.player_id] ?? "", _pre: s.result?.segments?.pre_bounce, _post: s.result?.segments?.post_bounce }));
    document.getElementById("count").textContent = `${r.total} serve${r.total === 1 ? "" : "s"}`;
    draw();
  };
  document.getElementById("filters").onsubmit = (e) => { e.preventDefault(); load(); };
  for (const th of document.querySelectorAll("#serves th[data-k]")) {
    th.tabIndex = 0;
    const go = () => { sort = { k: th.dataset.k, asc: sort.k === th.dataset.k ? !sort.asc : true }; draw(); };
    th.onclick = go; th.onkeydown = (e) => { if (e.key === "Enter") go(); };
  }
  document.getElementById("export").onclick = () => download(`/api/serves/export.csv?${query()}`, "spinscope-serves.csv");
  document.getElementById("compare").onclick = async () => {
    const ids = [...document.querySelectorAll("#serves tbody input:checked")].map((b) => Number(b.value));
    const chosen = rows.filter((s) => ids.includes(s.id));
    const box = document.getElementById("comparison");
    box.innerHTML = `<div class="panel"><h2>Comparison</h2><table><thead><tr><th>Serve</th><th class="num">Top</th><th class="num">Bottom</th><th class="num">Pre rps</th><th>Pre type</th><th>Pre axis</th><th class="num">Post rps</th><th>Post axis</th></tr></thead><tbody>
      ${chosen.map((s) => `<tr><td>#${s.id}</td><td class="num">${fmt(s.top)}</td><td class="num">${fmt(s.bottom)}</td><td class="num">${fmt(s._pre?.spin_rps)}</td><td>${esc(s._pre?.spin_type ?? "–")}</td><td>${esc(s._pre?.clock ?? "–")}</td><td class="num">${fmt(s._post?.spin_rps)}</td><td>${esc(s._post?.clock ?? "–")}</td></tr>`).join("")}</tbody></table>
      <div id="cmp-view" style="margin-top:1rem"></div></div>`;
    const measured = chosen.filter((s) => s.result).map((s) => s.id);
    if (measured.length) {
      try { const v = await showInView(measured); document.getElementById("cmp-view").innerHTML = viewerFrame(v); } catch (err) { document.getElementById("cmp-view").innerHTML = `<p class="err">${esc(err.message)}</p>`; }
    }
  };
  await load();
}

// ---------------------------------------------------------------------------
// Calibration curves

let charts = [];
async function pageCalibration() {
  const machines = await api("/api/machines");
  main.innerHTML = `<h1>Machine calibration</h1>
  <form class="panel row" id="cal"><label>Machine <select name="machine_id">${machines.map((m) => `<option value="${m.id}">${esc(m.name)}</option>`).join("")}</select></label>
    <label>Head angle (°, blank = all) <input type="number" name="angle_deg" step="1"></label><button type="submit">Show</button></form>
  <div class="grid"><div class="panel"><h2>Before the bounce</h2><canvas id="chart-pre" height="260"></canvas><div id="fit-pre" class="muted"></div></div>
  <div class="panel"><h2>After the bounce</h2><canvas id="chart-post" height="260"></canvas><div id="fit-post" class="muted"></div></div></div>
  <div class="panel"><h2>Which settings give…</h2><form class="row" id="plan">
    <label>Spin type <select name="spin_type"><option>topspin</option><option>backspin</option><option>no-spin</option></select></label>
    <label>Spin (rps) <input type="number" name="rps" value="60" min="0" max="300"></label>
    <label>Phase <select name="phase"><option value="pre">before the bounce</option><option value="post">after the bounce</option></select></label>
    <button type="submit">Plan</button></form><div id="plans"></div></div>`;
  const show = async () => {
    const f = new FormData(document.getElementById("cal"));
    charts.forEach((c) => c.destroy()); charts = [];
    for (const phase of ["pre", "post"]) {
      const q = new URLSearchParams({ machine_id: f.get("machine_id"), phase });
      if (f.get("angle_deg")) q.set("angle_deg", f.get("angle_deg"));
      const r = await api(`/api/curves?${q}`);
      const fit = r.quadratic;
      const line = [];
      if (fit.coefficients) {
        const [a, b, c] = fit.coefficients;
        for (let d = -10; d <= 10.001; d += 0.25) line.push({ x: d, y: a * d * d + b * d + c });
      }
      document.getElementById(`fit-${phase}`).textContent = fit.coefficients
        ? `rps = ${fmt(fit.coefficients[0], 3)}·d² + ${fmt(fit.coefficients[1], 3)}·d + ${fmt(fit.coefficients[2], 2)} (d = top − bottom); R² ${fmt(fit.r2, 3)}, RMSE ${fmt(fit.rmse, 2)} rps, ${fit.n} serves`
        : `No fit: ${fit.error}`;
      if (window.Chart) {
        charts.push(new window.Chart(document.getElementById(`chart-${phase}`), {
          type: "scatter",
          data: { datasets: [
            { label: "measured serves", data: r.points.map((p) => ({ x: p.diff, y: p.rps })), backgroundColor: phase === "pre" ? "#e07a00" : "#0a8fd8" },
            { label: "quadratic fit", data: line, type: "line", borderColor: "#13263f", pointRadius: 0, borderWidth: 2 }] },
          options: { animation: false, scales: { x: { title: { display: true, text: "wheel-level difference top − bottom" }, min: -10, max: 10 }, y: { title: { display: true, text: "spin (rps)" }, beginAtZero: true } } },
        }));
      }
    }
  };
  document.getElementById("cal").onsubmit = (e) => { e.preventDefault(); show(); };
  document.getElementById("plan").onsubmit = async (e) => {
    e.preventDefault();
    const f = new FormData(e.target), c = new FormData(document.getElementById("cal"));
    try {
      const r = await api("/api/curves/plan", { method: "POST", body: { machine_id: Number(c.get("machine_id")), spin_type: f.get("spin_type"), rps: Number(f.get("rps")), phase: f.get("phase"), angle_deg: c.get("angle_deg") ? Number(c.get("angle_deg")) : null } });
      document.getElementById("plans").innerHTML = `<table><thead><tr><th class="num">Top</th><th class="num">Bottom</th><th class="num">Predicted rps</th><th class="num">±</th><th></th></tr></thead><tbody>${r.plans.map((p) => `<tr><td class="num">${p.top}</td><td class="num">${p.bottom}</td><td class="num">${fmt(p.rps)}</td><td class="num">${fmt(p.rps_std)}</td><td>${p.extrapolated ? "far from measured settings" : ""}</td></tr>`).join("")}</tbody></table><p class="muted">fit: ${esc(r.fit.kind)}, R² ${fmt(r.fit.r2, 3)}, ${r.fit.n} serves</p>`;
    } catch (err) { document.getElementById("plans").innerHTML = `<p class="err">${esc(err.message)}</p>`; }
  };
  await show();
}

// ---------------------------------------------------------------------------
// Rig set-up: rig.json, chessboard calibration, table corners

function calibrationReport(r) {
  const cov = Object.entries(r.coverage || {}).map(([view, c]) => `<li>${view} image: boards covered ${fmt(100 * c.share, 0)} %${c.missing.length ? `; none in the ${esc(c.missing.join(", "))}` : ""}</li>`).join("");
  const pairs = (r.pairs || []).map((p) => `<tr><td>${esc(p.name)}</td><td class="num">${fmt(p.rms_left_px, 3)}</td><td class="num">${fmt(p.rms_right_px, 3)}</td><td class="num">${fmt(p.epipolar_px, 3)}</td><td class="num">${p.corners}</td><td>${esc(p.detector)}</td></tr>`).join("");
  return `<div data-testid="cal-report"><p class="${r.warnings.length ? "err" : "ok"}">Stored as ${esc(r.rig.name)} v${r.rig.version}: stereo RMS ${fmt(r.rms_stereo_px, 3)} px, epipolar RMS ${fmt(r.epipolar_rms_px, 3)} px, baseline ${fmt(r.baseline_mm, 1)} mm, ${r.used.length} pairs used.</p>
    ${r.warnings.map((w) => `<p class="err">${esc(w)}</p>`).join("")}
    ${r.rejected.length ? `<p>Rejected:</p><ul>${r.rejected.map((x) => `<li>${esc(x.name)}: ${esc(x.why)}</li>`).join("")}</ul>` : ""}
    ${r.renumbered.length ? `<p class="muted">Renumbered: ${r.renumbered.map((x) => esc(x.name)).join(", ")} (the right view's corners turned to match the left's)</p>` : ""}
    <ul>${cov}</ul>${(r.coverage && Object.values(r.coverage).some((c) => c.missing.length)) ? '<p class="muted">Lens distortion is only known where the boards have been: add pairs with the board in the regions named.</p>' : ""}
    <table><thead><tr><th>Pair</th><th class="num">left px</th><th class="num">right px</th><th class="num">epipolar px</th><th class="num">corners</th><th>detector</th></tr></thead><tbody>${pairs}</tbody></table></div>`;
}

function rigCheck(c) {
  return `<table data-testid="rig-check"><tbody>${c.items.map((i) => `<tr class="${i.ok ? "" : "warn"}"><td>${i.ok ? "✓" : "⚠"}</td><th>${esc(i.title)}</th><td>${esc(i.text)}${i.advice ? `<br><span class="${i.ok ? "muted" : "err"}">${esc(i.advice)}</span>` : ""}</td></tr>`).join("")}</tbody></table>`;
}

async function pageRig() {
  const [rigs, serves] = await Promise.all([api("/api/rigs"), api("/api/serves?status=done&limit=20")]);
  main.innerHTML = `<h1>Rig set-up</h1>
  <div class="grid"><div class="panel"><h2>Rigs in use</h2>${rigs.length ? `<table><thead><tr><th>Name</th><th class="num">Version</th><th>Added</th></tr></thead><tbody>${rigs.map((r) => `<tr><td>${esc(r.name)}</td><td class="num">${r.version}</td><td>${when(r.created_at)}</td></tr>`).join("")}</tbody></table>` : '<p class="muted">No rig stored yet: serves are measured with the rig.json in their capture folder.</p>'}</div>
  <div class="panel"><h2>Add a rig.json</h2><form id="rig-up" class="grid" style="grid-template-columns:1fr">
    <label>Name <input name="name" value="hall" required></label><label>rig.json <input type="file" name="file" accept=".json,application/json" required></label>
    <button type="submit">Upload</button><div class="err" id="rig-err"></div></form></div>
  <div class="panel"><h2>Calibrate from boards</h2><form id="cal-up" class="grid" style="grid-template-columns:1fr">
    <label>Name <input name="name" value="hall" required></label><label>Board <input name="board" value="9x6" title="a chessboard's inner corners (9x6), or charuco:COLSxROWS:SQUARE_MM:MARKER_MM:DICT"></label>
    <p class="muted">A chessboard's inner corners (e.g. 9x6) with its square size, or a ChArUco board as charuco:7x5:40:30:DICT_4X4_50 (squares, square mm, marker mm, dictionary).</p>
    <label>Square (mm, chessboard) <input name="square_mm" type="number" value="25" step="0.1"></label>
    <label>Zip with left/ and right/ image folders <input type="file" name="file" accept=".zip" required></label>
    <label class="check"><input type="checkbox" name="force"> write the rig even if it fails the checks (stored with the warning)</label>
    <button type="submit">Calibrate</button><div id="cal-out" aria-live="polite"></div></form></div></div>
  <div class="panel"><h2>Rig check</h2>
    <div class="row"><label>Rig <select id="check-rig">${rigs.map((r) => `<option value="${r.id}">${esc(r.name)} v${r.version}</option>`).join("")}</select></label>
    <label>FPS <input id="check-fps" type="number" value="226" step="1" min="1"></label>
    <label>Exposure (ms) <input id="check-exp" type="number" value="1.0" step="0.05" min="0.01"></label>
    <button class="secondary" id="run-check">Check</button></div>
    <div id="check-out" aria-live="polite"><p class="muted">What the rig can measure before the first serve: the ball's size and the depth error at both ends of the table, how much of the table both cameras see, the fastest spin at the exposure and the rates that alias.</p></div></div>
  <div class="panel"><h2>Table corners → world frame</h2>
    <div class="row"><label>Rig <select id="corner-rig">${rigs.map((r) => `<option value="${r.id}">${esc(r.name)} v${r.version}</option>`).join("")}</select></label>
    <label>Frames of serve <select id="corner-serve">${serves.items.map((s) => `<option value="${s.id}">#${s.id} ${when(s.created_at)}</option>`).join("")}</select></label>
    <button class="secondary" id="load-frames">Load frames</button><button class="secondary" id="propose-corners" disabled>Propose corners</button><button class="secondary" id="reset-corners">Clear clicks</button></div>
    <p class="muted">Propose the corners, or click the four table corners in each view in the order of FORMATS.md: c0 = world (0, 0) at the end nearer the cameras, c1 = (2.74, 0) along the long side, c2 = (2.74, 1.525) diagonally opposite c0, c3 = (0, 1.525). Drag a corner to move it; the magnifier follows the mouse.</p>
    <div id="propose-out" aria-live="polite"></div>
    <div class="frames"><div><b>left</b> <span id="n-left">0/4</span><canvas id="cv-left"></canvas></div><div><b>right</b> <span id="n-right">0/4</span><canvas id="cv-right"></canvas></div></div>
    <button id="fit-corners" disabled>Compute world frame</button><div id="corner-out" aria-live="polite"></div></div>
  <canvas class="lens" id="lens" width="160" height="160"></canvas>`;
  document.getElementById("rig-up").onsubmit = async (e) => {
    e.preventDefault();
    const f = new FormData(e.target);
    try {
      const rig = JSON.parse(await f.get("file").text());
      await api("/api/rigs", { method: "POST", body: { name: f.get("name"), rig } });
      pageRig();
    } catch (err) { document.getElementById("rig-err").textContent = err.message; }
  };
  document.getElementById("cal-up").onsubmit = async (e) => {
    e.preventDefault();
    const f = new FormData(e.target), out = document.getElementById("cal-out");
    out.innerHTML = '<p class="muted">Calibrating… (a minute for a dozen pairs)</p>';
    try {
      const q = new URLSearchParams({ name: f.get("name"), board: f.get("board"), square_mm: f.get("square_mm"), force: f.get("force") ? "true" : "false" });
      const r = await api(`/api/rigs/calibrate?${q}`, { method: "POST", body: f.get("file"), headers: { "Content-Type": "application/zip" } });
      out.innerHTML = calibrationReport(r);
    } catch (err) { out.innerHTML = `<pre class="err" data-testid="cal-refused">${esc(err.message)}</pre>`; }
  };
  document.getElementById("run-check").onclick = async () => {
    const out = document.getElementById("check-out"), id = document.getElementById("check-rig").value;
    if (!id) { out.innerHTML = '<p class="err">Store a rig first.</p>'; return; }
    try {
      const q = new URLSearchParams({ fps: document.getElementById("check-fps").value, exposure_ms: document.getElementById("check-exp").value });
      out.innerHTML = rigCheck(await api(`/api/rigs/${id}/check?${q}`));
    } catch (err) { out.innerHTML = `<p class="err">${esc(err.message)}</p>`; }
  };
  const clicks = { left: [], right: [] }, imgs = {};
  const drawView = (view) => {
    const cv = document.getElementById(`cv-${view}`), img = imgs[view];
    if (!img) return;
    const ctx = cv.getContext("2d");
    ctx.drawImage(img, 0, 0);
    ctx.font = "bold 28px sans-serif";
    clicks[view].forEach(([u, v], k) => {
      ctx.strokeStyle = "#ff0"; ctx.lineWidth = 3;
      ctx.beginPath(); ctx.moveTo(u - 14, v); ctx.lineTo(u + 14, v); ctx.moveTo(u, v - 14); ctx.lineTo(u, v + 14); ctx.stroke();
      ctx.fillStyle = "#ff0"; ctx.fillText(`c${k}`, u + 10, v - 10);
    });
    document.getElementById(`n-${view}`).textContent = `${clicks[view].length}/4`;
    document.getElementById("fit-corners").disabled = !(clicks.left.length === 4 && clicks.right.length === 4);
  };
  const lens = document.getElementById("lens");
  for (const view of ["left", "right"]) {
    const cv = document.getElementById(`cv-${view}`);
    const toImg = (e) => { const r = cv.getBoundingClientRect(); return [(e.clientX - r.left) * (cv.width / r.width), (e.clientY - r.top) * (cv.height / r.height)]; };
    // A press near a corner drags it; a click elsewhere adds the next corner.
    let drag = -1, moved = false;
    const nearest = ([u, v]) => {
      const reach = 18 * (cv.width / cv.getBoundingClientRect().width);
      let best = -1, bd = reach;
      clicks[view].forEach(([a, b], k) => { const d = Math.hypot(a - u, b - v); if (d < bd) { bd = d; best = k; } });
      return best;
    };
    cv.addEventListener("mousedown", (e) => { if (imgs[view]) { drag = nearest(toImg(e)); moved = false; } });
    cv.addEventListener("mouseup", () => { drag = -1; });
    cv.addEventListener("click", (e) => {
      if (moved) { moved = false; return; }
      if (clicks[view].length < 4 && imgs[view] && nearest(toImg(e)) < 0) { clicks[view].push(toImg(e).map((x) => Math.round(x * 10) / 10)); drawView(view); }
    });
    cv.addEventListener("mousemove", (e) => {
      if (!imgs[view]) return;
      if (drag >= 0 && e.buttons === 1) { clicks[view][drag] = toImg(e).map((x) => Math.round(x * 10) / 10); moved = true; drawView(view); }
      const [u, v] = toImg(e), l = lens.getContext("2d");
      lens.style.display = "block"; lens.style.left = `${e.clientX + 20}px`; lens.style.top = `${e.clientY + 20}px`;
      l.imageSmoothingEnabled = false;
      l.drawImage(cv, u - 20, v - 20, 40, 40, 0, 0, 160, 160);
      l.strokeStyle = "#f00"; l.beginPath(); l.moveTo(80, 60); l.lineTo(80, 100); l.moveTo(60, 80); l.lineTo(100, 80); l.stroke();
    });
    cv.addEventListener("mouseleave", () => { lens.style.display = "none"; });
  }
  document.getElementById("reset-corners").onclick = () => { clicks.left = []; clicks.right = []; drawView("left"); drawView("right"); };
  document.getElementById("load-frames").onclick = async () => {
    const sid = document.getElementById("corner-serve").value;
    if (!sid) return;
    for (const view of ["left", "right"]) {
      const r = await api(`/api/serves/${sid}/frame/${view}.png`, { raw: true });
      const img = new Image();
      img.src = URL.createObjectURL(await r.blob());
      await img.decode();
      imgs[view] = img;
      const cv = document.getElementById(`cv-${view}`);
      cv.width = img.naturalWidth; cv.height = img.naturalHeight;
      drawView(view);
    }
    document.getElementById("propose-corners").disabled = false;
  };
  document.getElementById("propose-corners").onclick = async () => {
    const out = document.getElementById("propose-out");
    out.innerHTML = '<p class="muted">Looking for the table\'s white edge lines…</p>';
    try {
      const p = await api(`/api/rigs/${document.getElementById("corner-rig").value}/corners/propose`, { method: "POST", body: { serve_id: Number(document.getElementById("corner-serve").value) } });
      clicks.left = p.left; clicks.right = p.right;
      drawView("left"); drawView("right");
      out.innerHTML = `<p class="${p.score >= 0.3 ? "ok" : "err"}" data-testid="proposal">Proposed corners, score ${fmt(p.score, 2)}: they triangulate to the table within ${fmt(p.rms_mm, 1)} mm RMS, at ${fmt(100 * p.table_scale, 2)} % of its size. Check each one with the magnifier and drag it if it is off, then compute the world frame.</p>` +
        p.notes.map((n) => `<p class="err">${esc(n)}</p>`).join("");
    } catch (err) { out.innerHTML = `<p class="err" data-testid="proposal">${esc(err.message)}</p>`; }
  };
  document.getElementById("fit-corners").onclick = async () => {
    const out = document.getElementById("corner-out");
    try {
      const r = await api(`/api/rigs/${document.getElementById("corner-rig").value}/corners`, { method: "POST", body: clicks });
      out.innerHTML = `<p class="ok" data-testid="corner-residual">World frame fitted: RMS residual ${fmt(r.rms_mm, 1)} mm (per corner ${r.residual_mm.map((x) => fmt(x, 1)).join(", ")} mm); the corners make a table at ${fmt(100 * r.table_scale, 2)} % of its size. Stored as ${esc(r.rig.name)} v${r.rig.version}.</p>` +
        r.warnings.map((w) => `<p class="err" data-testid="rig-warning">${esc(w)}</p>`).join("");
    } catch (err) { out.innerHTML = `<p class="err" data-testid="corner-residual">${esc(err.message)}</p>`; }
  };
}

render();
