// One serve: its result with confidence in words, the 3D view, and the
// flight from above and from the side.

import { api, download, flagTable, state } from "../api.js";
import { resultCards } from "../cards.js";
import { flightViews } from "../charts.js";
import { bounceDepth, esc, fmt, netClearance, when } from "../format.js";
import { reloadWhenDone } from "../jobs.js";
import { $, main, refresh } from "../page.js";

async function ensureView() {
  if (!state.view) state.view = await api("/api/views", { method: "POST" });
  return state.view;
}

// Show these serves (overlaid) in the login's 3D view; the answer's colours
// are the ones the view draws them in.
export async function showInView(serveIds) {
  const v = await ensureView();
  const set = await api(`/api/views/${v.token}`, { method: "PUT", body: { serve_ids: serveIds } });
  return { ...v, url: set.url || v.url, colours: set.colours };
}

export const viewerFrame = (v) => `<iframe class="viewer" id="viewer" title="3D view of the serve" src="${v.url}"></iframe>`;

function skewText(res) {
  const e = res.trigger_skew_estimate;
  if (!e) return `${fmt(res.trigger_skew_ms, 3)} ms`;
  const pm = e.uncertainty_ms === null ? "" : ` ± ${fmt(e.uncertainty_ms, 3)}`;
  return `${fmt(e.ms, 3)}${pm} ms, ${e.compensated ? "compensated" : "too small to compensate"}`;
}

function flightFacts(raw) {
  const c = netClearance(raw.trajectory ?? []), b = bounceDepth(raw.bounce, raw.trajectory);
  return `<dl class="kv"><dt>net clearance</dt><dd data-testid="net-clearance">${c === null ? "the flight does not cross the net in view" : `${fmt(100 * c, 1)} cm ${c >= 0 ? "above" : "below (into)"} the net`}</dd>
    <dt>bounce</dt><dd data-testid="bounce-depth">${b ? `${b.depth === null ? `at x ${fmt(b.x, 2)} m` : `${fmt(b.depth, 2)} m from the server's end line, on ${b.half}`}, ${fmt(Math.abs(b.across), 2)} m off the centre line` : "none on the table"}</dd></dl>`;
}

export async function pageServe(id) {
  const [s, table] = await Promise.all([api(`/api/serves/${id}`), flagTable()]);
  const res = s.result;
  const det = res?.detection ?? {};
  main.innerHTML = `<h1>Serve #${s.id} <span class="muted">${when(s.created_at)}</span></h1>
    <p class="meta">top ${fmt(s.top)} · bottom ${fmt(s.bottom)} · angle ${fmt(s.angle_deg, 0)}° ${s.label ? `· ${esc(s.label)}` : ""} · ${esc(s.status)}${s.error ? ` — <span class="err">${esc(s.error)}</span>` : ""}</p>
    ${resultCards(s, table)}
    ${res ? `<div class="panel"><h2>3D view</h2><div id="viewer-box"><p class="muted">Loading the 3D view…</p></div>
      <p class="muted">Orange: before the bounce, blue: after; grey dots: triangulated ball centres (red: rejected); small dots: markers (blue the dot, yellow the X); arrows: spin axes, labelled with their rate. Drag to turn, scroll to zoom.</p></div>
    <div class="grid"><div class="panel"><h2>Flight</h2><div class="chart-box"><canvas id="flight-top" aria-label="the flight seen from above"></canvas></div><div class="chart-box"><canvas id="flight-side" aria-label="the flight seen from the side"></canvas></div><div id="flight-facts"></div></div>
    <div class="panel"><h2>Detection</h2><dl class="kv">
      <dt>ball found, left / right</dt><dd>${fmt(100 * det.ball_left, 0)} % / ${fmt(100 * det.ball_right, 0)} %</dd>
      <dt>markers found, left / right</dt><dd>${fmt(100 * det.marker_left, 0)} % / ${fmt(100 * det.marker_right, 0)} %</dd>
      <dt>frames with the ball</dt><dd>${det.first_frame ?? "–"} – ${det.last_frame ?? "–"}</dd>
      <dt>trigger skew</dt><dd data-testid="skew">${skewText(res)}</dd>
      <dt>recording kept</dt><dd>${esc(s.frames_kept)} (${fmt(s.disk_bytes / 1e6, 1)} MB)</dd></dl>
      <h2>Warnings</h2>${res.warnings.length ? `<ul>${res.warnings.map((w) => `<li>${esc(w)}</li>`).join("")}</ul>` : '<p class="muted">none</p>'}
      <p><a href="#" id="raw-json">result.json (raw numbers)</a></p></div></div>` : ""}`;
  if (!res) {
    reloadWhenDone([s], refresh);
    return;
  }
  $("raw-json").onclick = (e) => { e.preventDefault(); download(`/api/serves/${s.id}/result.json`, `serve-${s.id}-result.json`); };
  try {
    const v = await showInView([s.id]);
    $("viewer-box").innerHTML = viewerFrame(v);
  } catch (err) { $("viewer-box").innerHTML = `<p class="err">3D view unavailable: ${esc(err.message)}</p>`; }
  try {
    const raw = await api(`/api/serves/${s.id}/result.json`);
    flightViews($("flight-top"), $("flight-side"), [{ label: `serve #${s.id}`, colour: "#e07a00", traj: raw.trajectory ?? [] }]);
    $("flight-facts").innerHTML = flightFacts(raw);
  } catch (err) { $("flight-facts").innerHTML = `<p class="err">${esc(err.message)}</p>`; }
}

