// A serve's result as cards: the spin before and after the bounce, each with
// its confidence in words, and the bounce on the table.

import { clockDial, tableDiagram } from "./charts.js";
import { confidence, efficiencyPct, esc, fmt, getUnit, spinNumber, spinPerSpeed, spinText } from "./format.js";

export const PHASES = [["pre_bounce", "Before the bounce", "pre"], ["post_bounce", "After the bounce", "post"]];

// The confidence badge: its level in a word (the reasons in its tooltip).
export function confidenceBadge(seg, table, unit = getUnit()) {
  const c = confidence(seg, table, unit);
  const detail = c.reasons.length ? `${c.reasons.join(" ")}${c.fix ? ` What to do: ${c.fix}` : ""}` : "";
  return `<span class="badge ${c.cls}" data-testid="confidence" title="${esc(detail)}">${esc(c.label)}</span>`;
}

// Why a reading is in doubt and what to do, as a paragraph ("" when measured).
export function confidenceWhy(seg, table, unit = getUnit()) {
  const c = confidence(seg, table, unit);
  if (!c.reasons.length) return "";
  return `<p class="why">${esc(c.reasons.join(" "))}${c.fix ? ` <b>What to do:</b> ${esc(c.fix)}` : ""}</p>`;
}

export function phaseCard(name, title, cls, seg, table) {
  const unit = getUnit();
  if (!seg) return `<div class="panel phase ${cls}"><h2>${title}</h2><p class="muted">no segment</p></div>`;
  if (seg.spin_rps === null || seg.spin_rps === undefined) {
    return `<div class="panel phase ${cls}" data-phase="${name}"><h2>${title}</h2><p>Spin not measured.</p>${confidenceWhy(seg, table, unit)}</div>`;
  }
  const other = unit === "rps" ? "rpm" : "rps";
  const eff = efficiencyPct(seg);
  return `<div class="panel phase ${cls}" data-phase="${name}">
    <h2>${title} ${confidenceBadge(seg, table, unit)}</h2>
    <div class="row spin-row">
      <div><div class="big-number" data-testid="${name}-spin"><span data-spin>${spinNumber(seg.spin_rps, unit)}</span> <span class="unit">${unit}</span></div>
        <div><span data-spin-other>${spinText(seg.spin_rps, other)}</span> · <b>${esc(seg.spin_type ?? "–")}</b></div></div>
      ${clockDial(seg)}
    </div>
    <dl class="kv">
      <dt>topspin (+) / backspin (−)</dt><dd data-spin>${spinText(seg.topspin_rps, unit)}</dd>
      <dt>sidespin (+ curves left)</dt><dd data-spin>${spinText(seg.sidespin_rps, unit)}</dd>
      <dt>spin efficiency</dt><dd>${eff === null ? "–" : `${eff.toFixed(0)} %`} <span class="muted">(gyro ${spinText(seg.gyro_rps, unit)})</span></dd>
      <dt>ball speed</dt><dd>${fmt(seg.speed_mps, 2)} m/s · <span data-spin>${spinPerSpeed(seg, unit)}</span></dd>
      ${sourceRow(seg)}
    </dl>${confidenceWhy(seg, table, unit)}</div>`;
}

function sourceRow(seg) {
  if (seg.method === "bounce") return "<dt>worked out from</dt><dd>the other part of the flight and the bounce</dd>";
  const what = seg.method === "smear" ? "frames agreeing (smeared images)" : "markers used";
  return `<dt>${what}</dt><dd>${seg.markers_used ?? "–"} (fit residual ${fmt(seg.residual_deg, 1)}°)</dd>`;
}

export function resultCards(serve, table) {
  const res = serve.result;
  if (!res) {
    if (serve.status === "failed") return `<p class="err">The serve could not be measured: ${esc(serve.error ?? "unknown error")}</p>`;
    return `<p class="muted" data-testid="pending">Being measured (${esc(serve.status)})… this page updates by itself.</p>`;
  }
  return `<div class="grid cards">${PHASES.map(([n, t, c]) => phaseCard(n, t, c, res.segments[n], table)).join("")}
    <div class="panel"><h2>Bounce</h2>${tableDiagram(res.bounce)}</div></div>`;
}
