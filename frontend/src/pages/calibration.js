// Machine calibration: the coach's own measured serves against the wheel
// settings (backspin negative), the fitted curve over the measured range
// (dashed beyond it), the reference machine if wanted, and the planner.

import { api } from "../api.js";
import { chart } from "../charts.js";
import { esc, fmt, getUnit, spinText } from "../format.js";
import { $, main } from "../page.js";

const signedFit = (c, d) => { const [a, b, k] = c; const v = a * d * d + b * d + k; return d < -0.5 ? -v : v; };

export async function pageCalibration() {
  const machines = await api("/api/machines");
  const unit = getUnit(), f = unit === "rpm" ? 60 : 1;
  main.innerHTML = `<h1>Machine calibration</h1>
  <form class="panel row" id="cal"><label>Machine <select name="machine_id">${machines.map((m) => `<option value="${m.id}">${esc(m.name)}</option>`).join("")}</select></label>
    <label>Head angle (°, blank = all) <input type="number" name="angle_deg" step="1" min="-45" max="45"></label>
    <label class="check"><input type="checkbox" name="reference" checked> show the reference machine (the thesis's OK-787)</label><button type="submit">Show</button></form>
  <div class="grid"><div class="panel"><h2>Before the bounce</h2><div class="chart-box tall"><canvas id="chart-pre" aria-label="spin before the bounce against the wheel settings"></canvas></div><div id="fit-pre" class="muted"></div></div>
  <div class="panel"><h2>After the bounce</h2><div class="chart-box tall"><canvas id="chart-post" aria-label="spin after the bounce against the wheel settings"></canvas></div><div id="fit-post" class="muted"></div></div></div>
  <div class="panel"><h2>Which settings give…</h2><form class="row" id="plan">
    <label>Spin type <select name="spin_type"><option>topspin</option><option>backspin</option><option>no-spin</option></select></label>
    <label>Spin (rps) <input type="number" name="rps" value="60" min="0" max="300"></label>
    <label>Phase <select name="phase"><option value="pre">before the bounce</option><option value="post">after the bounce</option></select></label>
    <button type="submit">Plan</button></form><div id="plans" aria-live="polite"></div></div>`;
  let sources = {};
  const show = async () => {
    const form = new FormData($("cal"));
    const mid = form.get("machine_id");
    for (const phase of ["pre", "post"]) {
      const q = (source) => { const p = new URLSearchParams({ machine_id: mid, phase, source }); if (form.get("angle_deg")) p.set("angle_deg", form.get("angle_deg")); return p; };
      const own = await api(`/api/curves?${q("own")}`);
      const ref = form.get("reference") ? await api(`/api/curves?${q("reference")}`) : null;
      // The curve is the coach's own where there are enough serves, else the reference's.
      const basis = own.quadratic.coefficients ? own : (ref?.quadratic.coefficients ? ref : own);
      sources[phase] = basis === own ? "own" : "reference";
      const fit = basis.quadratic, range = basis.range;
      const inside = [], below = [], above = [];
      if (fit.coefficients) {
        for (let d = -10; d <= 10.001; d += 0.25) {
          const pt = { x: d, y: f * signedFit(fit.coefficients, d) };
          if (d < range.diff_min) below.push(pt); else if (d > range.diff_max) above.push(pt); else inside.push(pt);
        }
        if (below.length) below.push(inside[0] ?? below.at(-1));
        if (above.length) above.unshift(inside.at(-1) ?? above[0]);
      }
      $(`fit-${phase}`).innerHTML = fit.coefficients
        ? `Fitted to ${fit.n} ${basis === own ? "of this machine's measured serves" : "reference settings"} (R² ${fmt(fit.r2, 3)}, RMSE ${spinText(fit.rmse, unit)}); it holds for wheel differences ${fmt(range.diff_min)} to ${fmt(range.diff_max)}; dashed: beyond the measured settings.`
        : `No curve yet: ${esc(fit.error)} ${own.n ? `(${own.n} measured serve${own.n === 1 ? "" : "s"} so far)` : "Capture serves at a few settings to draw one."}`;
      const data = [
        { label: "this machine's serves", data: own.points.map((p) => ({ x: p.diff, y: f * p.signed_rps })), backgroundColor: phase === "pre" ? "#e07a00" : "#0a8fd8", pointRadius: 5 },
        ...(ref ? [{ label: "reference (OK-787)", data: ref.points.map((p) => ({ x: p.diff, y: f * p.signed_rps })), backgroundColor: "#9aa5b1", pointStyle: "triangle", pointRadius: 4 }] : []),
        { label: "fit, measured range", data: inside, type: "line", borderColor: "#13263f", pointRadius: 0, borderWidth: 2 },
        { label: "beyond the measured settings", data: [...below, { x: NaN, y: NaN }, ...above], type: "line", borderColor: "#13263f", borderDash: [6, 5], pointRadius: 0, borderWidth: 1.5, spanGaps: false },
      ];
      chart($(`chart-${phase}`), { type: "scatter", data: { datasets: data },
        options: { scales: { x: { title: { display: true, text: "wheel difference, top − bottom (levels)" }, min: -10, max: 10 }, y: { title: { display: true, text: `spin (${unit}); topspin +, backspin −` } } } } });
    }
  };
  $("cal").onsubmit = (e) => { e.preventDefault(); show(); };
  $("plan").onsubmit = async (e) => {
    e.preventDefault();
    const p = new FormData(e.target), c = new FormData($("cal"));
    try {
      const r = await api("/api/curves/plan", { method: "POST", body: { machine_id: Number(c.get("machine_id")), spin_type: p.get("spin_type"), rps: Number(p.get("rps")), phase: p.get("phase"), angle_deg: c.get("angle_deg") ? Number(c.get("angle_deg")) : null, source: sources[p.get("phase")] ?? "auto" } });
      $("plans").innerHTML = `<table><thead><tr><th class="num">Top</th><th class="num">Bottom</th><th class="num">Predicted</th><th class="num">±</th><th></th></tr></thead><tbody>${r.plans.map((x) => `<tr><td class="num">${x.top}</td><td class="num">${x.bottom}</td><td class="num">${spinText(x.rps, unit)}</td><td class="num">${spinText(x.rps_std, unit)}</td><td>${x.extrapolated ? "beyond the measured settings" : ""}</td></tr>`).join("")}</tbody></table>
        <p class="muted">${r.reach ? `This machine reaches about ${spinText(r.reach.rps, unit)} ${esc(r.reach.spin_type)} (top ${r.reach.top} / bottom ${r.reach.bottom}). ` : ""}Fit: ${esc(r.fit.kind)}, R² ${fmt(r.fit.r2, 3)}, ${r.fit.n} serves.</p>`;
    } catch (err) { $("plans").innerHTML = `<p class="err" data-testid="plan-refused">${esc(err.message)}</p>`; }
  };
  await show();
}
