// A session summed up: per setting and per player, the spin's mean ± SD, the
// axis, the consistency and the share in doubt; a chart over the session; a
// one-page print and the same numbers as CSV.

import { api, download } from "../api.js";
import { chart } from "../charts.js";
import { clockText, esc, fmt, getUnit, isNum, level, spinNumber, when } from "../format.js";
import { $, main } from "../page.js";
import { sessionName } from "./capture.js";

const PH = [["pre_bounce", "before the bounce"], ["post_bounce", "after the bounce"]];

function statCells(p, unit) {
  const pm = isNum(p.rps_sd) ? ` ± ${spinNumber(p.rps_sd, unit)}` : "";
  return `<td class="num"><span data-spin>${spinNumber(p.rps_mean, unit)}${pm}</span></td>
    <td>${p.clock_mean ? `${esc(clockText(p.clock_mean_deg))}${isNum(p.clock_sd_deg) ? ` ± ${fmt(p.clock_sd_deg, 0)}°` : ""}` : "–"}</td>
    <td class="num">${isNum(p.consistency_cv_pct) ? `${fmt(p.consistency_cv_pct, 1)} %` : "–"}</td>`;
}

const doubt = (p) => `${isNum(p.flagged_share) ? `${fmt(100 * p.flagged_share, 0)} %` : "–"}${p.calculated ? ` (${p.calculated} calc.)` : ""}`;

function groupTable(title, groups, label, unit) {
  if (!groups.length) return "";
  return `<h2>${title}</h2><div class="table-wrap"><table class="summary"><thead>
    <tr><th rowspan="2">${title === "Per setting" ? "setting" : "player"}</th><th rowspan="2" class="num">serves</th><th colspan="3">before the bounce</th><th colspan="3">after the bounce</th><th rowspan="2" class="num" title="share of readings in doubt, before / after the bounce">in doubt</th></tr>
    <tr>${PH.map(() => `<th class="num">spin (${unit}), mean ± SD</th><th>axis</th><th class="num">CV</th>`).join("")}</tr></thead><tbody>
    ${groups.map((g) => `<tr data-testid="summary-row"><th scope="row">${esc(label(g))}</th><td class="num">${g.serves}</td>${PH.map(([ph]) => statCells(g[ph], unit)).join("")}<td class="num">${doubt(g.pre_bounce)} / ${doubt(g.post_bounce)}</td></tr>`).join("")}</tbody></table></div>`;
}

export async function pageSummary(id) {
  const sessions = await api("/api/sessions");
  if (!sessions.length) { main.innerHTML = '<h1>Session summary</h1><p class="muted">No sessions yet: capture a serve first.</p>'; return; }
  const sid = id ?? String(sessions[0].id);
  const unit = getUnit();
  const [sum, serves] = await Promise.all([api(`/api/sessions/${sid}/summary`), api(`/api/serves?session_id=${sid}&limit=500`)]);
  const o = sum.overall;
  main.innerHTML = `<h1>Session summary <span class="muted">${esc(sessionName(sum.session))}</span></h1>
  <form class="panel row no-print" id="pick"><label>Session <select id="sum-session">${sessions.map((s) => `<option value="${s.id}" ${String(s.id) === sid ? "selected" : ""}>${esc(sessionName(s))} (#${s.id})</option>`).join("")}</select></label>
    <button type="button" class="secondary" id="sum-csv">Export CSV</button><button type="button" class="secondary" id="sum-print">Print</button></form>
  <div class="panel"><p data-testid="summary-overall">${sum.serves} serve${sum.serves === 1 ? "" : "s"} (${sum.done} measured${sum.failed ? `, ${sum.failed} failed` : ""}) on ${esc(sum.session.date)}.
    Before the bounce: <b><span data-spin>${spinNumber(o.pre_bounce.rps_mean, unit)}${isNum(o.pre_bounce.rps_sd) ? ` ± ${spinNumber(o.pre_bounce.rps_sd, unit)}` : ""}</span> ${unit}</b>;
    after: <b><span data-spin>${spinNumber(o.post_bounce.rps_mean, unit)}${isNum(o.post_bounce.rps_sd) ? ` ± ${spinNumber(o.post_bounce.rps_sd, unit)}` : ""}</span> ${unit}</b>.
    Means use measured readings only; readings in doubt are counted, not averaged.</p>
    ${groupTable("Per setting", sum.settings, (g) => `top ${fmt(g.top)} / bottom ${fmt(g.bottom)} · ${fmt(g.angle_deg, 0)}°`, unit)}
    ${groupTable("Per player", sum.players, (g) => g.player || "no player", unit)}</div>
  <div class="panel"><h2>Over the session</h2><div class="chart-box tall"><canvas id="sum-chart" aria-label="spin of each serve over the session"></canvas></div>
    <p class="muted">Each serve's spin in order; hollow points are readings in doubt or calculated.</p></div>`;
  $("sum-session").onchange = () => { location.hash = `#/summary/${$("sum-session").value}`; };
  $("sum-csv").onclick = () => download(`/api/sessions/${sid}/summary.csv`, `spinscope-session-${sid}.csv`);
  $("sum-print").onclick = () => window.print();
  const done = serves.items.filter((s) => s.result).sort((a, b) => a.created_at - b.created_at);
  const pts = (ph) => done.map((s, k) => ({ s, seg: s.result.segments[ph], k })).filter((p) => isNum(p.seg?.spin_rps));
  const factor = unit === "rpm" ? 60 : 1;
  const set = (ph, label, colour) => {
    const p = pts(ph);
    return { label, data: p.map(({ seg, k }) => ({ x: k + 1, y: seg.spin_rps * factor })), borderColor: colour, backgroundColor: p.map(({ seg }) => (level(seg) === "measured" ? colour : "#fff")), pointRadius: 5, showLine: true };
  };
  chart($("sum-chart"), { type: "scatter", data: { datasets: [set("pre_bounce", "before the bounce", "#e07a00"), set("post_bounce", "after the bounce", "#0a8fd8")] },
    options: { scales: { x: { title: { display: true, text: "serve in the session" }, ticks: { stepSize: 1 } }, y: { title: { display: true, text: `spin (${unit})` } } },
      plugins: { tooltip: { callbacks: { label: (c) => `${c.dataset.label}: ${c.parsed.y.toFixed(unit === "rpm" ? 0 : 1)} ${unit} (${when(done[c.parsed.x - 1].created_at)})` } } } } });
}
