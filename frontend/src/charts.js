// Drawings: the clock dial, the bounce on the table, the flight from above and
// from the side, and Chart.js charts that go away with their page.

import { TABLE, clockHandDeg, clockText, esc, fmt, isNum } from "./format.js";
import { onLeave } from "./page.js";

export function chart(canvas, config) {
  if (!window.Chart) return null;
  const c = new window.Chart(canvas, { ...config, options: { animation: false, maintainAspectRatio: false, ...config.options } });
  onLeave(() => c.destroy());
  return c;
}

// The spin axis's tilt on a clock face seen from behind the server, with its
// hour numbers; the hand points where the reading (rounded to 15 min) says.
export function clockDial(seg) {
  if (!seg || !isNum(seg.clock_deg)) return "";
  const deg = clockHandDeg(seg.clock_deg), a = (deg * Math.PI) / 180;
  const x = 50 + 30 * Math.sin(a), y = 50 - 30 * Math.cos(a);
  const marks = [...Array(12).keys()].map((k) => {
    const t = (k * Math.PI) / 6, h = k || 12;
    return `<line x1="${50 + 42 * Math.sin(t)}" y1="${50 - 42 * Math.cos(t)}" x2="${50 + 46 * Math.sin(t)}" y2="${50 - 46 * Math.cos(t)}" stroke="#8a96a5" stroke-width="${k % 3 ? 1 : 2}"/>` +
      (k % 3 === 0 ? `<text x="${50 + 36 * Math.sin(t)}" y="${50 - 36 * Math.cos(t) + 3.5}" text-anchor="middle" font-size="10" fill="#3d4a5a">${h}</text>` : "");
  }).join("");
  const text = clockText(seg.clock_deg);
  return `<figure class="dial"><svg viewBox="0 0 100 100" width="112" height="112" role="img" aria-label="spin axis at ${text} o'clock, seen from behind the server">
    <circle cx="50" cy="50" r="47" fill="#fff" stroke="#b8c2cc"/>${marks}
    <line x1="${100 - x}" y1="${100 - y}" x2="${x}" y2="${y}" stroke="#13263f" stroke-width="3" stroke-linecap="round"/>
    <circle cx="${x}" cy="${y}" r="4" fill="#e07a00"/><circle cx="50" cy="50" r="2.5" fill="#13263f"/></svg>
    <figcaption><b data-testid="clock">${text}</b><br><span class="muted">seen from behind the server</span></figcaption></figure>`;
}

export function tableDiagram(bounce) {
  const { L, W } = TABLE, s = 100;
  let dot = "";
  if (bounce) {
    const [bx, by] = bounce.xyz;
    dot = `<circle cx="${10 + bx * s}" cy="${10 + (W - by) * s}" r="6" fill="#e07a00" stroke="#fff" stroke-width="1.5"/>`;
  }
  return `<svg viewBox="0 0 ${L * s + 20} ${W * s + 20}" width="100%" style="max-width:300px" role="img" aria-label="bounce point on the table">
    <rect x="10" y="10" width="${L * s}" height="${W * s}" fill="#1e4d8c" stroke="#fff" stroke-width="2"/>
    <line x1="10" y1="${10 + (W * s) / 2}" x2="${10 + L * s}" y2="${10 + (W * s) / 2}" stroke="#fff" stroke-width="0.8"/>
    <line x1="${10 + (L * s) / 2}" y1="6" x2="${10 + (L * s) / 2}" y2="${14 + W * s}" stroke="#ddd" stroke-width="3"/>
    ${dot}</svg>${bounce ? `<div class="muted">bounce at ${fmt(bounce.xyz[0], 2)} m along the table, ${fmt(Math.abs(bounce.xyz[1] - W / 2), 2)} m off the centre line (frame ${bounce.frame})</div>` : '<div class="muted">no bounce on the table</div>'}`;
}

// The flight from above (x, y) and from the side (x, z), with the table and
// the net, from result.json's trajectory; serves compared get their colours.
export function flightViews(topCanvas, sideCanvas, flights) {
  const { L, W, net } = TABLE;
  const table = (pts) => ({ label: "table", data: pts, type: "line", borderColor: "#1e4d8c", borderWidth: 2, pointRadius: 0, fill: false });
  const netLine = (pts) => ({ label: "net", data: pts, type: "line", borderColor: "#888", borderWidth: 3, pointRadius: 0 });
  const sets = (axis) => flights.map((f) => ({ label: f.label, data: f.traj.map((p) => ({ x: p.xyz[0], y: p.xyz[axis] })), borderColor: f.colour, backgroundColor: f.colour, showLine: true, pointRadius: 0, borderWidth: 2 }));
  const scales = (ytitle, ymin, ymax) => ({ x: { title: { display: true, text: "along the table (m)" }, min: -0.5, max: L + 0.3 }, y: { title: { display: true, text: ytitle }, min: ymin, max: ymax } });
  chart(topCanvas, { type: "scatter", data: { datasets: [table([{ x: 0, y: 0 }, { x: L, y: 0 }, { x: L, y: W }, { x: 0, y: W }, { x: 0, y: 0 }]), netLine([{ x: L / 2, y: -0.15 }, { x: L / 2, y: W + 0.15 }]), ...sets(1)] },
    options: { plugins: { title: { display: true, text: "From above" } }, scales: scales("across (m)", -0.3, W + 0.3) } });
  chart(sideCanvas, { type: "scatter", data: { datasets: [table([{ x: 0, y: 0 }, { x: L, y: 0 }]), netLine([{ x: L / 2, y: 0 }, { x: L / 2, y: net }]), ...sets(2)] },
    options: { plugins: { title: { display: true, text: "From the side" } }, scales: scales("height (m)", 0, 0.6) } });
}

export const legend = (items) => `<ul class="legend">${items.map(([colour, text]) => `<li><span class="swatch" style="background:${esc(colour)}"></span>${esc(text)}</li>`).join("")}</ul>`;
