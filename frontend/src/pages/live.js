// Live session: arm the rig once, and every ball the machine fires is found,
// recorded and measured by itself; each lands as a big tile, newest first.

import { api, flagTable } from "../api.js";
import { confidenceBadge } from "../cards.js";
import { clockText, esc, fmt, getUnit, spinNumber } from "../format.js";
import { $, main, messages, onLeave } from "../page.js";
import { sessionName } from "./capture.js";

const WORDS = {
  off: "Not armed.", armed: "Armed — waiting for a worker to take the cameras…",
  running: "Armed — fire balls: each one is measured as it lands.", stopping: "Disarming — measuring the balls already found…",
  stopped: "Disarmed.", failed: "Stopped by an error.",
};

// One serve as a big tile: the spin before the bounce (after it, where that is
// all there is), its axis as a clock, the ball's speed and the confidence.
export function liveTile(serve, table, unit = getUnit()) {
  const segs = serve.result?.segments ?? {};
  const seg = segs.pre_bounce?.spin_rps != null ? segs.pre_bounce : segs.post_bounce;
  const head = `<div class="tile-head">#${serve.id}${serve.label ? ` · ${esc(serve.label)}` : ""}</div>`;
  if (!serve.result) {
    const what = serve.status === "failed" ? `<p class="err">${esc(serve.error ?? "could not be measured")}</p>` : `<p class="muted">${esc(serve.status)}…</p>`;
    return `<a class="tile pending" href="#/serve/${serve.id}" data-serve="${serve.id}">${head}${what}</a>`;
  }
  if (!seg || seg.spin_rps == null) return `<a class="tile" href="#/serve/${serve.id}" data-serve="${serve.id}">${head}<p>Spin not measured.</p></a>`;
  return `<a class="tile" href="#/serve/${serve.id}" data-serve="${serve.id}">${head}
    <div class="tile-rate" data-testid="live-rate">${spinNumber(seg.spin_rps, unit)} <span class="unit">${unit}</span></div>
    <div class="tile-row"><span title="spin axis, clock face seen from behind the server">${esc(clockText(seg.clock_deg))}</span>
      <span>${esc(seg.spin_type ?? "")}</span><span>${fmt(seg.speed_mps, 1)} m/s</span></div>
    <div>${confidenceBadge(seg, table, unit)}</div></a>`;
}

export async function pageLive() {
  const [sessions, players, table] = await Promise.all([api("/api/sessions"), api("/api/players"), flagTable()]);
  main.innerHTML = `<h1>Live session</h1>
  <div class="panel"><div class="row">
    <label>Session <select id="live-session">${sessions.map((s) => `<option value="${s.id}">${esc(sessionName(s))} (#${s.id})</option>`).join("")}</select></label>
    <label>Player <select id="live-player"><option value="">—</option>${players.map((p) => `<option value="${p.id}">${esc(p.name)}</option>`).join("")}</select></label>
    <label>Top wheel <input id="live-top" type="number" step="0.1" min="0" max="9.9" value="8"></label>
    <label>Bottom wheel <input id="live-bottom" type="number" step="0.1" min="0" max="9.9" value="2"></label>
    <label>Head angle (°) <input id="live-angle" type="number" step="1" min="-45" max="45" value="0"></label>
  </div><div class="row">
    <button class="big" id="arm">Arm the rig</button><button class="big secondary" id="disarm" hidden>Disarm</button>
    <div><div id="live-state" role="status" aria-live="polite"></div>
      <div class="muted" id="live-counts" data-testid="live-counts"></div></div>
  </div><div class="msg" id="live-msg" role="alert"></div></div>
  ${sessions.length ? "" : '<p class="muted">Create a session on the Capture page first.</p>'}
  <div class="tiles" id="tiles" aria-live="polite"></div>`;
  const msg = messages($("live-msg"));
  let timer = null, live = null;
  const sid = () => Number($("live-session").value);
  const draw = async () => {
    if (!sid()) return;
    try {
      live = await api(`/api/sessions/${sid()}/live`);
      const serves = await api(`/api/serves?session_id=${sid()}&limit=24`);
      const active = ["armed", "running", "stopping"].includes(live.status);
      $("arm").hidden = active; $("disarm").hidden = !active || live.status === "stopping";
      $("live-state").textContent = `${WORDS[live.status]}${live.error ? ` ${live.error}` : ""}${live.recording ? " A ball is in flight." : ""}`;
      $("live-counts").textContent = `${live.detected} found · ${live.waiting} waiting · ${live.measuring} being measured${live.dropped ? ` · ${live.dropped} movements too short to be a serve` : ""}`;
      $("tiles").innerHTML = serves.items.map((s) => liveTile(s, table)).join("") || '<p class="muted">No serves in this session yet.</p>';
    } catch (err) { msg.fail(err); }
  };
  $("live-session").onchange = draw;
  $("arm").onclick = async () => {
    try {
      await api(`/api/sessions/${sid()}/live`, { method: "POST", body: {
        player_id: $("live-player").value ? Number($("live-player").value) : null,
        top: parseFloat($("live-top").value), bottom: parseFloat($("live-bottom").value), angle_deg: parseFloat($("live-angle").value || "0") } });
      msg.clear(); draw();
    } catch (err) { msg.fail(err); }
  };
  $("disarm").onclick = async () => {
    try { await api(`/api/sessions/${sid()}/live`, { method: "DELETE" }); msg.clear(); draw(); } catch (err) { msg.fail(err); }
  };
  // Open on the session that is armed, if one is.
  for (const s of sessions) {
    const l = await api(`/api/sessions/${s.id}/live`);
    if (["armed", "running", "stopping"].includes(l.status)) { $("live-session").value = s.id; break; }
  }
  await draw();
  timer = setInterval(draw, 1000);
  onLeave(() => clearInterval(timer));
}
