// Rig set-up: rig.json, chessboard calibration, the rig check, table corners.

import { api } from "../api.js";
import { esc, fmt, when } from "../format.js";
import { main, refresh } from "../page.js";

function calibrationReport(r) {
  const cov = Object.entries(r.coverage || {}).map(([view, c]) => `<li>${view} image: boards covered ${fmt(100 * c.share, 0)} %${c.missing.length ? `; none in the ${esc(c.missing.join(", "))}` : ""}</li>`).join("");
  const pairs = (r.pairs || []).map((p) => `<tr><td>${esc(p.name)}</td><td class="num">${fmt(p.rms_left_px, 3)}</td><td class="num">${fmt(p.rms_right_px, 3)}</td><td class="num">${fmt(p.epipolar_px, 3)}</td><td class="num">${p.corners}</td><td>${esc(p.detector)}</td></tr>`).join("");
  return `<div data-testid="cal-report"><p class="${r.warnings.length ? "err" : "ok"}">Stored as ${esc(r.rig.name)} v${r.rig.version}: stereo RMS ${fmt(r.rms_stereo_px, 3)} px, epipolar RMS ${fmt(r.epipolar_rms_px, 3)} px, baseline ${fmt(r.baseline_mm, 1)} mm, ${r.used.length} pairs used.</p>
    ${r.warnings.map((w) => `<p class="err">${esc(w)}</p>`).join("")}
    ${r.rejected.length ? `<p>Rejected:</p><ul>${r.rejected.map((x) => `<li>${esc(x.name)}: ${esc(x.why)}</li>`).join("")}</ul>` : ""}
    ${r.renumbered.length ? `<p class="muted">Renumbered: ${r.renumbered.map((x) => esc(x.name)).join(", ")} (the right view's corners turned to match the left's)</p>` : ""}
    <ul>${cov}</ul>${(r.coverage && Object.values(r.coverage).some((c) => c.missing.length)) ? '<p class="muted">Lens distortion is only known where the boards have been: add pairs with the board in the regions named.</p>' : ""}
    <div class="table-wrap"><table><thead><tr><th>Pair</th><th class="num">left px</th><th class="num">right px</th><th class="num">epipolar px</th><th class="num">corners</th><th>detector</th></tr></thead><tbody>${pairs}</tbody></table></div></div>`;
}

function rigCheck(c) {
  return `<table data-testid="rig-check"><tbody>${c.items.map((i) => `<tr class="${i.ok ? "" : "warn"}"><td>${i.ok ? "✓" : "⚠"}</td><th>${esc(i.title)}</th><td>${esc(i.text)}${i.advice ? `<br><span class="${i.ok ? "muted" : "err"}">${esc(i.advice)}</span>` : ""}</td></tr>`).join("")}</tbody></table>`;
}

export async function pageRig() {
  const [rigs, serves] = await Promise.all([api("/api/rigs"), api("/api/serves?status=done&limit=20")]);
  main.innerHTML = `<h1>Rig set-up</h1>
  <div class="grid"><div class="panel"><h2>Rigs in use</h2>${rigs.length ? `<div class="table-wrap"><table><thead><tr><th>Name</th><th class="num">Version</th><th>Added</th></tr></thead><tbody>${rigs.map((r) => `<tr><td>${esc(r.name)}</td><td class="num">${r.version}</td><td>${when(r.created_at)}</td></tr>`).join("")}</tbody></table></div>` : '<p class="muted">No rig stored yet: serves are measured with the rig.json in their capture folder.</p>'}</div>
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
    <p class="muted">Propose the corners, or click the four table corners in each view in this order: c0 = world (0, 0) at the end nearer the cameras, c1 = (2.74, 0) along the long side, c2 = (2.74, 1.525) diagonally opposite c0, c3 = (0, 1.525). Drag a corner to move it; the magnifier follows the mouse.</p>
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
      refresh();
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

