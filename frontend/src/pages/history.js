// Serve history: filter, sort, confidence per reading, export, compare.

import { api, download, flagTable, state } from "../api.js";
import { confidenceBadge } from "../cards.js";
import { flightViews, legend } from "../charts.js";
import { clockText, confidenceLine, esc, fmt, getUnit, spinNumber, when } from "../format.js";
import { reloadWhenDone } from "../jobs.js";
import { $, main } from "../page.js";
import { sessionName } from "./capture.js";
import { showInView, viewerFrame } from "./serve.js";

const NUM = new Set(["pre", "post", "top", "bottom", "angle_deg"]);
// Columns a portrait tablet leaves out (the filter and the serve page have them).
const WIDE = new Set(["session_id", "angle_deg"]);
const cls = (k) => [NUM.has(k) ? "num" : "", WIDE.has(k) ? "wide-only" : "", k === "station" ? "station-col" : ""].join(" ").trim();
const shortWhen = (t) => new Date(t * 1000).toLocaleString([], { dateStyle: "short", timeStyle: "short" });

function columns(unit, table, rigs = {}) {
  const spinCell = (seg) => (seg ? `<span data-spin>${spinNumber(seg.spin_rps, unit)}</span> ${confidenceBadge(seg, table, unit)}` : "–");
  return [
    ["created_at", "Date", (s) => `<a href="#/serve/${s.id}" title="${esc(when(s.created_at))}">${esc(shortWhen(s.created_at))}</a>`], ["player", "Player", (s) => esc(s._player)],
    ["station", "Table", (s) => (s.station ? `${esc(s.station)}${rigs[s.rig_id] ? ` <span class="muted">${esc(rigs[s.rig_id])}</span>` : ""}` : "–")],
    ["session_id", "Session", (s) => esc(s.session_id)], ["top", "Top", (s) => fmt(s.top)],
    ["bottom", "Bottom", (s) => fmt(s.bottom)], ["angle_deg", "Angle °", (s) => fmt(s.angle_deg, 0)],
    ["spin_type", "Spin type", (s) => esc(s._pre?.spin_type ?? "–")],
    ["pre", `Before (${unit})`, (s) => spinCell(s._pre)], ["post", `After (${unit})`, (s) => spinCell(s._post)],
    ["status", "Status", (s) => esc(s.status === "done" ? "done" : s.status === "failed" ? "failed" : `${s.status}…`)],
  ];
}
const sortKey = { pre: (s) => s._pre?.spin_rps ?? -1, post: (s) => s._post?.spin_rps ?? -1, spin_type: (s) => s._pre?.spin_type ?? "", player: (s) => s._player };

export async function pageHistory() {
  const coach = state.me.role === "coach";
  const unit = getUnit();
  const [players, sessions, table, rigList] = await Promise.all([api("/api/players"), coach ? api("/api/sessions") : Promise.resolve([]), flagTable(), api("/api/rigs")]);
  const names = Object.fromEntries(players.map((p) => [p.id, p.name]));
  // A station's serves say which table and which rig (version) they came from.
  const cols = columns(unit, table, Object.fromEntries(rigList.map((r) => [r.id, `${r.name} v${r.version}`])));
  main.innerHTML = `<h1>Serve history</h1>
  <form class="panel row" id="filters">
    ${coach ? `<label>Player <select name="player_id"><option value="">all</option>${players.map((p) => `<option value="${p.id}">${esc(p.name)}</option>`).join("")}</select></label>
    <label>Session <select name="session_id"><option value="">all</option>${sessions.map((s) => `<option value="${s.id}">${esc(sessionName(s))} (#${s.id})</option>`).join("")}</select></label>` : ""}
    <label>Spin type <select name="spin_type"><option value="">all</option><option>topspin</option><option>backspin</option><option>sidespin</option><option>mixed</option><option>none</option></select></label>
    <label>From <input type="date" name="date_from"></label><label>To <input type="date" name="date_to"></label>
    <label>Top <input type="number" step="0.1" name="top"></label><label>Bottom <input type="number" step="0.1" name="bottom"></label>
    <button type="submit">Filter</button><button type="button" class="secondary" id="export">Export CSV</button>
  </form>
  <div class="panel"><div class="row"><span id="count" class="muted"></span><button class="secondary" id="compare" disabled>Compare selected</button><span class="err" id="hist-err" role="alert"></span></div>
  <div class="table-wrap"><table id="serves"><thead><tr><th><span class="sr-only">select</span></th>${cols.map(([k, t]) => `<th data-k="${k}" class="${cls(k)}" aria-sort="none">${t}</th>`).join("")}</tr></thead><tbody></tbody></table></div></div>
  <div id="comparison"></div>`;
  let rows = [], sort = { k: "created_at", asc: false };
  const followed = new Set();
  const query = () => {
    const f = new FormData($("filters"));
    const q = new URLSearchParams();
    for (const [k, v] of f.entries()) if (v !== "") q.set(k, v);
    return q;
  };
  const draw = () => {
    const key = sortKey[sort.k] ?? ((s) => s[sort.k] ?? "");
    rows.sort((a, b) => { const x = key(a), y = key(b); return (x > y ? 1 : x < y ? -1 : 0) * (sort.asc ? 1 : -1); });
    // The Table column only where serves came from a club's capture stations.
    $("serves").classList.toggle("has-stations", rows.some((s) => s.station));
    document.querySelector("#serves tbody").innerHTML = rows.map((s) => `<tr data-id="${s.id}"><td><input type="checkbox" aria-label="select serve ${s.id}" value="${s.id}"></td>${cols.map(([k, , f]) => `<td class="${cls(k)}">${f(s)}</td>`).join("")}</tr>`).join("");
    for (const th of document.querySelectorAll("#serves th[data-k]")) {
      th.classList.toggle("sorted", th.dataset.k === sort.k);
      th.classList.toggle("asc", th.dataset.k === sort.k && sort.asc);
      th.setAttribute("aria-sort", th.dataset.k === sort.k ? (sort.asc ? "ascending" : "descending") : "none");
    }
    const boxes = document.querySelectorAll("#serves tbody input");
    for (const b of boxes) b.onchange = () => { $("compare").disabled = [...boxes].filter((x) => x.checked).length < 2; };
  };
  const load = async () => {
    const q = query(); q.set("limit", "500");
    try {
      const r = await api(`/api/serves?${q}`);
      rows = r.items.map((s) => ({ ...s, _player: names[s.player_id] ?? "", _pre: s.result?.segments?.pre_bounce, _post: s.result?.segments?.post_bounce }));
      $("count").textContent = `${r.total} serve${r.total === 1 ? "" : "s"}`;
      $("hist-err").textContent = "";
      draw();
      // Serves still being measured: the table reloads when their result lands.
      for (const id of reloadWhenDone(r.items.filter((s) => !followed.has(s.job?.id)), load)) followed.add(id);
    } catch (err) { $("hist-err").textContent = err.message; }
  };
  $("filters").onsubmit = (e) => { e.preventDefault(); load(); };
  for (const th of document.querySelectorAll("#serves th[data-k]")) {
    th.tabIndex = 0;
    const go = () => { sort = { k: th.dataset.k, asc: sort.k === th.dataset.k ? !sort.asc : true }; draw(); };
    th.onclick = go; th.onkeydown = (e) => { if (e.key === "Enter") go(); };
  }
  $("export").onclick = () => download(`/api/serves/export.csv?${query()}`, "spinscope-serves.csv").catch((err) => { $("hist-err").textContent = err.message; });
  $("compare").onclick = async () => {
    const ids = [...document.querySelectorAll("#serves tbody input:checked")].map((b) => Number(b.value));
    const chosen = rows.filter((s) => ids.includes(s.id));
    const box = $("comparison");
    const measured = chosen.filter((s) => s.result).map((s) => s.id);
    let v = null, err = null;
    try { if (measured.length) v = await showInView(measured); } catch (e) { err = e; }
    const colour = (s) => v?.colours?.[measured.indexOf(s.id)] ?? "#888";
    const cell = (seg) => (seg ? `<span data-spin>${spinNumber(seg.spin_rps, unit)}</span>` : "–");
    const conf = (seg) => (seg ? `<span title="${esc(confidenceLine(seg, table, unit))}">${confidenceBadge(seg, table, unit)}</span>` : "");
    box.innerHTML = `<div class="panel"><h2>Comparison</h2><div class="table-wrap"><table><thead><tr><th>Serve</th><th class="num">Top</th><th class="num">Bottom</th><th class="num">Before (${unit})</th><th>Before axis</th><th class="num">After (${unit})</th><th>After axis</th></tr></thead><tbody>
      ${chosen.map((s) => `<tr><td><span class="swatch" style="background:${colour(s)}"></span>#${s.id} ${esc(s._player)}</td><td class="num">${fmt(s.top)}</td><td class="num">${fmt(s.bottom)}</td><td class="num">${cell(s._pre)} ${conf(s._pre)}</td><td>${esc(clockText(s._pre?.clock_deg))}</td><td class="num">${cell(s._post)} ${conf(s._post)}</td><td>${esc(clockText(s._post?.clock_deg))}</td></tr>`).join("")}</tbody></table></div>
      ${legend(chosen.filter((s) => s.result).map((s) => [colour(s), `serve #${s.id}${s._player ? ` (${s._player})` : ""}, top ${fmt(s.top)} / bottom ${fmt(s.bottom)}`]))}
      <div id="cmp-view">${v ? viewerFrame(v) : err ? `<p class="err">${esc(err.message)}</p>` : ""}</div>
      <div class="grid"><div class="chart-box"><canvas id="cmp-top" aria-label="the flights from above"></canvas></div><div class="chart-box"><canvas id="cmp-side" aria-label="the flights from the side"></canvas></div></div></div>`;
    const flights = [];
    for (const s of chosen.filter((x) => x.result)) {
      try { flights.push({ label: `#${s.id}`, colour: colour(s), traj: (await api(`/api/serves/${s.id}/result.json`)).trajectory ?? [] }); } catch { /* drawn without it */ }
    }
    flightViews($("cmp-top"), $("cmp-side"), flights);
  };
  await load();
}
